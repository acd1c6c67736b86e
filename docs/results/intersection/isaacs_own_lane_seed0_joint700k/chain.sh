#!/bin/bash
R=/work/runs/lane0x
PY=/work/main/.venv/bin/python
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run2
while kill -0 $(cat $R/pid) 2>/dev/null; do sleep 30; done
date; echo train ended
mkdir -p $R/calib && cp $R/out/model.safetensors $R/calib/model.safetensors || exit 1
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/calib/model.safetensors
cd $R
taskset -c 1 $PY -m dgshield.cli calibrate-shield --scenario intersection-neural --nominal mpc --seed 1 --trials 200 --alpha 0.03 --opponents belief-adversary,greedy-adversary,generator-drivers --write --json $R/calibrate.json --log $R/calibrate.jsonl --no-progress > $R/calibrate.log 2>&1
echo calibrate rc $?; date
touch $R/calibrated
taskset -c 1 $PY -m dgshield.cli table3 --trials 1000 --seed 0 --egos mpc+deception-game,deception-game --opponents belief-adversary,generator-drivers --json $R/table3.json --log $R/table3.jsonl --plot $R/figs --plot-trials 0,1 --no-progress > $R/table3.log 2>&1
echo table3 rc $?; date
touch $R/done
