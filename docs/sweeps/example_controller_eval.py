"""The controller of examples/shield_my_controller.py, shielded by the bundled value source's
own (calibrated) shield, on 1000 seeded demo trials against the modelled belief adversary and
the noisily rational human: the issue's row "examples/shield_my_controller.py's controller with
the defaults". Run: python docs/sweeps/example_controller_eval.py [--trials N] [--json PATH]"""

import argparse
import json

import dgshield
import games
import shield
from planners import FullSpeedAhead


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    args = p.parse_args()
    sc = games.scenario("crossing-18d")
    guard = dgshield.make_shield("deception-game", sc)
    mine = FullSpeedAhead(steer_gain=1.5)  # examples/shield_my_controller.py's my_controller
    egos = [("example-controller", mine),
            ("example-controller+deception-game", shield.ShieldedPolicy(mine, guard))]
    rows, _ = dgshield.compare(sc, egos, ["belief-adversary", "noisily-rational"],
                             trials=args.trials, seed=args.seed, distribution="demo",
                             progress=False)
    print(dgshield.format_table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=2)


if __name__ == "__main__":
    main()
