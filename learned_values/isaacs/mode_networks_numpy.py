"""A numpy twin of the mode networks' deterministic forward passes (for batch-1 latency).

``NumpyModeNetworks(actor, adversary, critic)`` copies the weights of a ``ModeEgoActor``, a
``ModeAdversary`` and a ``TwinModeCritic`` (``mode_networks``) into float32 arrays and computes,
with the same formulas in the same order (``mode_networks``' module docstring):

* ``actor(z) -> (B, m_e)``: ``ModeEgoActor.deterministic``;
* ``adversary(z, u_e, admissible) -> (B, m_o)``: ``ModeAdversary.deterministic`` (the most
  probable active component's squashed mean, the relaxations included); ``admissible`` is
  ``(lower, upper)`` ``(B, m_o)`` on a game with an admissible set, else None;
* ``critic(z, u_e, u_o) -> (B,)``: the minimum of the twin ``ModeCritic`` s;
* ``q_value_and_gradient(z, u_e, admissible) -> (q (B,), dq/du_e (B, m_e))``: ``critic(z, u_e,
  adversary(z, u_e, admissible))`` (the same operations, so the same bits) and its total
  derivative in ``u_e``, through the adversary's answer.

The derivative is forward mode in the ``m_e`` ego controls: each pass optionally carries, next to
a value ``h (..., d)``, its derivative ``dh (..., m_e, d)`` along the controls (None: not wanted,
or constant), so the forward code is the derivative's code. The pieces are those torch autograd
differentiates: a ReLU passes the derivative where its output is positive (0 at the kink, as
torch), a masked max the derivative of its arg max, softplus its slope (1 above torch's
threshold 20), the twin minimum the smaller twin's; the adversary's component (an argmax) and its
set are piecewise constant in ``u_e`` (the set's bounds depend on the belief and ``A(x)`` only)
and its answer moves with the squashed mean ``lo + (hi - lo) (tanh(mu) + 1) / 2``. Equal to the
autograd gradient within float32 rounding (``tests/test_mode_networks.py``).

``z`` is ``[x | b] (B, n + belief_dim)``; everything is float32 inside (as torch) and the outputs
are float64. Torch pays a per-operation overhead of several microseconds that dominates at batch
1; numpy's is smaller. The sampling and the log-density (training only) are not copied. Equal to
torch within float32 rounding (``tests/test_mode_networks.py``). The weights are copied at
construction: a network trained afterwards needs a new twin.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["NumpyModeNetworks"]

_F = np.float32


def _layers(sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(W (in, out), b (out,))]`` of an ``nn.Sequential`` of Linear / ReLU (``networks._mlp``:
    ReLU between the layers, none after the last)."""
    out = []
    for module in sequential:
        if hasattr(module, "weight"):
            out.append((module.weight.detach().numpy().T.astype(_F).copy(),
                        module.bias.detach().numpy().astype(_F).copy()))
    return out


def _relu(h: np.ndarray, dh=None):
    """``(max(h, 0), its derivative)`` (``dh (..., m, d)`` of ``h (..., d)``, or None); in place
    on ``h``."""
    if dh is not None:
        dh = dh * (h > 0)[..., None, :]
    return np.maximum(h, 0.0, out=h), dh


