"""A trained network game as CasADi functions whose weights are parameters.

The networks of ``LearnedGame.network_description()`` (``shield.protocols.NetworkGame``: the
opponent actor, the twin critic and the ego actor, ReLU MLPs with the input normalisation folded
into the first layer) written as CasADi MX graphs in which every weight and bias, and the actors'
action constants, are entries of one parameter vector ``p``. The graph depends only on the layer
shapes (``NetworkLayout``): a checkpoint of the same architecture is swapped in by passing its
``parameters_of(description)``, without rebuilding or recompiling anything. Derivatives are
CasADi's exact ones (ReLU' = 1 where its input is positive, 0 elsewhere).

Math, with the observation ``o = [x, b[observation_index]]``::

    mlp(y)   = W_L' relu(... relu(W_1' y + b_1) ...) + b_L          (W_k: (in, out))
    pi_e(o)  = clip(mid_e + half_e * tanh(mlp_ego(o)), lower_e, upper_e)
    pi_o(o)  = clip(mid_o + half_o * tanh(mlp_opp(o)), lower_o, upper_o)
    Q(z, u)  = min(mlp_c1([o, u, pi_o(o)]), mlp_c2([o, u, pi_o(o)]))   (the twins' minimum)
    V(z)     = Q(z, pi_e(o))

exactly as ``LearnedGame.q_value`` / ``value`` / ``control`` / ``action`` (which compute in
float32; here everything is float64, so the two agree to float32 rounding: a test checks 1e-5
at random states of crossing-18d, and the gradient against central differences).

Parameter layout (``parameters_of``): the networks in the order opponent actor, critic twin 1,
critic twin 2, ego actor; per layer ``W`` in column-major order (``W.ravel(order="F")``) then
``b``; then ``ego_mid, ego_half_range, ego_lower, ego_upper, opponent_mid, opponent_half_range,
opponent_lower, opponent_upper``.

Importing this module imports casadi, not torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["NetworkLayout", "CasadiNetworkGame", "parameters_of", "layout_of"]

_NETWORKS = ("opponent", "critic_1", "critic_2", "ego")


@dataclass(frozen=True)
class NetworkLayout:
    """What the CasADi graph depends on: the layer shapes ``(in, out)`` of each network (order
    of ``_NETWORKS``), the physical and belief dimensions and the observation's belief index."""

    shapes: tuple[tuple[tuple[int, int], ...], ...]
    state_dim: int
    belief_dim: int
    observation_index: tuple[int, ...]
    ego_dim: int
    opponent_dim: int

    @property
    def parameter_count(self) -> int:
        return (sum(i * o + o for net in self.shapes for i, o in net)
                + 4 * (self.ego_dim + self.opponent_dim))


def _networks(description) -> tuple[list, ...]:
    twins = tuple(description.critic_layers)
    if len(twins) != 2:
        raise ValueError(f"critic_layers: expected two twins, got {len(twins)}")
    return (list(description.opponent_layers), list(twins[0]), list(twins[1]),
            list(description.ego_layers))


def layout_of(description, belief_dim: int) -> NetworkLayout:
    """The layout of a ``network_description()`` for beliefs of ``belief_dim`` entries."""
    nets = _networks(description)
    shapes = tuple(tuple((int(np.shape(w)[0]), int(np.shape(w)[1])) for w, _ in net)
                   for net in nets)
    return NetworkLayout(shapes=shapes, state_dim=int(description.state_dim),
                         belief_dim=int(belief_dim),
                         observation_index=tuple(int(i) for i in description.observation_index),
                         ego_dim=int(np.size(description.ego_mid)),
                         opponent_dim=int(np.size(description.opponent_mid)))


def parameters_of(description) -> np.ndarray:
    """The flat float64 parameter vector of a ``network_description()`` (module docstring)."""
    parts = []
    for net in _networks(description):
        for w, b in net:
            parts += [np.asarray(w, np.float64).ravel(order="F"),
                      np.asarray(b, np.float64).ravel()]
    for name in ("ego_mid", "ego_half_range", "ego_lower", "ego_upper", "opponent_mid",
                 "opponent_half_range", "opponent_lower", "opponent_upper"):
        parts.append(np.asarray(getattr(description, name), np.float64).ravel())
    return np.concatenate(parts)


class CasadiNetworkGame:
    """The module docstring's functions for one layout; ``parameters`` the vector they were
    built with (any checkpoint of the same layout can be passed in its place).

    Functions (each takes the parameter vector ``p`` last; column vectors):

    * ``q(x (n), b (nb), u (m_e), p) -> Q``; ``value(x, b, p) -> V``;
    * ``ego_action(x, b, p) -> u_e (m_e)``; ``opponent_action(x, b, p) -> u_o (m_o)``.
    """

    def __init__(self, description, belief_dim: int):
        self.layout = layout_of(description, belief_dim)
        self.parameters = parameters_of(description)
        if self.parameters.size != self.layout.parameter_count:
            raise ValueError(f"network description: expected {self.layout.parameter_count} "
                             f"parameters for its layout, got {self.parameters.size}")
        lay = self.layout
        x = ca.MX.sym("x", lay.state_dim)
        b = ca.MX.sym("b", lay.belief_dim)
        u = ca.MX.sym("u", lay.ego_dim)
        p = ca.MX.sym("p", lay.parameter_count)
        nets, offset = [], 0
        for shapes in lay.shapes:
            layers = []
            for i, o in shapes:
                w = ca.reshape(p[offset:offset + i * o], i, o)
                offset += i * o
                layers.append((w, p[offset:offset + o]))
                offset += o
            nets.append(layers)
        consts = []
        for m in (lay.ego_dim,) * 4 + (lay.opponent_dim,) * 4:
            consts.append(p[offset:offset + m])
            offset += m
        e_mid, e_half, e_lo, e_hi, o_mid, o_half, o_lo, o_hi = consts

        index = list(lay.observation_index)
        obs = ca.vertcat(x, b[index]) if index else x
        opp, c1, c2, ego = nets
        u_o = ca.fmin(ca.fmax(o_mid + o_half * ca.tanh(_mlp(opp, obs)), o_lo), o_hi)
        u_e = ca.fmin(ca.fmax(e_mid + e_half * ca.tanh(_mlp(ego, obs)), e_lo), e_hi)

        def twin_min(control):
            y = ca.vertcat(obs, control, u_o)
            return ca.fmin(_mlp(c1, y), _mlp(c2, y))

        self.q = ca.Function("q", [x, b, u, p], [twin_min(u)], ["x", "b", "u", "p"], ["q"])
        self.value = ca.Function("value", [x, b, p], [twin_min(u_e)], ["x", "b", "p"], ["v"])
        self.ego_action = ca.Function("ego_action", [x, b, p], [u_e], ["x", "b", "p"], ["u"])
        self.opponent_action = ca.Function("opponent_action", [x, b, p], [u_o],
                                           ["x", "b", "p"], ["u"])

    def parameters_for(self, description) -> np.ndarray:
        """``parameters_of(description)`` after checking that its layout is this one."""
        other = layout_of(description, self.layout.belief_dim)
        if other != self.layout:
            raise ValueError(f"network description: expected the layout {self.layout}, got "
                             f"{other}")
        return parameters_of(description)


def _mlp(layers, y):
    for k, (w, b) in enumerate(layers):
        y = ca.mtimes(w.T, y) + b
        if k < len(layers) - 1:
            y = ca.fmax(y, 0)
    return y
