#!/usr/bin/env bash
# Issue 18 (calibrated epsilon, crossing-18d re-trained) and issue 15 (progress): crossing-18d
# trained for the thresholds `dgshield calibrate` chose (alpha 0.05 on the noisily rational logs,
# docs/recovery.md: type 0.4995, goal 0.111) with the safe-progress selection, then evaluated as
# Table 2 is (seed 0) after its shield was calibrated on seed 1. Since 2026-12-22 this is the
# bundled crossing-18d Deception Game checkpoint and 0.4995 / 0.111 are the scenario's default
# thresholds: the copy step writes the bundled file (then run
# `python docs/sweeps/store_recovery_calibrated_eps.py` for the recovery chosen on seed 1).
#
# Run from the repository root with the venv's dgshield on PATH. Steps can be run one at a time
# (STEP=train|copy|learned|calibrate|mpc); each writes into docs/results/calibrated_eps_18d/.
set -euo pipefail
RUN=${RUN:-/work/runs/18d-cal-sp}
THR=0.4995,0.111
OUT=docs/results/calibrated_eps_18d
CKPT=learned_values/data/isaacs/crossing-18d-deception.safetensors
STEP=${STEP:-all}
mkdir -p "$OUT"

if [[ $STEP == train || $STEP == all ]]; then
  # one core; resumable (rerun resumes from $RUN/resume.pt)
  taskset -c 0 dgshield train --scenario crossing-18d --game deception --thresholds $THR \
    --selection safe-progress --seed 0 --out "$RUN" --no-progress
fi
if [[ $STEP == copy || $STEP == all ]]; then
  cp "$RUN/model.safetensors" "$CKPT"
  cp "$RUN/summary.json" "$OUT/train_summary.json"
  cp "$RUN/config.json" "$OUT/train_config.json"
  grep '"kind": "check"' "$RUN/log.jsonl" > "$OUT/train_checks.jsonl" || true
fi
if [[ $STEP == learned || $STEP == all ]]; then
  # the learned egos against the four Table 2 opponents (this checkpoint's own adversaries)
  dgshield table2 --thresholds $THR --checkpoint crossing-18d/deception-game=$CKPT \
    --egos map,contingency,deception-game --trials 1000 --seed 0 --workers 2 --no-progress \
    --json "$OUT/table2_learned.json"
fi
if [[ $STEP == calibrate || $STEP == all ]]; then
  # the shield chosen on seed 1 by calibrate-shield's rule, stored in the checkpoint
  DGSHIELD_CHECKPOINTS=crossing-18d/deception-game=$CKPT dgshield calibrate-shield \
    --scenario crossing-18d --thresholds $THR --candidates ${CANDIDATES:-0,1,2} --workers 2 \
    --write --no-progress --json "$OUT/calibrate_shield.json"
fi
if [[ $STEP == mpc || $STEP == all ]]; then
  # the unshielded and the shielded MPC with the stored shield (no shield flags)
  dgshield table2 --thresholds $THR --checkpoint crossing-18d/deception-game=$CKPT \
    --egos mpc,mpc+deception-game --trials 1000 --seed 0 --workers 2 --no-progress \
    --json "$OUT/table2_mpc.json"
fi
