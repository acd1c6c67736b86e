cd /work/wt-latch
R=/work/main/docs/results/calibrated_eps_18d
OMP_NUM_THREADS=1 PYTHONPATH=/work/wt-latch /work/main/.venv/bin/python docs/sweeps/shield_variants.py --scenario crossing-18d --distribution demo --trials 500 --seed 1 --opponents best-response:$R/exploit_1m/best-response.safetensors,best-response:$R/exploit_fresh_seed1/best-response.safetensors,belief-adversary,deceptive '{}' '{"latch": true, "min_hold_steps": 10}' > /work/runs/latch18/out.txt 2>/work/runs/latch18/err.txt
echo "rc $?" >> /work/runs/latch18/out.txt
