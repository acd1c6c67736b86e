"""``dgshield bench planners``: the nominal planners on crossing-18d, warm-started, closed loop.

The closed loop: the ego starts at (24, 4) at 12 m/s (the paper's running example) and drives 100
steps against a scripted human walking at constant velocity; three humans (crossing the lane
ahead, crossing late, entering from the right curb) make 3 x 100 = 300 solves per planner. The
planners get the exact prediction of the human (constant velocity), so every planner solves the
same problems, and the ego is stepped with the simulator's exact bicycle.

Rows (times in ms, from ``PlanResult.solve_time_s``, i.e. the whole ``plan`` call):

* ``mpc-ipopt-n20``: our MPC with IPOPT (primal-dual warm start), the same-run baseline;
* ``mpc-n20``, ``mpc-n40``: the MPC as the closed loop gets it (``PlannerPolicy``,
  ``dgshield compare --ego mpc``): fatrop with the NLP functions compiled to C
  (``MPCConfig(compiled=True)``);
* ``mpc-n20-interpreted``: the same with CasADi's interpreted functions (``MPCConfig()``);
* ``mpc-n20-sqp``: sqpmethod + qrqp, Gauss-Newton Hessian;
* ``do-mpc-n20``: the same problem in do-mpc (``make_step``, its IPOPT); an ``error`` row when
  do-mpc is not installed (it is in the ``bench`` extra);
* ``ilqr-n20``, ``ilqr-n40``: the compiled iLQR; ``per_iteration_p50`` is the p50 of
  solve time / iterations;
* ``mpc-closed-loop-sim``, ``ilqr-closed-loop-sim``: 20 trials of the simulator against the
  noisily rational human, planner time (``ego_time_s``) apart from the whole simulation;
* ``mpc-vc-n20``: the value-constrained MPC on crossing-5d (``value_constrained_row``) against the
  plain MPC on the same 20 kept starts, same run;
* ``mpc-vc-18d-n20``: the same on crossing-18d (``value_constrained_18d_row``: the learned critic
  linearised per solve; the first 20 seed-0 starts of the scenario's distribution), reported
  only (the issue's 2x target is the crossing-5d row's).

Every latency row has ``p50``, ``p99``, ``max``, ``failures`` (solves not ``solved``),
``outcomes`` (counts per status/source), ``iterations_p50/max``, ``closed_loop_cost`` (mean over
the three episodes of sum_t (x_t - r)'Q(x_t - r) + u_t'R u_t with the MPC's weights),
``collisions`` (steps with the rear axle within 3 m of the human), ``baseline`` (p50 of
``mpc-ipopt-n20``) and ``ratio_to_baseline``, the machine's load average, and where the time
goes (``where_the_time_goes``): the thread's CPU time per call (``cpu_p50`` / ``cpu_p99``), the
share of the wall time spent waiting for a CPU (``off_cpu_share``), and the mean wall and off-CPU
time of the slowest 1 % of calls. On a shared machine a p99 far above ``cpu_p99`` with the
slowest calls mostly off the CPU is the scheduler, not the solver.
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from games import scenario as make_scenario
from games.simulate import simulate
from planners import (
    ILQRConfig,
    ILQRPlanner,
    MPCConfig,
    MPCPlanner,
    NoisilyRationalHuman,
    PlannerPolicy,
    crossing_problem,
    opponent_parameters,
)
from planners.crossing import BicycleRK4, CrossingPathConstraints

from ._targets import target
from ._timing import environment

DT = 0.1
START = np.array([24.0, 4.0, 12.0, 0.0, 0.0])
HUMANS = (((70.0, 14.0), (0.0, -2.0)), ((82.5, 19.0), (0.0, -3.0)), ((60.0, -1.0), (0.3, 1.5)))
STEPS = 100


def _prediction(position, velocity, horizon):
    t = np.arange(horizon + 1)[:, None] * DT
    return np.asarray(position) + t * np.asarray(velocity)


def _episodes(solve, horizon, scenario, problem, steps):
    """Run the closed loops; ``solve(x, positions, k) -> (u0, solved, seconds, iters, label)``.
    Each call's wall time and this thread's CPU time around it are kept too (``clock``: the
    planners run in the calling thread), so that a slow day's tail can be told apart into time
    spent computing and time spent waiting for a CPU."""
    ego = scenario.dynamics.ego
    times, iters, labels, costs, collisions, clock = [], [], [], [], 0, []
    for position, velocity in HUMANS:
        x, human, cost = START.copy(), np.array(position), 0.0
        for k in range(steps):
            prediction = _prediction(human, velocity, horizon)
            wall, cpu = time.perf_counter(), time.thread_time()
            u, _, seconds, iterations, label = solve(x, prediction, k)
            clock.append((time.perf_counter() - wall, time.thread_time() - cpu))
            times.append(seconds)
            iters.append(iterations)
            labels.append(label)
            e = x - problem.reference
            cost += float(e @ problem.state_weight @ e + u @ problem.control_weight @ u)
            x = ego.step(x, np.clip(u, ego.control_lower, ego.control_upper))
            human = human + DT * np.asarray(velocity)
            collisions += int(np.hypot(*(x[:2] - human)) < 3.0)
        costs.append(cost)
    return (np.array(times), np.array(iters), labels, float(np.mean(costs)), collisions,
            np.array(clock))


def where_the_time_goes(clock: np.ndarray) -> dict:
    """From ``(wall, cpu)`` seconds per call: the CPU time's p50 / p99 (ms), the share of the
    wall time spent off the CPU (preempted: another process had the core), and for the slowest
    1 % of calls by wall time their mean wall and off-CPU time (ms)."""
    wall, cpu = 1e3 * clock[:, 0], 1e3 * clock[:, 1]
    off = np.maximum(wall - cpu, 0.0)
    slow = wall >= np.percentile(wall, 99)
    return {"cpu_p50": float(np.percentile(cpu, 50)), "cpu_p99": float(np.percentile(cpu, 99)),
            "off_cpu_share": float(off.sum() / wall.sum()),
            "slowest_1pct_wall_mean": float(wall[slow].mean()),
            "slowest_1pct_off_cpu_mean": float(off[slow].mean())}


def _row(name, times, iters, labels, cost, collisions, clock, env, **extra):
    ms = 1e3 * times
    outcomes = {k: labels.count(k) for k in sorted(set(labels))}
    failures = sum(v for k, v in outcomes.items() if k != "solved/optimizer")
    return {"name": name, "unit": "ms", "p50": float(np.percentile(ms, 50)),
            "p99": float(np.percentile(ms, 99)), "max": float(ms.max()), "solves": int(ms.size),
            "failures": int(failures), "outcomes": outcomes,
            "iterations_p50": float(np.median(iters)), "iterations_max": int(iters.max()),
            "closed_loop_cost": cost, "collisions": int(collisions),
            **where_the_time_goes(clock), **extra, **env}


def our_planners(planner, scenario, problem, steps):
    state = {"previous": None}

    def solve(x, positions, k):
        if k == 0:
            state["previous"] = None
        result = planner.plan(x, parameters=opponent_parameters(positions),
                              warm_start=state["previous"])
        state["previous"] = result
        return (result.u0, result.solved, result.solve_time_s, result.iterations,
                f"{result.status.value}/{result.source.value}")

    return _episodes(solve, planner.horizon, scenario, problem, steps)


def _do_mpc(scenario, problem, horizon, steps):
    """The same problem in do-mpc (discrete model, its IPOPT, warm-started by do-mpc)."""
    with warnings.catch_warnings():  # do-mpc warns about its optional ONNX / opcua extras
        warnings.simplefilter("ignore")
        import do_mpc  # benchmark-only dependency

    ego, margins = scenario.dynamics.ego, scenario.margins
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable("_x", "x", shape=(5, 1))
    u = model.set_variable("_u", "u", shape=(2, 1))
    obstacle = model.set_variable("_tvp", "obstacle", shape=(3, 1))
    model.set_rhs("x", BicycleRK4(ego.wheelbase, ego.dt)(x, u))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = horizon
    mpc.settings.t_step = DT
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
    e = x - problem.reference
    lterm = ca.bilin(problem.state_weight, e, e) + ca.bilin(problem.control_weight, u, u)
    mterm = ca.bilin(problem.terminal_weight, e, e)
    mpc.set_objective(lterm=lterm, mterm=mterm)
    mpc.set_rterm(u=0.0)
    mpc.bounds["lower", "_u", "u"] = problem.control_lower
    mpc.bounds["upper", "_u", "u"] = problem.control_upper
    big = 1e20
    mpc.bounds["lower", "_x", "x"] = np.where(np.isfinite(problem.state_lower),
                                              problem.state_lower, -big)
    mpc.bounds["upper", "_x", "x"] = np.where(np.isfinite(problem.state_upper),
                                              problem.state_upper, big)
    rows = CrossingPathConstraints(margins.collision_radius + 0.5, margins, 0.1)(x, obstacle)
    for i, row in enumerate(rows):
        mpc.set_nl_cons(f"row{i}", -row, ub=0.0)
    template = mpc.get_tvp_template()
    current = {"positions": None}

    def tvp(t_now):
        positions = current["positions"]
        for k in range(horizon + 1):  # before the first step: no opponent (presence 0)
            template["_tvp", k, "obstacle"] = ([0.0, 0.0, 0.0] if positions is None
                                               else np.r_[positions[k], 1.0])
        return template

    mpc.set_tvp_fun(tvp)
    mpc.setup()

    def solve(x_now, positions, k):
        current["positions"] = positions
        if k == 0:
            mpc.reset_history()
            mpc.x0 = x_now
            mpc.set_initial_guess()
        tic = time.perf_counter()
        u_now = np.asarray(mpc.make_step(x_now)).reshape(-1)
        seconds = time.perf_counter() - tic
        stats = mpc.solver_stats
        ok = bool(stats["success"])
        return u_now, ok, seconds, int(stats["iter_count"]), ("solved/optimizer" if ok else
                                                              f"{stats['return_status']}")

    return _episodes(solve, horizon, scenario, problem, steps)


def _simulation_row(name, planner, env, trials):
    sc = make_scenario("crossing-18d")
    policy = PlannerPolicy(planner=planner)
    result = simulate(sc, policy, NoisilyRationalHuman(), seed=0, trials=np.arange(trials),
                      record=False)
    stats = policy.statistics()
    return {"name": name, "unit": "s", "value": float(result.wall_time_s),
            "planner_time_s": float(result.ego_time_s),
            "simulation_time_s": float(result.wall_time_s - result.ego_time_s),
            "trials": trials, "solves": stats["calls"], "outcomes": stats["outcomes"],
            "failed_trials": int(result.failed.sum()),
            "completed_trials": int(result.completed.sum()), **env}


def value_constrained_row(trials: int) -> dict:
    """``mpc-vc-n20`` on crossing-5d: the value-constrained MPC and the plain MPC (the same
    N = 20 fatrop MPC, compiled) on the same closed loops (the first ``trials`` kept starts of
    table1, seed 0, against the modelled belief adversary), each solve's time from the planners'
    own statistics; ``ratio_to_baseline`` is the p50 of ``mpc-vc``'s solves over the plain MPC's.
    The loops differ after the first intervention (each ego drives its own trajectory)."""
    from learned_values import grid_values

    from ..commands.table1 import draw_trials

    scenario = make_scenario("crossing-5d")
    ids, initial, _, _ = draw_trials(scenario, grid_values(scenario)["deception-game"],
                                     trials=trials, seed=0, accept_margin=0.02)
    vc, plain = _vc_and_plain_statistics(scenario, ids, initial)
    return {**_vc_row("mpc-vc-n20", scenario, vc, plain),
            **target("p50 <= 2x the plain MPC's, same run",
                     ("ratio_to_baseline", "<=", 2)), **environment()}


def _vc_and_plain_statistics(scenario, ids, initial=None) -> tuple[dict, dict]:
    """``PlannerPolicy.statistics()`` of ``mpc-vc`` and of the plain ``mpc`` after the trials
    ``ids`` (from ``initial`` when given) of seed 0 against the modelled belief adversary."""
    from games.simulate import simulate as run_trials

    from ..registry import make_ego, make_opponent

    stats = {}
    for name in ("mpc", "mpc-vc"):
        ego = make_ego(name, scenario)
        run_trials(scenario, ego, make_opponent("belief-adversary", scenario), seed=0,
                   trials=ids, initial=initial, record=False)
        stats[name] = getattr(ego, "nominal", ego).statistics()
    return stats["mpc-vc"], stats["mpc"]


def _vc_row(name: str, scenario, vc: dict, plain: dict, **extra) -> dict:
    """The solve-time fields of an ``mpc-vc`` row against the plain MPC of the same run."""
    failures = sum(v for k, v in vc["outcomes"].items() if not k.startswith("solved"))
    return {"name": name, "unit": "ms", "scenario": scenario.name,
            "p50": 1e3 * vc["solve_time_p50_s"], "p99": 1e3 * vc["solve_time_p99_s"],
            "max": 1e3 * vc["solve_time_max_s"], "solves": vc["calls"], "failures": failures,
            "outcomes": vc["outcomes"], "iterations_p50": vc["iterations_p50"],
            "iterations_max": vc["iterations_max"], **extra,
            "baseline": 1e3 * plain["solve_time_p50_s"],
            "baseline_name": f"mpc-n20 ({scenario.name})",
            "baseline_p99": 1e3 * plain["solve_time_p99_s"],
            "ratio_to_baseline": vc["solve_time_p50_s"] / plain["solve_time_p50_s"]}


def value_constrained_18d_row(trials: int) -> dict:
    """``mpc-vc-18d-n20``: ``mpc-vc`` and the plain MPC on crossing-18d (the same N = 20 fatrop
    MPC, compiled), each on the first ``trials`` seed-0 starts of the scenario's initial-state
    distribution against the modelled belief adversary; as ``value_constrained_row``, plus the
    ``value_constraint`` counts of ``PlannerPolicy.statistics`` (solves per call, solved calls
    whose true Q met the margin or not, slack > 0)."""
    scenario = make_scenario("crossing-18d")
    vc, plain = _vc_and_plain_statistics(scenario, np.arange(trials))
    return {**_vc_row("mpc-vc-18d-n20", scenario, vc, plain, **vc.get("value_constraint", {})),
            **environment()}


def run(quick: bool = False) -> list[dict]:
    steps = 30 if quick else STEPS
    scenario = make_scenario("crossing-18d")
    problem = crossing_problem(scenario)
    rows = []
    env = environment()
    base = our_planners(MPCPlanner(problem, MPCConfig(horizon=20, solver="ipopt")), scenario,
                        problem, steps)
    baseline = float(np.percentile(1e3 * base[0], 50))
    rows.append(_row("mpc-ipopt-n20", *base, env, baseline=baseline, ratio_to_baseline=1.0))

    def add(name, planner, goal=None, **extra):
        result = our_planners(planner, scenario, problem, steps)
        row = _row(name, *result, environment(), baseline=baseline, **extra)
        row["ratio_to_baseline"] = row["p50"] / baseline
        if goal:
            row.update(goal)
        rows.append(row)
        return row

    n20 = MPCPlanner(problem, MPCConfig(horizon=20, compiled=True))
    add("mpc-n20", n20, target("p50 <= 1 ms, p99 <= 5 ms, 0 failures", ("p50", "<=", 1),
                               ("p99", "<=", 5), ("failures", "==", 0)), compiled=n20.compiled)
    n40 = MPCPlanner(problem, MPCConfig(horizon=40, compiled=True))
    add("mpc-n40", n40, target("p50 <= 2 ms", ("p50", "<=", 2)), compiled=n40.compiled)
    add("mpc-n20-interpreted", MPCPlanner(problem, MPCConfig(horizon=20)), compiled=False)
    add("mpc-n20-sqp", MPCPlanner(problem, MPCConfig(horizon=20, solver="sqp")))
    try:
        result = _do_mpc(scenario, problem, 20, steps)
        row = _row("do-mpc-n20", *result, environment(), baseline=baseline)
        row["ratio_to_baseline"] = row["p50"] / baseline
        mpc_row = next(r for r in rows if r["name"] == "mpc-n20")
        row["mpc_n20_speedup"] = row["p50"] / mpc_row["p50"]
        row["mpc_n20_cost_ratio"] = mpc_row["closed_loop_cost"] / row["closed_loop_cost"]
        row.update(target("mpc-n20 at least 2x faster at p50 with equal or lower closed-loop "
                          "cost", ("mpc_n20_speedup", ">=", 2), ("mpc_n20_cost_ratio", "<=", 1)))
        rows.append(row)
    except ImportError as exc:
        rows.append({"name": "do-mpc-n20", "unit": "ms", "error": f"skipped: {exc}", **env})
    except Exception as exc:  # report, do not hide, a do-mpc failure
        rows.append({"name": "do-mpc-n20", "unit": "ms", "error": f"{type(exc).__name__}: {exc}",
                     **env})
    for horizon in (20, 40):
        planner = ILQRPlanner(problem, ILQRConfig(horizon=horizon))
        times, iters, labels, cost, collisions, clock = our_planners(planner, scenario, problem,
                                                                     steps)
        per_iteration = 1e3 * times / np.maximum(iters, 1)
        row = _row(f"ilqr-n{horizon}", times, iters, labels, cost, collisions, clock,
                   environment(),
                   baseline=baseline, compiled=planner.compiled,
                   per_iteration_p50=float(np.percentile(per_iteration, 50)),
                   per_iteration_p99=float(np.percentile(per_iteration, 99)))
        row["ratio_to_baseline"] = row["p50"] / baseline
        if horizon == 20:
            row.update(target("per_iteration_p50 <= 0.25 ms, p50 <= 0.5 ms",
                              ("per_iteration_p50", "<=", 0.25), ("p50", "<=", 0.5)))
        rows.append(row)
    trials = 4 if quick else 20
    rows.append(_simulation_row("mpc-closed-loop-sim", "mpc", environment(), trials))
    rows.append(_simulation_row("ilqr-closed-loop-sim", "ilqr", environment(), trials))
    rows.append(value_constrained_row(trials))
    rows.append(value_constrained_18d_row(trials))
    return rows
