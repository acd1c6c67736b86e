"""The mode networks as what the shield needs: a value function, a fallback and an adversary.

``ModeGame(scenario, actor, adversary, critic)`` wraps the permutation-invariant networks of
``mode_networks`` (``ModeEgoActor``, ``ModeAdversary``, ``TwinModeCritic``) on
``intersection-neural`` (or ``-free``) into the protocols of ``shield.protocols``, with numpy
float64 at the boundary (``z`` a batched ``games.JointState``, controls ``(N, 2)``)::

    control(z)          = pi_e(z)                         the ego actor's deterministic action
    action(z, u_e)      = pi_o(z, u_e)                    the adversary's most probable component's
                                                          squashed mean (inside the inferred bound)
    q_value(z, u_e)     = min_i Q_i(z, u_e, pi_o(z, u_e)) the twin critic's minimum
    value(z)            = q_value(z, control(z))

``q_value_and_gradient(z, u_e)`` gives ``q_value`` and its gradient with respect to ``u_e``
(for ``mpc-vc``'s sequential linearisation, ``dgshield.plugins.value_constrained``): the total
derivative of ``u_e -> min_i Q_i(z, u_e, pi_o(z, u_e))``, *through* the adversary's answer
(its squashed mean moves with ``u_e``; its mixture component, an argmax, and its set are
piecewise constant in ``u_e`` and contribute nothing), of the smaller twin: by a hand-derived
forward-mode derivative of the numpy twin with ``backend="numpy"``
(``NumpyModeNetworks.q_value_and_gradient``), by torch autograd with ``backend="torch"``
(``autograd_q_value_and_gradient``, on either backend; the two agree to float32 rounding).
It is the derivative of exactly the function ``q_value`` evaluates, so a linearisation is
checked against the same Q (on crossing-18d, ``LearnedGame.q_value_and_gradient``, the opponent
actor does not see ``u_e`` and the total derivative is the critic's own).

On a game with an admissible set (``intersection-neural``'s lane discipline) the adversary is
given ``A(x)`` (``mode_networks.admissible_bounds``) on every call, so its actions lie in the
scenario's inferred bound; the adapter refuses an adversary built for the other kind of game.

A trained checkpoint of the ISAACS trainer (``dgshield train --scenario intersection-neural``)
loads with ``checkpoint.load_mode_game(path, scenario)`` (``trained=True``; the checkpoint's
learning dynamics are checked against the scenario's updater). ``untrained_mode_game`` builds
the networks with random weights **as a latency stand-in only**. Its values are meaningless
(``trained`` is False and ``describe()`` says so); a shield built on it measures what a
decision costs, never whether it is safe.

``backend="numpy"`` runs the same networks through ``mode_networks_numpy`` (a float32 numpy twin
of the forward passes, tested equal to torch) instead of torch.
"""

from __future__ import annotations

import numpy as np

from games.joint import JointState
from games.scenario import Scenario

__all__ = ["ModeGame", "untrained_mode_game"]

BACKENDS = ("torch", "numpy")


