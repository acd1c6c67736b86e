#!/bin/bash
R=/work/runs/lane0extra
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run2 DGSHIELD_CHECKPOINTS=intersection-neural/deception=/work/runs/lane0/calib/model.safetensors
while kill -0 $(cat $R/pid) 2>/dev/null; do sleep 15; done
date; echo greedy done
cd $R
taskset -c 0 /work/main/.venv/bin/python -m dgshield.cli table3 --trials 1000 --seed 0 --egos ilqr,ilqr-robust --opponents belief-adversary --json table3_ilqr_ba.json --log table3_ilqr_ba.jsonl --no-progress > table3_ilqr_ba.log 2>&1
echo ilqr rc $?; date
