"""The controller of examples/shield_my_controller.py, shielded by the bundled value source's
own (calibrated) shield, on 1000 seeded demo trials against the modelled belief adversary and
the noisily rational human: the issue's row "examples/shield_my_controller.py's controller with
the defaults". Run: python docs/sweeps/example_controller_eval.py [--trials N] [--json PATH]"""

import argparse
import json

import numpy as np

import dgshield
import games
import shield


class FullSpeed:
    """examples/shield_my_controller.py's ``my_controller``, batched."""

    def reset(self, scenario, initial, trials, seed):
        pass

    def act(self, z, step):
        x = z.physical
        return np.stack([np.clip(20.0 - x[:, 2], -6, 4), np.clip(-1.5 * x[:, 4], -2.5, 2.5)],
                        axis=1)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    args = p.parse_args()
    sc = games.scenario("crossing-18d")
    guard = dgshield.make_shield("deception-game", sc)
    egos = [("example-controller", FullSpeed()),
            ("example-controller+deception-game", shield.ShieldedPolicy(FullSpeed(), guard))]
    rows, _ = dgshield.compare(sc, egos, ["belief-adversary", "noisily-rational"],
                             trials=args.trials, seed=args.seed, distribution="demo",
                             progress=False)
    print(dgshield.format_table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=2)


if __name__ == "__main__":
    main()
