#!/bin/bash
# sigma sweep: sigma_k = sqrt(8 k / ln 4) keeps the belief lattice exact (k steps to a threshold)
cd /work/main
for k in 2 4 6; do
  s=$(.venv/bin/python -c "import math; print(math.sqrt(8*$k/math.log(4)))")
  .venv/bin/dgshield solve-grid --coarse --sigma $s --out dgshield-out/sweep/sigma-k$k.npz \
      --json dgshield-out/sweep/solve-k$k.json --log-every 50
  .venv/bin/dgshield table1 --solution dgshield-out/sweep/sigma-k$k.npz --trials 500 \
      --forms least-restrictive,value-optimal --opponents belief-adversary,targeted-adversary,targeted-adversary-unmodeled \
      --no-rejected --no-progress --json dgshield-out/sweep/table1-k$k.json
done
