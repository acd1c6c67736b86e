#!/usr/bin/env bash
# The README main command and test command timed on a fresh clone, fresh venv, empty cache
# (docs/grid_dp.md, "Bundled values").
# Usage: git clone <repo> /tmp/fresh && bash docs/sweeps/fresh_clone_timing.sh
set -e
cd /tmp/fresh
export DGSHIELD_CACHE=/tmp/fresh_cache
rm -rf /tmp/fresh_cache
s=$(date +%s.%N)
python3 -m venv .venv && .venv/bin/pip install -q -c constraints.txt -e ".[test]"
i=$(date +%s.%N)
.venv/bin/dgshield demo --no-progress > /tmp/fresh_demo.txt 2>&1
d=$(date +%s.%N)
echo "install_s $(echo "$i - $s" | bc) demo_s $(echo "$d - $i" | bc)"
.venv/bin/pip install -q -c constraints.txt -e ".[test,ray]"  # the README's test command
.venv/bin/python -m pytest > /tmp/fresh_tests.txt 2>&1 || echo "tests rc=$?"
t=$(date +%s.%N)
echo "tests_s $(echo "$t - $d" | bc)"
