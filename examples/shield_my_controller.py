"""Shield your own controller in a plain loop (crossing-18d, bundled learned value)."""
import numpy as np

import dgshield
import games
from planners import NoisilyRationalHuman

scenario = games.scenario("crossing-18d")
# the shield of the bundled value source, with the configuration calibrated for it (stored in its
# checkpoint); pass ShieldConfig fields to override: dgshield.make_shield(..., shield_overrides={})
guard = dgshield.make_shield("deception-game", scenario)
print("shield:", guard.describe()["config"])

def my_controller(x):  # full speed ahead, wheel straight
    return np.array([np.clip(20.0 - x[2], -6, 4), np.clip(-1.5 * x[4], -2.5, 2.5)])

human, z = NoisilyRationalHuman(), scenario.sample_initial(seed=1, trials=[0])
human.reset(scenario, z, np.array([0]), seed=1)
for t in range(scenario.max_steps):
    decision = guard.filter(z[0], my_controller(z.physical[0]))
    z, u_o = scenario.game.step(z, decision.control[None], human.act(z, None, t), project=False)
    guard.observe(None, u_o[0])  # the human's applied action: the violation monitor's input
    if decision.intervened:
        print(f"t = {t * scenario.dt:.1f} s: {decision.reasons()[0]}")
    g, l = scenario.margins.failure(z.physical)[0], scenario.margins.target(z.physical)[0]
    if g < 0 or l >= 0:
        break
print("failed" if g < 0 else "completed" if l >= 0 else "timed out", f"at {(t + 1) * 0.1:.1f} s")
