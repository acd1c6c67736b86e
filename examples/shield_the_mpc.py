"""Shielded vs unshielded CasADi MPC on crossing-5d with the exact grid values, 200 trials each.
Needs the grid solution (`dgshield solve-grid --scenario crossing-5d`, or the bundled one).
Run: python examples/shield_the_mpc.py"""

import dgshield
import games

if __name__ == "__main__":  # the evaluation may spawn worker processes
    scenario = games.scenario("crossing-5d")
    # "mpc+deception-game": the MPC shielded by the exact Deception Game value with that value
    # source's calibrated shield configuration (each row records it)
    rows, _ = dgshield.compare(scenario, ["mpc", "mpc+deception-game"],
                             ["belief-adversary", "noisily-rational"], trials=200, seed=0,
                             workers=2)
    print(dgshield.format_table(rows))
    print("shield:", rows[-1].shield_record["config"])
