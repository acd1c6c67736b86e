"""A numpy twin of the mode networks' deterministic forward passes (for batch-1 latency).

``NumpyModeNetworks(actor, adversary, critic)`` copies the weights of a ``ModeEgoActor``, a
``ModeAdversary`` and a ``TwinModeCritic`` (``mode_networks``) into float32 arrays and computes,
with the same formulas in the same order (``mode_networks``' module docstring):

* ``actor(z) -> (B, m_e)``: ``ModeEgoActor.deterministic``;
* ``adversary(z, u_e, admissible) -> (B, m_o)``: ``ModeAdversary.deterministic`` (the most
  probable active component's squashed mean, the relaxations included); ``admissible`` is
  ``(lower, upper)`` ``(B, m_o)`` on a game with an admissible set, else None;
* ``critic(z, u_e, u_o) -> (B,)``: the minimum of the twin ``ModeCritic`` s.

``z`` is ``[x | b] (B, n + belief_dim)``; everything is float32 inside (as torch) and the outputs
are float64. Torch pays a per-operation overhead of several microseconds that dominates at batch
1; numpy's is smaller. The sampling and the log-density (training only) are not copied. Equal to
torch within float32 rounding (``tests/test_mode_networks.py``). The weights are copied at
construction: a network trained afterwards needs a new twin.
"""

from __future__ import annotations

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


def _mlp(layers, h: np.ndarray) -> np.ndarray:
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h


def _array(t) -> np.ndarray:
    return t.detach().numpy().astype(_F).copy()


def _softplus(x: np.ndarray) -> np.ndarray:
    """torch.nn.functional.softplus (beta 1, threshold 20)."""
    return np.where(x > 20.0, x, np.log1p(np.exp(np.minimum(x, 20.0))))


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

    def encode(self, z: np.ndarray, *actions: np.ndarray):
        lay = self.layout
        n = lay.state_dim
        x, b = z[:, :n], z[:, n:]
        w = b[:, lay.weights]
        nominal = b[:, lay.nominal].reshape(b.shape[0], lay.num_modes, lay.action_dim)
        modes = np.concatenate([w[..., None], (nominal - self.opp_mid) / self.opp_half], axis=-1)
        plausible = w >= self.threshold
        scaled = [(a - mid) / half for (mid, half), a in zip(self.boxes, actions, strict=True)]
        context = np.concatenate([(x - self.centre) / self.scale, *scaled], axis=-1)
        s = np.maximum(_mlp(self.state, context), 0.0)
        m = np.maximum(_mlp(self.mode, modes), 0.0)
        joint = np.concatenate([np.broadcast_to(s[:, None, :], m.shape), m], axis=-1)
        e = np.maximum(_mlp(self.joint, joint), 0.0)
        pool = plausible | ~plausible.any(axis=-1, keepdims=True)
        pooled = np.where(pool[..., None], e, -np.inf).max(axis=-2)
        return e, pooled, nominal, plausible, x

    def head_input(self, e, pooled):
        return np.concatenate([e, np.broadcast_to(pooled[:, None, :], e.shape)], axis=-1)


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
        _, pooled, _, _, _ = self._actor.encode(np.asarray(z, _F))
        centre, scale = self._actor_norm
        out = _mlp(self._actor_trunk, (pooled - centre) / scale)
        m = self._actor_mid.size
        return (self._actor_mid + self._actor_half * np.tanh(out[:, :m])).astype(np.float64)

    def adversary(self, z: np.ndarray, u_e: np.ndarray, admissible=None) -> np.ndarray:
        z, u_e = np.asarray(z, _F), np.asarray(u_e, _F)
        if self._adv_admissible != (admissible is not None):
            want = "(lower, upper)" if self._adv_admissible else "None"
            got = "None" if admissible is None else "bounds"
            raise ValueError(f"admissible: expected {want} for this adversary, got {got}")
        lo_box, hi_box = self._box_lo, self._box_hi
        if admissible is None:
            e, pooled, nominal, plausible, _ = self._adv.encode(z, u_e)
            fallback_lo, fallback_hi = lo_box[None, None], hi_box[None, None]
            lower = np.maximum(nominal - self._half_width, lo_box)
            upper = np.minimum(nominal + self._half_width, hi_box)
        else:
            a_lo, a_hi = (np.asarray(v, _F) for v in admissible)
            if not (np.all(np.isfinite(a_lo)) and np.all(np.isfinite(a_hi))):
                raise ValueError("admissible: expected finite values, got NaN or inf")
            e, pooled, nominal, plausible, _ = self._adv.encode(z, u_e, a_lo, a_hi)
            a_lo, a_hi = np.maximum(a_lo, lo_box), np.minimum(a_hi, hi_box)
            a_empty = np.any(a_lo > a_hi, axis=-1, keepdims=True)
            fallback_lo = np.where(a_empty, lo_box, a_lo)[:, None, :]
            fallback_hi = np.where(a_empty, hi_box, a_hi)[:, None, :]
            lower = np.maximum(nominal - self._half_width, a_lo[:, None, :])
            upper = np.minimum(nominal + self._half_width, a_hi[:, None, :])
        out = _mlp(self._adv_head, self._adv.head_input(e, pooled))
        m = nominal.shape[-1]
        mu = out[..., 1:1 + m]
        active = plausible & np.all(lower <= upper, axis=-1)
        relaxed = ~active.any(axis=-1, keepdims=True)
        pool = plausible | ~plausible.any(axis=-1, keepdims=True)
        members = np.where(relaxed, pool, active)
        lower = np.where(relaxed[..., None], np.broadcast_to(fallback_lo, lower.shape), lower)
        upper = np.where(relaxed[..., None], np.broadcast_to(fallback_hi, upper.shape), upper)
        logits = np.where(members, out[..., 0], -np.inf)
        k = np.argmax(logits, axis=-1)  # log_softmax keeps the order: the same component
        rows = np.arange(z.shape[0])
        mu_k, lo_k, hi_k = mu[rows, k], lower[rows, k], upper[rows, k]
        return (lo_k + _F(0.5) * (hi_k - lo_k) * (np.tanh(mu_k) + _F(1.0))).astype(np.float64)

    def critic(self, z: np.ndarray, u_e: np.ndarray, u_o: np.ndarray) -> np.ndarray:
        z, u_e, u_o = np.asarray(z, _F), np.asarray(u_e, _F), np.asarray(u_o, _F)
        qs = []
        for net, head, static, ego_dim in self._critics:
            e, pooled, _, plausible, x = net.encode(z, u_e, u_o)
            r = _mlp(head, net.head_input(e, pooled))[..., 0]
            pool = plausible | ~plausible.any(axis=-1, keepdims=True)
            worst = np.where(pool, r, -np.inf).max(axis=-1)
            mid, half = net.boxes[0]
            x_n = ((x - net.centre) / net.scale)[:, :ego_dim]
            q_s = _mlp(static, np.concatenate([x_n, (u_e - mid) / half], axis=-1))[:, 0]
            qs.append(q_s - _softplus(worst))
        return np.minimum(qs[0], qs[1]).astype(np.float64)
