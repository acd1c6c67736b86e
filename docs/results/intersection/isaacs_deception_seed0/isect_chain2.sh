#!/bin/bash
R=/work/runs/isect-dg
PY=/work/main/.venv/bin/python
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run
while pgrep -f isect_chain.sh >/dev/null; do sleep 20; done
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/out/model.safetensors
cd $R
date; echo start ilqr_gd
taskset -c 1 $PY -m dgshield.cli table3 --trials 1000 --seed 0 --egos ilqr,ilqr-robust --opponents generator-drivers --json $R/table3_ilqr_gd.json --log $R/table3_ilqr_gd.jsonl --no-progress > $R/table3_ilqr_gd.log 2>&1
echo rc $?; date
date; echo start bench
unset DGSHIELD_CHECKPOINTS
taskset -c 1 $PY -m dgshield.cli bench intersection --json $R/bench_intersection.json > $R/bench_intersection.log 2>&1
echo bench rc $?; date
echo start mpc-vc
taskset -c 1 $PY -m dgshield.cli table3 --trials 200 --seed 0 --egos mpc-vc --opponents belief-adversary,generator-drivers --json $R/table3_mpc_vc_200.json --log $R/table3_mpc_vc_200.jsonl --no-progress > $R/table3_mpc_vc_200.log 2>&1
echo mpc-vc rc $?; date