def _mlp(layers, h: np.ndarray, dh=None):
    """The MLP's output and its derivative (``dh``: the input's ``(..., m, in)``, or None)."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        if dh is not None:  # as one matrix (numpy's stacked matmul is slower at batch 1)
            dh = (dh.reshape(-1, dh.shape[-1]) @ w).reshape(*dh.shape[:-1], w.shape[1])
        if i < last:
            h, dh = _relu(h, dh)
    return h, dh


def _pool(v: np.ndarray, pool: np.ndarray, dv=None):
    """The max of ``v (B, K, d)`` over the pooled modes (``pool (B, K)``) and its derivative,
    that of the arg max (``dv (B, K, m, d)``, or None)."""
    masked = np.where(pool[..., None], v, -np.inf)
    if dv is None:
        return masked.max(axis=1), None
    k = masked.argmax(axis=1)  # (B, d)
    rows, cols = np.arange(v.shape[0])[:, None], np.arange(v.shape[-1])
    return masked[rows, k, cols], dv[rows, k, :, cols].swapaxes(1, 2)


def _joined(pieces, derivatives):
    """The derivative ``(..., m, sum of widths)`` of ``concatenate(pieces, axis=-1)`` from the
    pieces' derivatives ``(..., m, width)`` (None: a constant piece), broadcast over the leading
    axes of the derivatives only (a derivative the same for every mode stays ``(B, 1, m, .)``)."""
    lead = np.broadcast_shapes(*(d.shape[:-1] for d in derivatives if d is not None))
    return np.concatenate([np.zeros((*lead, p.shape[-1]), _F) if d is None
                           else d if d.shape[:-1] == lead
                           else np.broadcast_to(d, (*lead, d.shape[-1]))
                           for p, d in zip(pieces, derivatives, strict=True)], axis=-1)


def _array(t) -> np.ndarray:
    return t.detach().numpy().astype(_F).copy()


def _softplus(x: np.ndarray) -> np.ndarray:
    """torch.nn.functional.softplus (beta 1, threshold 20)."""
    return np.where(x > 20.0, x, np.log1p(np.exp(np.minimum(x, 20.0))))


def _softplus_slope(x: np.ndarray) -> np.ndarray:
    """The derivative torch gives ``_softplus``: 1 above the threshold, else the sigmoid."""
    e = np.exp(np.minimum(x, 20.0))
    return np.where(x > 20.0, _F(1.0), e / (e + _F(1.0)))


class _Encoding(NamedTuple):
    """``_Net.encode``'s features ``e (B, K, H)``, ``pooled (B, H)`` and their derivatives
    (``(B, K, m, H)``, ``(B, m, H)``, or None), the nominal actions, the masks and ``x``."""
    e: np.ndarray
    pooled: np.ndarray
    de: np.ndarray | None
    dpooled: np.ndarray | None
    nominal: np.ndarray
    plausible: np.ndarray
    pool: np.ndarray
    x: np.ndarray


class _Net:
    """The inputs and encoder of one ``_ModeNetwork``."""

    def __init__(self, net):
        inputs = net.inputs
        self.layout = inputs.layout
        self.centre, self.scale = _array(inputs.norm.centre), _array(inputs.norm.scale)
        self.opp_mid, self.opp_half = _array(inputs.opp_mid), _array(inputs.opp_half)
        self.threshold = _F(inputs.threshold - 1e-9)
        self.boxes = [(_array(getattr(net, f"act_mid_{i}")), _array(getattr(net, f"act_half_{i}")))
                      for i in net._boxes]
        enc = net.encoder
        self.state, self.mode, self.joint = _layers(enc.state), _layers(enc.mode), \
            _layers(enc.joint)

    def encode(self, z: np.ndarray, *actions: np.ndarray, d_actions=None) -> _Encoding:
        """``d_actions``: the actions' derivatives ``(B, m, m_a)`` (None for a constant one), or
        None for none at all."""
        lay = self.layout
        n = lay.state_dim
        x, b = z[:, :n], z[:, n:]
        w = b[:, lay.weights]
        nominal = b[:, lay.nominal].reshape(b.shape[0], lay.num_modes, lay.action_dim)
        modes = np.concatenate([w[..., None], (nominal - self.opp_mid) / self.opp_half], axis=-1)
        plausible = w >= self.threshold
        scaled = [(a - mid) / half for (mid, half), a in zip(self.boxes, actions, strict=True)]
        pieces = [(x - self.centre) / self.scale, *scaled]
        d_context = d_joint = None
        if d_actions is not None:
            d_scaled = [None if d is None else d / half
                        for (_, half), d in zip(self.boxes, d_actions, strict=True)]
            d_context = _joined(pieces, [None, *d_scaled])
        s, ds = _relu(*_mlp(self.state, np.concatenate(pieces, axis=-1), d_context))
        mode, _ = _relu(*_mlp(self.mode, modes))
        joint = [np.broadcast_to(s[:, None, :], mode.shape), mode]
        if ds is not None:
            d_joint = _joined(joint, [ds[:, None], None])
        e, de = _relu(*_mlp(self.joint, np.concatenate(joint, axis=-1), d_joint))
        pool = plausible | ~plausible.any(axis=-1, keepdims=True)
        pooled, dpooled = _pool(e, pool, de)
        return _Encoding(e, pooled, de, dpooled, nominal, plausible, pool, x)

    @staticmethod
    def head_input(enc: _Encoding):
        """``[e_k, pooled]`` per mode and its derivative (or None)."""
        pieces = [enc.e, np.broadcast_to(enc.pooled[:, None, :], enc.e.shape)]
        if enc.de is None:
            return np.concatenate(pieces, axis=-1), None
        return (np.concatenate(pieces, axis=-1),
                _joined(pieces, [enc.de, enc.dpooled[:, None]]))


class NumpyModeNetworks:
    """The deterministic forward passes of the three mode networks in numpy (module docstring)."""

    def __init__(self, actor, adversary, critic):
        self._actor = _Net(actor)
        head = actor.head
        self._actor_trunk = _layers(head.trunk)
        self._actor_norm = (_array(head.norm.centre), _array(head.norm.scale))
        self._actor_mid, self._actor_half = _array(head.mid), _array(head.half_range)
        self._adv = _Net(adversary)
        self._adv_head = _layers(adversary.head)
        self._adv_admissible = bool(adversary.admissible)
        self._box_lo, self._box_hi = _array(adversary.box_lower), _array(adversary.box_upper)
        self._half_width = _array(adversary.half_width)
        self._critics = [(_Net(q), _layers(q.head), _layers(q.static_net), q.ego_state_dim)
                         for q in critic.twins]

    def actor(self, z: np.ndarray) -> np.ndarray:
        pooled = self._actor.encode(np.asarray(z, _F)).pooled
        centre, scale = self._actor_norm
        out, _ = _mlp(self._actor_trunk, (pooled - centre) / scale)
        m = self._actor_mid.size
        return (self._actor_mid + self._actor_half * np.tanh(out[:, :m])).astype(np.float64)

    def adversary(self, z: np.ndarray, u_e: np.ndarray, admissible=None) -> np.ndarray:
        u_o, _ = self._adversary(np.asarray(z, _F), np.asarray(u_e, _F), admissible)
        return u_o.astype(np.float64)

    def critic(self, z: np.ndarray, u_e: np.ndarray, u_o: np.ndarray) -> np.ndarray:
        q, _ = self._critic(*(np.asarray(v, _F) for v in (z, u_e, u_o)))
        return q.astype(np.float64)

    def q_value_and_gradient(self, z: np.ndarray, u_e: np.ndarray, admissible=None
                             ) -> tuple[np.ndarray, np.ndarray]:
        """``critic(z, u_e, adversary(z, u_e, admissible))`` ``(B,)`` and its derivative in
        ``u_e`` ``(B, m_e)`` (module docstring)."""
        z, u_e = np.asarray(z, _F), np.asarray(u_e, _F)
        b, m = u_e.shape
        du_e = np.broadcast_to(np.eye(m, dtype=_F), (b, m, m))
        u_o, du_o = self._adversary(z, u_e, admissible, du_e)
        q, dq = self._critic(z, u_e, u_o, du_e, du_o)
        return q.astype(np.float64), dq.astype(np.float64)

    def _adversary(self, z, u_e, admissible, du_e=None):
        """float32 ``u_o (B, m_o)`` and its derivative ``(B, m_e, m_o)`` (given ``du_e``)."""
        if self._adv_admissible != (admissible is not None):
            want = "(lower, upper)" if self._adv_admissible else "None"
            got = "None" if admissible is None else "bounds"
            raise ValueError(f"admissible: expected {want} for this adversary, got {got}")
        lo_box, hi_box = self._box_lo, self._box_hi
        if admissible is None:
            enc = self._adv.encode(z, u_e, d_actions=None if du_e is None else (du_e,))
            fallback_lo, fallback_hi = lo_box[None, None], hi_box[None, None]
            lower = np.maximum(enc.nominal - self._half_width, lo_box)
            upper = np.minimum(enc.nominal + self._half_width, hi_box)
        else:
            a_lo, a_hi = (np.asarray(v, _F) for v in admissible)
            if not (np.all(np.isfinite(a_lo)) and np.all(np.isfinite(a_hi))):
                raise ValueError("admissible: expected finite values, got NaN or inf")
            enc = self._adv.encode(z, u_e, a_lo, a_hi,
                                   d_actions=None if du_e is None else (du_e, None, None))
            a_lo, a_hi = np.maximum(a_lo, lo_box), np.minimum(a_hi, hi_box)
            a_empty = np.any(a_lo > a_hi, axis=-1, keepdims=True)
            fallback_lo = np.where(a_empty, lo_box, a_lo)[:, None, :]
            fallback_hi = np.where(a_empty, hi_box, a_hi)[:, None, :]
            lower = np.maximum(enc.nominal - self._half_width, a_lo[:, None, :])
            upper = np.minimum(enc.nominal + self._half_width, a_hi[:, None, :])
        out, d_out = _mlp(self._adv_head, *self._adv.head_input(enc))
        m = enc.nominal.shape[-1]
        mu = out[..., 1:1 + m]
        active = enc.plausible & np.all(lower <= upper, axis=-1)
        relaxed = ~active.any(axis=-1, keepdims=True)
        members = np.where(relaxed, enc.pool, active)
        lower = np.where(relaxed[..., None], np.broadcast_to(fallback_lo, lower.shape), lower)
        upper = np.where(relaxed[..., None], np.broadcast_to(fallback_hi, upper.shape), upper)
        logits = np.where(members, out[..., 0], -np.inf)
        k = np.argmax(logits, axis=-1)  # log_softmax keeps the order: the same component
        rows = np.arange(z.shape[0])
        mu_k, lo_k, hi_k = mu[rows, k], lower[rows, k], upper[rows, k]
        half_k, tanh_k = _F(0.5) * (hi_k - lo_k), np.tanh(mu_k)
        u_o = lo_k + half_k * (tanh_k + _F(1.0))
        if d_out is None:
            return u_o, None
        slope = half_k * (_F(1.0) - tanh_k * tanh_k)  # the bounds are constant in u_e
        return u_o, slope[:, None, :] * d_out[rows, k][..., 1:1 + m]

    def _critic(self, z, u_e, u_o, du_e=None, du_o=None):
        """float32 ``q (B,)``, the twin minimum, and its derivative ``(B, m_e)`` (given the
        controls' ``du_e (B, m_e, m_e)``, ``du_o (B, m_e, m_o)``)."""
        d_actions = None if du_e is None else (du_e, du_o)
        qs, dqs = [], []
        for net, head, static, ego_dim in self._critics:
            enc = net.encode(z, u_e, u_o, d_actions=d_actions)
            r, dr = _mlp(head, *net.head_input(enc))
            worst, d_worst = _pool(r, enc.pool, dr)
            mid, half = net.boxes[0]
            pieces = [((enc.x - net.centre) / net.scale)[:, :ego_dim], (u_e - mid) / half]
            d_static = None if du_e is None else _joined(pieces, [None, du_e / half])
            q_s, dq_s = _mlp(static, np.concatenate(pieces, axis=-1), d_static)
            qs.append(q_s[:, 0] - _softplus(worst[:, 0]))
            if du_e is not None:
                dqs.append(dq_s[..., 0] - _softplus_slope(worst) * d_worst[..., 0])
        q = np.minimum(qs[0], qs[1])
        if du_e is None:
            return q, None
        return q, np.where((qs[1] < qs[0])[:, None], dqs[1], dqs[0])
