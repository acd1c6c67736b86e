"""Store the recovery chosen on calibration seed 1 for the calibrated-epsilon crossing-18d
checkpoint (docs/isaacs.md, "Experiment: crossing-18d trained for the calibrated epsilon") in
its shield metadata: the robust shield with terminal margin 0.5. Only the ``recovery`` entry is
added or replaced; the tensors and the calibrated shield configuration stay as they are.

Run from the repository root: ``python docs/sweeps/store_recovery_calibrated_eps.py``.
"""

from __future__ import annotations

from dgshield.registry import DEFAULT_RECOVERY
from learned_values.isaacs.checkpoint import read_metadata, write_shield_metadata

CKPT = "learned_values/data/isaacs/crossing-18d-deception.safetensors"  # bundled since 2026-12-22
CALIBRATION = {
    "seed": 1, "trials": 500, "nominal": "mpc",
    "opponents": ["belief-adversary-unmodeled", "noisily-rational"],
    "candidates": ["the robust shield until the episode ends (library default: terminal 0.2)",
                   "the same with the robust shield's terminal margin 0.5",
                   "the same at terminal 0.2 imagining the bound strategies (source+bound)"],
    "rule": "least incomplete against the unmodelled adversary among the candidates whose "
            "failures there have a Wilson 95 % upper bound <= 10 % and whose noisily rational "
            "failures / incompletion stay within +0.5 / +3 points of the library default",
    "chosen": "terminal 0.5 (unmodelled 0.4 %, CI 0.1-1.4 %, 73.4 % incompletion; noisily "
              "rational 0.0 % / 9.6 %, library default 0.0 % / 8.8 %; terminal 0.2: 32.6 %, "
              "source+bound: 14.2 %)",
    "script": "docs/sweeps/calibrated_eps_recovery.py",
}


def main() -> None:
    shield = dict(read_metadata(CKPT)["shield"])
    shield["recovery"] = {**DEFAULT_RECOVERY, "overrides": {"terminal_margin": 0.5},
                          "calibration": CALIBRATION}
    write_shield_metadata(CKPT, shield)
    print(f"stored the recovery in {CKPT}")


if __name__ == "__main__":
    main()
