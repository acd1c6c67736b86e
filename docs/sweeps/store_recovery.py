"""Store the recovery chosen on calibration seed 1 (docs/recovery.md) with the Deception Game
value sources: the bundled crossing-18d checkpoint's shield metadata and the crossing-5d grid
shield file. Only the ``recovery`` entry of each shield record is added or replaced; the
shield configuration and its calibration stay as they are (the checkpoint's tensors too).

Run from the repository root: ``python docs/sweeps/store_recovery.py``.
"""

from __future__ import annotations

import games
from dgshield.plugins.grid import read_grid_shield_records, write_grid_shield_record
from dgshield.registry import DEFAULT_RECOVERY
from learned_values.isaacs.checkpoint import read_metadata, write_shield_metadata
from learned_values.isaacs.policies import bundled_path

CALIBRATION = {
    "seed": 1, "trials": 200, "nominal": "mpc",
    "opponents": ["belief-adversary-unmodeled", "noisily-rational"],
    "candidates": ["hold 20 steps then release after 10 in-bound steps",
                   "the robust shield until the episode ends",
                   "the same with the robust shield's terminal margin 0.5",
                   "the robust fallback alone until the episode ends"],
    "rule": "least incomplete against the unmodelled adversary among the candidates whose "
            "failures there have a Wilson 95 % upper bound <= 10 % and whose noisily rational "
            "failures / incompletion stay within +0.5 / +3 points of no recovery",
    "chosen": "the robust shield until the episode ends (crossing-18d: 2.5 % failures, 64.5 % "
              "incompletion against the unmodelled adversary; noisily rational 0.0 % / 24.0 %, "
              "no recovery 0.0 % / 26.0 %)",
    "script": "docs/sweeps/recovery_variants.sh",
}


def main() -> None:
    record = {**DEFAULT_RECOVERY, "calibration": CALIBRATION}
    path = bundled_path("crossing-18d", "deception")
    shield = dict(read_metadata(path)["shield"])
    shield["recovery"] = record
    write_shield_metadata(path, shield)
    print(f"stored the recovery in {path}")
    sc = games.scenario("crossing-5d")
    grid = dict(read_grid_shield_records(sc)["deception-game"])
    grid["recovery"] = {**record, "calibration": {
        **CALIBRATION, "note": "chosen on crossing-18d; the same rule on crossing-5d (Table 1 "
                               "starts) is docs/recovery.md's shield-table rows"}}
    print(f"stored the recovery in {write_grid_shield_record(sc, 'deception-game', grid)}")


if __name__ == "__main__":
    main()
