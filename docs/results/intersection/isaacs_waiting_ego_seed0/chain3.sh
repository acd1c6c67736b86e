#!/bin/bash
# chain2.sh's calibration and tables failed at --workers 2 (the scenario did not pickle; fixed in the
# worktree's new commit); the same commands again.
R=/work/runs/vwait
PY=/work/main/.venv/bin/python
P=/work/wt-run/docs/results/intersection/predictor_waiting_ego/predictor.safetensors
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/calib/model.safetensors
cd $R
rm -f $R/calibrate.jsonl
cp $R/out/model.safetensors $R/calib/model.safetensors || exit 1
W=2
date; echo calibrate
$PY -m dgshield.cli calibrate-shield --scenario intersection-neural --predictor $P --nominal mpc --seed 1 --trials 200 --alpha 0.03 --opponents belief-adversary,greedy-adversary,generator-drivers --write --workers $W --json $R/calibrate.json --log $R/calibrate.jsonl --no-progress > $R/calibrate.log 2>&1
echo calibrate rc $?; date
touch $R/calibrated
$PY -m dgshield.cli table3 --predictor $P --trials 1000 --seed 0 --egos mpc+deception-game --opponents generator-drivers --workers $W --json $R/table3_drivers.json --log $R/table3_drivers.jsonl --no-progress > $R/table3_drivers.log 2>&1
echo table3 drivers rc $?; date
$PY -m dgshield.cli table3 --predictor $P --trials 1000 --seed 0 --egos mpc+deception-game,deception-game --opponents belief-adversary --workers $W --json $R/table3_ba.json --log $R/table3_ba.jsonl --no-progress > $R/table3_ba.log 2>&1
echo table3 ba rc $?; date
touch $R/done
