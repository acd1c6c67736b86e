"""The value-constrained MPC (``mpc-vc``) driving a Gymnasium episode of crossing-5d.

``mpc-vc`` asks the exact Deception Game value inside the MPC's optimisation that its first
control keep Q(z, u_0) >= margin, and the post-hoc shield of the same value source stays behind
it as the last line of defence. Any ego of the registry acts on a batch of joint states, so the
loop reads the environment's state with ``get_state()`` and tells the ego the opponent's action
after each step (its shield's violation monitor needs it).
Run: python examples/gym_value_constrained.py
"""

import gymnasium
import numpy as np

import dgshield  # noqa: F401  (registers the environments)
from dgshield.registry import make_ego

env = gymnasium.make("dgshield/Crossing5D-v0", opponent="belief-adversary")
scenario = env.unwrapped.scenario
ego = make_ego("mpc-vc", scenario)
for episode in range(3):
    obs, info = env.reset(seed=0, options={"trial": episode})
    z = env.unwrapped.get_state()
    ego.reset(scenario, z[None] if z.physical.ndim == 1 else z, [episode], 0)
    steps, post_hoc = 0, 0
    while True:
        z = env.unwrapped.get_state()
        batch = z[None] if z.physical.ndim == 1 else z
        decision = ego.act(batch, steps)
        control = np.asarray(getattr(decision, "control", decision), float)[0]
        post_hoc += bool(np.asarray(getattr(decision, "intervened", [False]))[0])
        obs, reward, terminated, truncated, info = env.step(control)
        if hasattr(ego, "observe"):  # the shield's violation monitor sees the opponent's action
            ego.observe(batch, np.asarray(info["opponent_action"], float)[None], np.ones(1, bool))
        steps += 1
        if terminated or truncated:
            break
    outcome = "failed" if info["failed"] else "completed" if info["completed"] else "timed out"
    print(f"episode {episode}: {outcome} after {steps * scenario.dt:.1f} s; the post-hoc shield "
          f"changed the MPC's control on {post_hoc} of {steps} steps")