class ModeGame:
    """Value function, fallback and imagined adversary from the mode networks (module docstring).

    ``trained``: whether the networks were trained (recorded by ``describe``; an untrained game
    is a latency stand-in); ``backend``: ``"torch"`` or ``"numpy"``.
    """

    def __init__(self, scenario: Scenario, actor, adversary, critic, *, trained: bool,
                 backend: str = "torch"):
        from .mode_networks import ModeAdversary, ModeEgoActor, TwinModeCritic

        if not isinstance(actor, ModeEgoActor):
            raise TypeError(f"actor: expected a ModeEgoActor, got {type(actor).__name__}")
        if not isinstance(adversary, ModeAdversary):
            raise TypeError(f"adversary: expected a ModeAdversary, got "
                            f"{type(adversary).__name__}")
        if not isinstance(critic, TwinModeCritic):
            raise TypeError(f"critic: expected a TwinModeCritic, got {type(critic).__name__}")
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        space = scenario.hypotheses
        layout = actor.inputs.layout
        n = scenario.dynamics.state_dim
        if layout.state_dim != n or layout.belief_dim != space.belief_dim:
            raise ValueError(f"actor: expected a mode layout of this scenario (state {n}, belief "
                             f"{space.belief_dim}), got state {layout.state_dim}, belief "
                             f"{layout.belief_dim}")
        for name, net in (("adversary", adversary), ("critic", critic.twins[0]),
                          ("critic", critic.twins[1])):
            if net.inputs.layout != layout:
                raise ValueError(f"{name}: expected the actor's mode layout {layout}, got "
                                 f"{net.inputs.layout}")
        if adversary.admissible != (space.admissible is not None):
            raise ValueError(f"adversary: expected admissible={space.admissible is not None} on "
                             f"{scenario.name} (its hypothesis space "
                             f"{'has' if space.admissible is not None else 'has no'} admissible "
                             f"set), got admissible={adversary.admissible}")
        self.scenario, self.trained, self.backend = scenario, bool(trained), backend
        # used as given (no .eval(): the networks have no dropout or batch norm, and a trainer's
        # networks must not change mode behind its back)
        self.actor, self.adversary, self.critic = actor, adversary, critic
        ego = scenario.dynamics.ego
        self._lo, self._hi = ego.control_lower, ego.control_upper
        self._n, self._nb, self._m = n, space.belief_dim, ego.control_dim
        self._space = space
        self._numpy = None
        if backend == "numpy":
            from .mode_networks_numpy import NumpyModeNetworks

            self._numpy = NumpyModeNetworks(actor, adversary, critic)

    def describe(self) -> dict:
        """JSON-ready record: what the networks are and whether their values mean anything."""
        return {"value_source": "mode networks (learned_values.isaacs.mode_networks)",
                "trained": self.trained, "backend": self.backend,
                "note": None if self.trained else
                "untrained random weights: a latency stand-in, its values mean nothing"}

    # --- input checks ---------------------------------------------------------------------------
    def _joint(self, z: JointState) -> np.ndarray:
        x, b = np.asarray(z.physical, dtype=np.float64), np.asarray(z.belief, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self._n or b.shape != (x.shape[0], self._nb):
            raise ValueError(f"z: expected physical (N, {self._n}) and belief (N, {self._nb}), "
                             f"got {x.shape}, {b.shape}")
        return np.concatenate([x, b], axis=-1)

    def _controls(self, u, n: int, name: str) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (n, self._m):
            raise ValueError(f"{name}: expected shape {(n, self._m)}, got {u.shape}")
        return u

    def _admissible(self, z: JointState):
        if self._space.admissible is None:
            return None
        lo, hi = self._space.admissible_box(np.asarray(z.physical, float),
                                            np.asarray(z.belief, float))
        return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)

    # --- the networks (numpy float64 in and out) -------------------------------------------------
    def _actor(self, joint):
        if self._numpy is not None:
            return self._numpy.actor(joint)
        import torch

        with torch.no_grad():
            return self.actor.deterministic(torch.as_tensor(joint, dtype=torch.float32)).numpy()

    def _adversary(self, joint, u_e, admissible):
        if self._numpy is not None:
            return self._numpy.adversary(joint, u_e, admissible)
        import torch

        f32 = torch.float32
        with torch.no_grad():
            return self.adversary.deterministic(torch.as_tensor(joint, dtype=f32),
                                                torch.as_tensor(u_e, dtype=f32),
                                                _tensors(admissible)).numpy()

    def _critic(self, joint, u_e, u_o):
        if self._numpy is not None:
            return self._numpy.critic(joint, u_e, u_o)
        import torch

        f32 = torch.float32
        with torch.no_grad():
            q = self.critic(torch.as_tensor(joint, dtype=f32), torch.as_tensor(u_e, dtype=f32),
                            torch.as_tensor(u_o, dtype=f32))
        return q.min(dim=0).values.numpy()

    # --- shield.protocols -----------------------------------------------------------------------
    def control(self, z: JointState) -> np.ndarray:
        """``(N, m_e)``: the ego actor's deterministic action (the fallback)."""
        u = np.asarray(self._actor(self._joint(z)), dtype=np.float64)
        return np.clip(u, self._lo, self._hi)

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        """``(N, m_o)``: the imagined adversary's answer to ``ego_control``."""
        joint = self._joint(z)
        u_e = self._controls(ego_control, joint.shape[0], "ego_control")
        return np.asarray(self._adversary(joint, u_e, self._admissible(z)), dtype=np.float64)

    def q_value(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        """``(N,)``: the twin critic's minimum at ``(z, u_e, adversary(z, u_e))``."""
        joint = self._joint(z)
        u_e = self._controls(ego_control, joint.shape[0], "ego_control")
        u_o = self._adversary(joint, u_e, self._admissible(z))
        return np.asarray(self._critic(joint, u_e, u_o), dtype=np.float64)

    def value(self, z: JointState) -> np.ndarray:
        """``(N,)``: ``q_value(z, control(z))``."""
        return self.q_value(z, self.control(z))

    def q_value_and_gradient(self, z: JointState, ego_control: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """``(q (N,), dq/du_e (N, m_e))``: ``q_value`` (the same bits) and its total derivative
        in ``u_e``, through the adversary's answer (module docstring): with the numpy backend
        by ``NumpyModeNetworks.q_value_and_gradient`` (forward mode, hand-derived), with torch
        by ``autograd_q_value_and_gradient``. Each row's gradient is its own trial's (the
        networks mix no trials)."""
        if self._numpy is None:
            return self.autograd_q_value_and_gradient(z, ego_control)
        joint = self._joint(z)
        u_e = self._controls(ego_control, joint.shape[0], "ego_control")
        return self._numpy.q_value_and_gradient(joint, u_e, self._admissible(z))

    def autograd_q_value_and_gradient(self, z: JointState, ego_control: np.ndarray
                                      ) -> tuple[np.ndarray, np.ndarray]:
        """``q_value_and_gradient`` by torch autograd on the float32 torch networks, whatever
        the backend (``q`` the torch networks' value; the numpy backend's reference)."""
        joint = self._joint(z)
        u_e = self._controls(ego_control, joint.shape[0], "ego_control")
        return _autograd_q_and_gradient(self.adversary, self.critic, joint, u_e,
                                        self._admissible(z))


def _autograd_q_and_gradient(adversary, critic, joint, u_e, admissible):
    """``(q (B,), dq/du_e (B, m_e))`` of the torch networks at float64 ``joint``, ``u_e`` and
    ``admissible`` (``(lower, upper)`` or None), by autograd, float64 out."""
    import torch

    f32 = torch.float32
    zt = torch.as_tensor(joint, dtype=f32)
    u = torch.tensor(u_e, dtype=f32, requires_grad=True)
    with torch.enable_grad():
        u_o = adversary.deterministic(zt, u, _tensors(admissible))
        q = critic(zt, u, u_o).min(dim=0).values
        (grad,) = torch.autograd.grad(q.sum(), u)
    return (np.asarray(q.detach().numpy(), dtype=np.float64),
            np.asarray(grad.numpy(), dtype=np.float64))


def _tensors(admissible):
    """``(lower, upper)`` as float32 tensors (the adversary's ``admissible`` input), or None."""
    import torch

    if admissible is None:
        return None
    return tuple(torch.from_numpy(np.array(v, dtype=np.float32)) for v in admissible)


def untrained_mode_game(scenario: Scenario, *, seed: int = 0, hidden: int = 128,
                        head: tuple[int, ...] = (128,), backend: str = "torch") -> ModeGame:
    """A ``ModeGame`` of randomly initialised networks at the documented default size (hidden
    128, head 128): **a latency stand-in, not a value** (module docstring). ``seed`` seeds torch's
    initialisation (the global generator's state is restored afterwards)."""
    import torch

    from games.scenarios import intersection as ix

    from .mode_networks import ModeAdversary, ModeEgoActor, TwinModeCritic
    from .networks import Normalizer

    space = scenario.hypotheses
    layout = ix.mode_layout(space.families[0].size)
    ego, opp = scenario.dynamics.ego, scenario.dynamics.opponent
    ego_box = (ego.control_lower, ego.control_upper)
    opp_box = (opp.control_lower, opp.control_upper)
    # positions / 20 m, speeds / 10 m/s, headings as they are (as tests/test_mode_networks.py)
    n = scenario.dynamics.state_dim
    norm = Normalizer(np.zeros(n, np.float32),
                      np.resize(np.array([20, 20, 10, 1], np.float32), n))
    state = torch.random.get_rng_state()
    try:
        torch.manual_seed(seed)
        actor = ModeEgoActor(layout, norm, ego_box, opp_box, ix.MODE_THRESHOLD, hidden, head)
        adversary = ModeAdversary(layout, norm, ego_box, opp_box, ix.MODE_THRESHOLD,
                                  ix.MODE_HALF_WIDTH, hidden, head,
                                  admissible=space.admissible is not None)
        critic = TwinModeCritic(layout, norm, ego_box, opp_box, ix.MODE_THRESHOLD,
                                ego.state_dim, hidden, head)
    finally:
        torch.random.set_rng_state(state)
    return ModeGame(scenario, actor, adversary, critic, trained=False, backend=backend)
