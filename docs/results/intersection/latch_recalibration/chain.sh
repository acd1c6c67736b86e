#!/bin/bash
R=/work/runs/latch
PY=/work/main/.venv/bin/python
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-cal
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/calib/model.safetensors
cd $R
date; echo calibrate start
taskset -c 0 $PY -m dgshield.cli calibrate-shield --scenario intersection-neural --nominal mpc --seed 1 --trials 200 --alpha 0.03 --opponents belief-adversary,greedy-adversary,generator-drivers --write --json $R/calibrate.json --log $R/calibrate.jsonl --no-progress > $R/calibrate.log 2>&1
echo calibrate rc $?; date
touch $R/calibrated
taskset -c 0 $PY -m dgshield.cli table3 --trials 1000 --seed 0 --egos mpc+deception-game --opponents belief-adversary,generator-drivers,greedy-adversary --json $R/table3.json --log $R/table3.jsonl --no-progress > $R/table3.log 2>&1
echo table3 rc $?; date
touch $R/done
