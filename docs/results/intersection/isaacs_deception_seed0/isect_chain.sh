#!/bin/bash
R=/work/runs/isect-dg
PY=/work/main/.venv/bin/python
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run
while kill -0 $(cat $R/pid) 2>/dev/null; do sleep 30; done
date; echo train ended
ls -la $R/out
cp $R/out/model.safetensors /work/wt-run/learned_values/data/isaacs/intersection-neural-deception.safetensors || exit 1
touch $R/copied
cd $R
taskset -c 1 $PY -m dgshield.cli calibrate-shield --scenario intersection-neural --nominal mpc --seed 1 --trials 200 --alpha 0.03 --opponents belief-adversary,greedy-adversary,generator-drivers --write --json $R/calibrate.json --log $R/calibrate.jsonl > $R/calibrate.log 2>&1
echo calibrate rc $?; date
touch $R/calibrated
taskset -c 1 $PY -m dgshield.cli table3 --trials 1000 --seed 0 --egos mpc+deception-game --opponents belief-adversary,generator-drivers --json $R/table3_mpc_dg.json --log $R/table3_mpc_dg.jsonl --plot $R/figs --plot-trials 0,1 > $R/table3_mpc_dg.log 2>&1
echo table3 rc $?; date
