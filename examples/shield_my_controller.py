"""Shield your own controller in a plain loop (crossing-18d, learned Deception Game value).
Run: python examples/shield_my_controller.py"""

import numpy as np

import games
import shield
from planners import NoisilyRationalHuman

scenario = games.scenario("crossing-18d")
source = shield.make_value_source("deception-game", scenario)   # bundled learned value
guard = shield.Shield(scenario, fallback=source.fallback, value_function=source.value_function,
                      adversary=source.adversary, monitor="rollout", horizon=20)

def my_controller(x):                                   # full speed ahead, keep the lane
    return np.array([np.clip(20.0 - x[2], -6, 4), np.clip(-1.5 * x[4], -2.5, 2.5)])

human = NoisilyRationalHuman()
z = scenario.sample_initial(seed=1, trials=[0])
human.reset(scenario, z, np.array([0]), seed=1)
for t in range(scenario.max_steps):
    decision = guard.filter(z[0], my_controller(z.physical[0]))
    u_human = human.act(z, decision.control[None], t)
    z, _ = scenario.game.step(z, decision.control[None], u_human, project=False)
    if decision.intervened:
        print(f"t={t * scenario.dt:4.1f} s  shield: {decision.reasons()[0]}")
    if scenario.margins.failure(z.physical)[0] < 0 or scenario.margins.target(z.physical)[0] >= 0:
        break
failed = scenario.margins.failure(z.physical)[0] < 0
print("failed" if failed else "safe", f"at t = {(t + 1) * scenario.dt:.1f} s")
