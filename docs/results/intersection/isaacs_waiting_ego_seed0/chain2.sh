#!/bin/bash
# Continues chain.sh (killed after its first training started, to let calibration and table3 use both
# cores once the crossing-18d exploit is done): the same commands, calibrate/table3 with --workers 2.
R=/work/runs/vwait
PY=/work/main/.venv/bin/python
P=/work/wt-run/docs/results/intersection/predictor_waiting_ego/predictor.safetensors
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run
cd $R
while kill -0 2319 2>/dev/null; do sleep 20; done
date; echo train1 ended; ls $R/out1
test -f $R/out1/summary.json || { echo train1 has no summary; exit 1; }
cp -r $R/out1 $R/out || exit 1
taskset -c 0 $PY -m dgshield.cli train --scenario intersection-neural --predictor $P --seed 0 --failure-variant own-lane --joint-steps 700000 --out $R/out --no-progress > $R/train2.log 2>&1
echo train2 rc $?; date
mkdir -p $R/calib && cp $R/out/model.safetensors $R/calib/model.safetensors || exit 1
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/calib/model.safetensors
# the other core: wait until the exploit is done
while pgrep -f "dgshield.cli exploit" > /dev/null; do sleep 20; done
while [ -f $R/hold ]; do sleep 20; done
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
