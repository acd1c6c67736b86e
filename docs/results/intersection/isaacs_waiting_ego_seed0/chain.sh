#!/bin/bash
# Values on the waiting-ego predictor: the bundled value's recipe (own-lane, seed 0, then to 0.7 M joint steps),
# calibrate-shield on seed 1 (--write), then table3 on seed 0 vs the data generator's drivers.
R=/work/runs/vwait
PY=/work/main/.venv/bin/python
P=/work/wt-run/docs/results/intersection/predictor_waiting_ego/predictor.safetensors
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run
cd $R
date; echo train 1
taskset -c 0 $PY -m dgshield.cli train --scenario intersection-neural --predictor $P --seed 0 --failure-variant own-lane --out $R/out1 --no-progress > $R/train1.log 2>&1
echo train1 rc $?; date
cp -r $R/out1 $R/out || exit 1
taskset -c 0 $PY -m dgshield.cli train --scenario intersection-neural --predictor $P --seed 0 --failure-variant own-lane --joint-steps 700000 --out $R/out --no-progress > $R/train2.log 2>&1
echo train2 rc $?; date
mkdir -p $R/calib && cp $R/out/model.safetensors $R/calib/model.safetensors || exit 1
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/calib/model.safetensors
taskset -c 0 $PY -m dgshield.cli calibrate-shield --scenario intersection-neural --predictor $P --nominal mpc --seed 1 --trials 200 --alpha 0.03 --opponents belief-adversary,greedy-adversary,generator-drivers --write --json $R/calibrate.json --log $R/calibrate.jsonl --no-progress > $R/calibrate.log 2>&1
echo calibrate rc $?; date
touch $R/calibrated
taskset -c 0 $PY -m dgshield.cli table3 --predictor $P --trials 1000 --seed 0 --egos mpc+deception-game --opponents generator-drivers --json $R/table3_drivers.json --log $R/table3_drivers.jsonl --no-progress > $R/table3_drivers.log 2>&1
echo table3 drivers rc $?; date
taskset -c 0 $PY -m dgshield.cli table3 --predictor $P --trials 1000 --seed 0 --egos mpc+deception-game,deception-game --opponents belief-adversary --json $R/table3_ba.json --log $R/table3_ba.jsonl --no-progress > $R/table3_ba.log 2>&1
echo table3 ba rc $?; date
touch $R/done
