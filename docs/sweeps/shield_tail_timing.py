"""Where the p99 of the compiled batch-1 value decision comes from (docs/shield.md, issue 5).

Times 20 000 calls of the compiled networks alone (``dgshield.bench.shield.compiled_forward``: Q of
an accelerating nominal, the fallback action where it is rejected; the bundled crossing-18d
networks, 200 demo states in turn) and prints p50 / p99, the share of calls slower than 2x the
p50, how those slow calls are spaced in time and clustered, and whether they belong to
particular states.

    python docs/sweeps/shield_tail_timing.py [CALLS]
"""

import sys
import time

import numpy as np

from dgshield.bench.shield import bundled_game, compiled_forward
from shield.core import Shield


def main(calls: int = 20000) -> None:
    _, game = bundled_game()
    sc = game.scenario
    z = sc.sample_initial(0, range(200))
    u_nom = np.tile(sc.dynamics.ego.control_upper * np.array([1.0, 0.0]), (200, 1))
    margin = float(np.median(game.q_value(z, u_nom)))
    forward = compiled_forward(game, Shield(sc, fallback=game, value_function=game,
                                             margin=margin), z, u_nom)
    if forward is None:
        raise SystemExit("needs numba (the compiled networks)")
    for _ in range(600):  # warm-up, and a multiple of 200 so that call i sees state i % 200
        forward()
    start, dur = np.empty(calls), np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        forward()
        t1 = time.perf_counter_ns()
        start[i], dur[i] = t0, t1 - t0
    dur *= 1e-3
    start = (start - start[0]) * 1e-6
    p50, p99 = np.percentile(dur, [50, 99])
    slow = dur > 2 * p50
    print(f"calls {calls}: p50 {p50:.1f} us, p99 {p99:.1f} us (p99 / p50 {p99 / p50:.2f}); "
          f"slower than 2x p50: {100 * slow.mean():.2f} %")
    if slow.sum() > 1:
        gaps = np.diff(start[slow])
        print("  gaps between slow calls (ms), p10 / p50 / p90:",
              " / ".join(f"{g:.3f}" for g in np.percentile(gaps, [10, 50, 90])))
        edges = np.diff(np.r_[0, slow.astype(int), 0])
        runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        print(f"  consecutive slow calls: mean run {runs.mean():.2f}, longest {runs.max()}")
    share = np.array([slow[np.arange(calls) % 200 == k].mean() for k in range(200)])
    print(f"  slow share per state: min {share.min():.3f}, median {np.median(share):.3f}, "
          f"max {share.max():.3f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20000)
