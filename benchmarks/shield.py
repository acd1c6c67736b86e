"""``dgshield bench shield``: the shield's latency with the bundled learned networks.

The networks are the bundled ISAACS checkpoint (crossing-18d Deception Game if bundled, else the
crossing-5d one): two 3x256 actors and a twin 3x128 critic, numpy inference.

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
* ``eval-shielded-1000x100`` (s): 1000 trials x 100 steps of the lane keeper shielded by the
  learned value (value switch) against the learned belief adversary (batched numpy); target < 1 s.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from games.simulate import simulate

from ._timing import environment, latency


def _bundled():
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
    u_o = game._opp.single(obs)
    return game._critic.q_single(obs, u_nom, u_o), game._ego.single(obs)


def _compiled_forward(game, shield, z, u_nom):
    """The compiled networks alone (``learned_values.isaacs.compiled``: Q of the nominal, and the
    fallback action where the shield rejects it), without the shield's checks: the floor of the
    compiled decision. None without numba."""
    from learned_values.isaacs import compiled

    program = game.compiled_program()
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


def run(quick: bool = False) -> list[dict]:
    from shield.core import Shield
    from shield.monitors import RolloutMonitor
    from shield.wrappers import ShieldedPolicy

    repeat = 500 if quick else 5000
    name, game = _bundled()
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

    kernels = _compiled_forward(game, switch, z, u_nom)
    # the single-thread measurements first, the numpy baseline last: numpy's BLAS threads keep
    # spinning for a while after its calls and slowed the next measurement by up to 1.6x (p50)
    # and 4x (p99) when it ran first; the pause lets the set-up's batched calls settle
    time.sleep(0.5)
    ours = latency(decide, repeat=repeat)
    kern = latency(kernels, repeat=repeat) if kernels is not None else None
    base = latency(bare, repeat=repeat)
    row = {"name": "value-decision", "unit": "us", "p50": ours["p50"], "p99": ours["p99"],
           "baseline": base["p50"], "ratio_to_baseline": ours["p50"] / base["p50"],
           "compiled": switch.compiled, "rejected_fraction": float(np.mean(q_nom < margin)),
           "target": "p50 <= 15, p99 <= 30, ratio <= 1.5", **env}
    if kern is not None:
        row.update(kernels_p50=kern["p50"], kernels_p99=kern["p99"],
                   ratio_to_kernels=ours["p50"] / kern["p50"])
    rows.append(row)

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
        rows.append({"name": label, "unit": "us", "p50": res["p50"], "p99": res["p99"],
                     "compiled": blend.compiled,
                     "blended_fraction": counts.count("BLENDED") / len(counts),
                     "target": "p99 <= 50 (closed form)", **env})

    monitor = RolloutMonitor(sc, game, game, horizon=20)
    m = [0]

    def rollout():
        k = m[0] % 200
        m[0] += 1
        monitor.check(z[k:k + 1], u_nom[k:k + 1])

    time.sleep(0.5)
    res = latency(rollout, repeat=max(repeat // 5, 50), warmup=10)
    rows.append({"name": "rollout-monitor-h20", "unit": "us", "p50": res["p50"],
                 "p99": res["p99"], "compiled": monitor.compiled, "target": "p50 <= 1000",
                 **env})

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
                 "target": "value < 1", **env})
    return rows


__all__ = ["run"]
