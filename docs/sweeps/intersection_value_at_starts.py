"""The learned intersection-neural critic at the starts against what happened from them.

    DGSHIELD_CHECKPOINTS=intersection-neural/deception=CKPT \\
        python docs/sweeps/intersection_value_at_starts.py TABLE3_LOG.jsonl [--opponent NAME]

reads the per-trial outcomes of one ``dgshield table3 --log`` cell (default: the
``deception-game`` ego against ``belief-adversary``; seed and trial count from the log), evaluates
the value source ``deception-game``'s value ``V(z0)`` at the same seeded starts, and prints the
failure rate per band of ``V(z0)``: whether the critic's sign and size say which starts fail.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import games
from dgshield import registry
from games.simulate import Outcome
from learned_values.predictor import load_updater


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", help="a dgshield table3 --log JSONL")
    parser.add_argument("--ego", default="deception-game")
    parser.add_argument("--opponent", default="belief-adversary")
    args = parser.parse_args()
    cell = None
    for line in open(args.log):
        record = json.loads(line)
        if (record["kind"] == "chunk" and record["key"]["ego"] == args.ego
                and record["key"]["opponent"] == args.opponent):
            cell = record
    if cell is None:
        raise SystemExit(f"no ({args.ego}, {args.opponent}) cell in {args.log}")
    trials = np.asarray(cell["result"]["trials"]["data"])
    failed = np.asarray(cell["result"]["outcome"]["data"]) == int(Outcome.FAILED)
    scenario = games.scenario(cell["key"]["scenario"], updater=load_updater())
    source = registry.make_value_source("deception-game", scenario)
    v = np.asarray(source.value_function.value(
        scenario.sample_initial(seed=cell["key"]["seed"], trials=trials)))
    print(f"{len(trials)} starts of seed {cell['key']['seed']}, {args.ego} vs {args.opponent}: "
          f"failures {failed.mean():.3f}")
    print("V(z0) quantiles 5/25/50/75/95 %:", np.percentile(v, [5, 25, 50, 75, 95]).round(3))
    for lo, hi in ((-np.inf, 0.0), (0.0, 0.5), (0.5, 1.0), (1.0, np.inf)):
        band = (v >= lo) & (v < hi)
        rate = f"{failed[band].mean():.3f}" if band.any() else "-"
        print(f"V(z0) in [{lo}, {hi}): {band.sum()} starts, failures {rate}")


if __name__ == "__main__":
    main()
