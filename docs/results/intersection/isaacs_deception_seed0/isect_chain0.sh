#!/bin/bash
R=/work/runs/isect-dg
PY=/work/main/.venv/bin/python
export OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-run
while kill -0 $(cat /work/runs/exploit_fresh/pid) 2>/dev/null; do sleep 30; done
while [ ! -f $R/copied ]; do sleep 30; done
export DGSHIELD_CHECKPOINTS=intersection-neural/deception=$R/out/model.safetensors
cd $R
run() { # name egos opponents
  date; echo start $1
  taskset -c 0 $PY -m dgshield.cli table3 --trials 1000 --seed 0 --egos $2 --opponents $3 --json $R/table3_$1.json --log $R/table3_$1.jsonl --plot $R/figs_$1 --plot-trials 0,1 --no-progress > $R/table3_$1.log 2>&1
  echo $1 rc $?; date
}
run dg deception-game belief-adversary,generator-drivers
run ilqr_ba ilqr,ilqr-robust,brake belief-adversary
