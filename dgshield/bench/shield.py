"""``dgshield bench shield``: the shield's latency with the bundled learned networks.

The networks are the bundled ISAACS checkpoint (crossing-18d Deception Game if bundled, else the
crossing-5d one): two 3x256 actors and a twin 3x128 critic, numpy inference.

Latency rows also carry ``steal_fraction`` (share of the machine's CPU time the hypervisor gave
to others during the row) and ``gc_collections`` (Python collections inside the timed loop):
the usual suspects of a p99 tail. ``dgshield bench shield --cpu K`` pins the timed thread to
CPU K, as a real-time loop would.

Rows
----
* ``value-decision`` (us): ``Shield.filter_single`` at batch 1, value monitor + switch (value,
  threshold, fallback action when rejected), on states where the nominal is rejected half of the
  time; with numba it runs the compiled kernels (``compiled: true``; docs/shield.md, "The 100 Hz
  path"). ``baseline`` = a bare numpy forward pass of the same three networks (opponent actor,
  critic on (o, u_nom, pi_o(o)), ego actor) through their batch-1 path, written below, same run;
  ``kernels_p50`` = the compiled networks alone on the same states (Q of the nominal, the fallback
  where rejected), without the shield's checks: the floor of the compiled decision. Target p50 <=
  15 us, p99 <= 30 us, ratio <= 1.5.
* ``blend-step`` (us): ``Shield.filter_single`` at batch 1 in blend mode with the closed-form QP
  (value gradient by back-propagation + QP + re-check; compiled), on states where the nominal is
  rejected; target p99 <= 50 us.
* ``blend-step-qpsolvers`` (us): the same through the general path with OSQP set up once and
  updated per call.
* ``rollout-monitor-h20`` (us): ``RolloutMonitor.check`` at batch 1, horizon 20 (compiled when
  fallback, adversary and value are one trained game: here); target p50 <= 1 ms.
* ``value-decision-certified`` / ``value-decision-rejected`` (us): the same decision with every
  nominal certified (margin -1e9: opponent actor + critic) or rejected (margin 1e9: + the ego
  actor), the two modes whose mixture ``value-decision`` measures.
* ``dense-256x256`` (us): one 256 x 256 layer at batch 1 through the C kernel, against numpy's
  ``h @ W + b`` + ReLU in the same run.
* ``eval-shielded-1000x100`` (s): 1000 trials x 100 steps of the lane keeper shielded by the
  learned value (value switch) against the learned belief adversary (batched numpy); target < 1 s.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from games.simulate import simulate

from ._targets import target
from ._timing import environment, latency


def _tail(res: dict) -> dict:
    """What explains a measured tail (``_timing.latency``): stolen CPU share, collections."""
    return {"steal_fraction": res["steal_fraction"], "gc_collections": res["gc_collections"]}


def bundled_game():
    from learned_values.isaacs.policies import available, load

    names = available()
    for name in ("crossing-18d/deception-game", "crossing-5d/deception-game"):
        if name in names:
            return name, load(name)
    raise RuntimeError(f"no bundled Deception Game checkpoint (have {names})")


def _bare_forward(game, obs, u_nom):
    """The three numpy networks called directly on one observation ``(n,)``, without the shield
    (the baseline): the opponent actor, the critic on (o, u_nom, pi_o(o)) and the ego actor (the
    fallback action), through the networks' fastest batch-1 path (``single``: normalisation
    folded into the first layer, float32)."""
    ego, opponent, critic = game.networks
    u_o = opponent.single(obs)
    return critic.q_single(obs, u_nom, u_o), ego.single(obs)


def compiled_forward(game, shield, z, u_nom):
    """The compiled networks alone (``shield.fast_networks``: Q of the nominal, and the
    fallback action where the shield rejects it), without the shield's checks: the floor of the
    compiled decision. None without numba."""
    from shield import fast_networks as compiled

    program = compiled.program_of(game)
    if program is None:
        return None
    arrays, out, margin = program.arrays, np.empty(u_nom.shape[1]), shield.config.margin
    i = [0]

    def forward():
        k = i[0] % 200
        i[0] += 1
        if compiled.q_value(arrays, z.physical[k], z.belief[k], u_nom[k]) < margin:
            compiled.control(arrays, z.physical[k], z.belief[k], out)

    return forward


def _dense_row(game, repeat: int, env: dict) -> dict:
    """``dense-256x256`` (us): one 256 x 256 float32 layer with ReLU at batch 1 through the C
    kernel (``dense.c``, called from numba, 100 calls per sample), against numpy's ``h @ W + b``
    and ReLU on the same weights and input (one call per sample), same run."""
    from numba import njit

    from shield import fast_networks as compiled

    program = compiled.program_of(game)
    if program is None:
        return {"name": "dense-256x256", "unit": "us", "skipped": "no compiled kernels", **env}
    params, layers, nets = compiled.unpack(program.arrays)[:3]
    row = int(nets[3, 0]) + 1  # the ego actor's second layer: 256 x 256
    ow, n_in, n_out, ob = (int(v) for v in layers[row])
    w = params[ow:ow + n_in * n_out].reshape(n_in, n_out).copy()
    b = params[ob:ob + n_out].copy()
    rng = np.random.default_rng(0)
    x = np.maximum(rng.normal(size=n_in), 0.0).astype(np.float32)  # about half zero, as after ReLU
    work = program.work
    work[0, :n_in] = x
    index = compiled.unpack(program.arrays)[7]

    @njit
    def hundred(params, layer, src, dst, index):
        for _ in range(100):
            compiled._dense(params, layer, src, dst, index, True)

    layer = layers[row].copy()
    hundred(params, layer, work[0], work[1], index)
    np.testing.assert_allclose(work[1, :n_out], np.maximum(x @ w + b, 0), rtol=1e-4, atol=1e-4)
    time.sleep(0.5)
    ours = latency(lambda: hundred(params, layer, work[0], work[1], index), repeat=repeat // 10)
    base = latency(lambda: np.maximum(x @ w + b, 0.0), repeat=repeat)
    return {"name": "dense-256x256", "unit": "us", "p50": ours["p50"] / 100,
            "baseline": base["p50"], "ratio_to_baseline": ours["p50"] / 100 / base["p50"],
            "nonzero_inputs": int((x != 0).sum()), **env}


def _violation_row(sc, switch, z, u_nom, repeat: int, env: dict) -> dict:
    """One state's decision plus the violation monitor's check of the observed opponent action
    (``shield.recovery``: the bound test per step, both shields the same value decision so that
    only the monitor differs), against the decision alone in the same run."""
    from shield.recovery import RecoveringShield

    guard = RecoveringShield(switch, switch)
    guard.reset(1)
    rng = np.random.default_rng(0)
    m_o = sc.dynamics.opponent
    u_o = rng.uniform(m_o.control_lower, m_o.control_upper, size=(200, m_o.control_dim))
    i, j = [0], [0]

    def plain():
        k = i[0] % 200
        i[0] += 1
        switch.filter(z[k], u_nom[k])

    def monitored():
        k = j[0] % 200
        j[0] += 1
        guard.filter(z[k], u_nom[k])
        guard.observe(None, u_o[k:k + 1])

    time.sleep(0.5)
    base = latency(plain, repeat=repeat)
    res = latency(monitored, repeat=repeat)
    return {"name": "value-decision-violation-monitor", "unit": "us", "p50": res["p50"],
            "p99": res["p99"], "baseline": "value-decision without the monitor (this run)",
            "baseline_p50": base["p50"], "overhead_p50_us": res["p50"] - base["p50"],
            "ratio": res["p50"] / base["p50"], "target": "(reported: the monitor's cost)",
            **_tail(res), **env}


def run(quick: bool = False) -> list[dict]:
    from shield.core import Shield
    from shield.monitors import RolloutMonitor
    from shield.wrappers import ShieldedPolicy

    repeat = 500 if quick else 5000
    name, game = bundled_game()
    sc = game.scenario
    env = dict(environment(), checkpoint=name)
    z = sc.sample_initial(0, range(200))
    u_fb = game.control(z)
    q_fb = game.q_value(z, u_fb)
    # a nominal that is rejected on about half of the states: accelerate hard
    u_nom = np.tile(sc.dynamics.ego.control_upper * np.array([1.0, 0.0]), (200, 1))
    q_nom = game.q_value(z, u_nom)
    margin = float(np.median(q_nom))
    rows = []

    switch = Shield(sc, fallback=game, value_function=game, margin=margin)
    i = [0]

    def decide():
        k = i[0] % 200
        i[0] += 1
        switch.filter_single(z.physical[k], z.belief[k], u_nom[k])

    obs = game.observation(z)
    j = [0]

    def bare():
        k = j[0] % 200
        j[0] += 1
        _bare_forward(game, obs[k], u_nom[k])

    kernels = compiled_forward(game, switch, z, u_nom)
    # the single-thread measurements first, the numpy baseline last: numpy's BLAS threads keep
    # spinning for a while after its calls and slowed the next measurement by up to 1.6x (p50)
    # and 4x (p99) when it ran first (a scratch run); the pause lets the batched set-up settle
    time.sleep(0.5)
    ours = latency(decide, repeat=repeat)
    kern = latency(kernels, repeat=repeat) if kernels is not None else None
    base = latency(bare, repeat=repeat)
    row = {"name": "value-decision", "unit": "us", "p50": ours["p50"], "p99": ours["p99"],
           "baseline": base["p50"], "ratio_to_baseline": ours["p50"] / base["p50"],
           "compiled": switch.compiled, "rejected_fraction": float(np.mean(q_nom < margin)),
           **target("p50 <= 15 us, p99 <= 30 us, ratio_to_baseline <= 1.5", ("p50", "<=", 15),
                    ("p99", "<=", 30), ("ratio_to_baseline", "<=", 1.5)),
           **_tail(ours), **env}
    if kern is not None:
        row.update(kernels_p50=kern["p50"], kernels_p99=kern["p99"],
                   ratio_to_kernels=ours["p50"] / kern["p50"])
    rows.append(row)

    for label, fixed in (("value-decision-certified", -np.inf), ("value-decision-rejected",
                                                                   np.inf)):
        one = Shield(sc, fallback=game, value_function=game, margin=float(np.sign(fixed) * 1e9))
        n_iter = [0]

        def decide_one(one=one, n_iter=n_iter):
            k = n_iter[0] % 200
            n_iter[0] += 1
            one.filter_single(z.physical[k], z.belief[k], u_nom[k])

        time.sleep(0.5)
        res = latency(decide_one, repeat=repeat)
        rows.append({"name": label, "unit": "us", "p50": res["p50"], "p99": res["p99"],
                     "compiled": one.compiled, "target": "(reported: the two modes of "
                     "value-decision)", **_tail(res), **env})
    rows.append(_violation_row(sc, switch, z, u_nom, repeat, env))
    rows.append(_dense_row(game, repeat, env))

    rejected = np.flatnonzero((q_nom < margin) & (q_fb >= margin))
    if rejected.size == 0:
        rejected = np.arange(200)
    for label, backend in (("blend-step", "closed-form"),
                           ("blend-step-qpsolvers", "osqp-persistent")):
        blend = Shield(sc, fallback=game, value_function=game, mode="blend", margin=margin,
                       qp_backend=backend)
        k_iter = iter(np.resize(rejected, repeat + 100))

        def step(blend=blend, k_iter=k_iter):
            k = next(k_iter)
            blend.filter_single(z.physical[k], z.belief[k], u_nom[k])

        time.sleep(0.5)  # let numpy's BLAS threads settle (see value-decision)
        res = latency(step, repeat=repeat, warmup=50)
        counts = blend.filter(z[rejected], u_nom[rejected]).reasons()
        goal = (target("p99 <= 50 us", ("p99", "<=", 50)) if backend == "closed-form"
                else {"target": "(reported: the general QP path, beside the closed form's)"})
        rows.append({"name": label, "unit": "us", "p50": res["p50"], "p99": res["p99"],
                     "compiled": blend.compiled,
                     "blended_fraction": counts.count("BLENDED") / len(counts),
                     **goal, **_tail(res), **env})

    monitor = RolloutMonitor(sc, game, game, horizon=20)
    m = [0]

    def rollout():
        k = m[0] % 200
        m[0] += 1
        monitor.check(z[k:k + 1], u_nom[k:k + 1])

    time.sleep(0.5)
    res = latency(rollout, repeat=max(repeat // 5, 50), warmup=10)
    rows.append({"name": "rollout-monitor-h20", "unit": "us", "p50": res["p50"],
                 "p99": res["p99"], "compiled": monitor.compiled,
                 **target("p50 <= 1000 us", ("p50", "<=", 1000)),
                 **_tail(res), **env})

    # the same check imagining the bound strategies too (shield.adversaries): what the
    # "source+bound" certificate costs against the single learned adversary, same run
    from shield.adversaries import AdversarySet, bound_adversaries

    members = (game, *bound_adversaries(sc))
    bound_monitor = RolloutMonitor(sc, game, AdversarySet(members), horizon=20)

    def rollout_bound():
        k = m[0] % 200
        m[0] += 1
        bound_monitor.check(z[k:k + 1], u_nom[k:k + 1])

    res_b = latency(rollout_bound, repeat=max(repeat // 5, 50), warmup=10)
    rows.append({"name": "rollout-monitor-h20-bound-set", "unit": "us", "p50": res_b["p50"],
                 "p99": res_b["p99"], "members": len(members), "compiled": bound_monitor.compiled,
                 "baseline": "rollout-monitor-h20 (this run)", "baseline_p50": res["p50"],
                 "ratio": res_b["p50"] / res["p50"], **_tail(res_b), **env})

    from learned_values.isaacs.policies import LearnedOpponent
    from planners import LaneKeeper

    trials = 200 if quick else 1000
    long = sc.with_time_limit(10.0)
    long = dataclasses.replace(long, margins=dataclasses.replace(long.margins,
                                                                 completion_x=np.inf))
    policy = ShieldedPolicy(LaneKeeper(), Shield(long, fallback=game, value_function=game))
    t0 = time.perf_counter()
    result = simulate(long, policy, LearnedOpponent(game, projected=True), seed=0,
                      trials=range(trials), record=False)
    rows.append({"name": f"eval-shielded-{trials}x100", "unit": "s",
                 "value": time.perf_counter() - t0, "steps": int(result.active_steps.max()),
                 **target("value < 1 s", ("value", "<", 1)), **env})
    return rows


__all__ = ["run"]
