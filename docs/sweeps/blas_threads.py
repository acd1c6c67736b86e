"""20 trials of mpc+deception-game against the belief adversary on crossing-18d, timed and
profiled: the BLAS thread measurement of docs/benchmarks.md. Run it while another process holds
a core, with DGSHIELD_BLAS_THREADS=0 (BLAS alone: OpenBLAS's default threads) and without it
(the library's one thread). Run: python docs/sweeps/blas_threads.py"""

import cProfile
import pstats

import dgshield
import games


def main():
    scenario = games.scenario("crossing-18d")
    profile = cProfile.Profile()
    profile.enable()
    rows, _ = dgshield.compare(scenario, ["mpc+deception-game"], ["belief-adversary"], trials=20,
                               seed=0, distribution="demo", progress=False)
    profile.disable()
    row = rows[0]
    print(f"wall {row.wall_time_s:.1f} s, shield {row.shield_time_s:.1f} s, planner "
          f"{row.planner_time_s:.1f} s")
    pstats.Stats(profile).sort_stats("cumulative").print_stats(15)


if __name__ == "__main__":
    main()
