"""``dgshield build``: compile the native code ahead of time, once per machine.

The library compiles three kinds of native code on first use and caches them on disk
(``$DGSHIELD_CACHE``, else ``~/.cache/deception-shield``): the C dense-layer kernel and the numba
kernels of the shield's one-state path (``shield.fast_networks``, ``shield.fast``,
``games.compiled``), and the CasADi-generated C of the MPC and the iLQR (``planners.codegen``).
Each first build is logged (INFO, shown on stderr by the CLI). This command builds all of them
now, so that no control loop ever waits for a compiler, and reports which paths are compiled
here; without a C compiler it says which paths fall back and what they cost.
"""

from __future__ import annotations

import time

NAME = "build"
HELP = "compile the native code (shield kernels, MPC and iLQR C code) once for this machine"
DESCRIPTION = """Compile the native code ahead of time, once per machine.

The library compiles native code on first use and caches it on disk ($DGSHIELD_CACHE, else
~/.cache/deception-shield): the C dense-layer kernel and the numba kernels of the shield's
one-state path, and the CasADi-generated C of the MPC and the iLQR. Each first build is logged
on stderr. This command builds all of them now, so that no control loop ever waits for a
compiler, and reports which paths are compiled here; without a C compiler it says which paths
fall back and what they cost."""


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default="crossing-18d",
                        help="the scenario whose planners and learned shield are built "
                             "(default crossing-18d)")


def _timed(label: str, build) -> tuple[str, bool, float]:
    start = time.perf_counter()
    compiled = bool(build())
    return label, compiled, time.perf_counter() - start


def run(args) -> int:
    import numpy as np

    from games import scenario as make_scenario
    from games.native import compiler
    from planners import PlannerPolicy

    from ..registry import make_shield, value_source_names

    scenario = make_scenario(args.scenario)
    z = scenario.sample_initial(0, [0])
    rows = []

    def planner(kind):
        def build():
            policy = PlannerPolicy(planner=kind)
            policy.reset(scenario, z, np.array([0]), 0)
            policy.act(z, 0)
            return policy.build(scenario).compiled
        return build

    rows.append(_timed("MPC (fatrop, N = 20)", planner("mpc")))
    rows.append(_timed("iLQR (N = 20)", planner("ilqr")))
    if "deception-game" in value_source_names():
        for monitor in ("value", "rollout"):
            def build(monitor=monitor):
                try:
                    guard = make_shield("deception-game", scenario,
                                        shield_overrides={"monitor": monitor})
                except ValueError:  # no bundled value for this scenario
                    return False
                guard.filter(z[0], np.zeros(scenario.dynamics.ego.control_dim))
                return guard.compiled if monitor == "value" else guard.monitor.compiled
            rows.append(_timed(f"shield, {monitor} monitor, one state", build))
    print(f"C compiler: {compiler() or 'none found'}")
    for label, compiled, seconds in rows:
        state = "compiled" if compiled else "NOT compiled (slower fallback)"
        print(f"  {label:<36} {state:<32} {seconds:6.1f} s")
    return 0
