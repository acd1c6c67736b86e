"""Use the game model inside your own simulation loop (no shield yet): belief update, inferred
bound, dynamics and margins, one trial at a time. Run: python examples/own_loop.py"""

import numpy as np

import games

scenario = games.scenario("crossing-18d")
space, updater, margins = scenario.hypotheses, scenario.updater, scenario.margins
z0 = scenario.sample_initial(seed=0, trials=[0])
x, b = z0.physical[0], z0.belief[0]


def my_controller(x):
    return np.array([np.clip(15.0 - x[2], -6, 4), np.clip(-2.0 * x[4], -2.5, 2.5)])


violations = 0
for t in range(100):
    u_ego = my_controller(x)
    u_human = np.array([0.0, -1.5])
    bound = space.inferred_bound(x, b)
    violations += int(not bound.contains(u_human))  # the inference hypothesis was violated
    b = updater.update(b, x, u_human)
    x = scenario.dynamics.step(x, u_ego, u_human)
    if margins.failure(x) < 0:
        print(f"failure at t = {(t + 1) * scenario.dt:.1f} s")
        break
    if margins.target(x) >= 0:
        print(f"completed at t = {(t + 1) * scenario.dt:.1f} s")
        break
print(f"steps on which the human left the inferred bound: {violations}")
print("final type belief (pedestrian, segway):", np.round(b[:2], 3))
