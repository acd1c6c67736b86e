"""Compiled batch-1 inference of a network game (numba): the networks of the shield's 100 Hz path.

At batch 1 numpy spends most of its time between layers (about 1-2 us per call, a dozen calls
per network), not in them. A value function that wants the compiled path describes its networks
(``network_description()``, the ``shield.protocols.NetworkGame`` protocol: an opponent actor, a
twin critic and an ego actor, input normalisation folded into each first layer, float32);
``pack`` lays them out in one flat parameter array and a layer table, and the kernels below
evaluate a whole query in one compiled call:

* ``forward``: one MLP on one input, ReLU between layers. Each layer is one call of the C kernel
  ``dgs_dense`` (``dense.c``, built once per machine with ``-march=native`` through
  ``games.native``, loaded into numba as an external function): the rows of ``W`` whose input is
  zero are skipped (after a ReLU about half are) and the outputs are accumulated in vector
  registers (``dgshield bench shield``, row ``dense-256x256``; docs/shield.md has the numbers
  and why the kernel is C rather than numba loops).
* ``q_value(P, x, b, u)``: ``min_i Q_i(o, u, pi_o(o))`` with ``o`` the observation of the
  physical state ``x`` and belief ``b``.
* ``control(P, x, b, out)``: the ego actor's deterministic action clipped to the box.
* ``q_and_gradient(P, x, b, u, grad)``: ``q_value`` and its gradient with respect to ``u`` (of the
  smaller twin), by back-propagation through the ReLUs.
* ``opponent_action(P, x, b, out)`` and ``value(P, x, b)``, for the rollout monitor's imagined
  game.

``P`` is the tuple ``Program.arrays`` (parameters, layer table, network table, dimensions,
observation index, action constants, scratch). The kernels agree with the numpy paths of
``learned_values.isaacs.LearnedGame`` to float32 rounding (tested). A ``Program`` owns its scratch
arrays: use one per thread.

The arithmetic kernels use numba's fast-math flags *without* ``nnan``/``ninf`` (reassociation and
contraction only) and the C kernel is built without ``-ffast-math``, so NaN and infinity
propagate and are caught by the callers' checks. ``AVAILABLE`` is False without numba or without a
C compiler (a RuntimeWarning says so, once); then ``program_of`` returns None and the shield keeps
the numpy path. The kernels do not check shapes or dtypes (numba does not bound-check): their
callers (``Shield``, ``RolloutMonitor``) validate every input first.

This module imports numba and builds the C kernel when it is first imported; ``shield.core`` and
``shield.monitors`` import it only when a value function offers a network description.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:  # numba is a dependency; without it (or a C compiler) the numpy batch-1 paths are used
    from numba import njit, types
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

_SOURCE = Path(__file__).with_name("dense.c")
_FLAG_SETS = (("-O3", "-march=native", "-mprefer-vector-width=512", "-shared", "-fPIC"),
              ("-O3", "-march=native", "-shared", "-fPIC"), ("-O3", "-shared", "-fPIC"))


def _load_dense_kernel() -> bool:
    """Build (once per machine) and load the C dense-layer kernel ``dgs_dense``."""
    if not HAVE_NUMBA:
        return False
    import llvmlite.binding as llvm

    from games.native import build_library

    for flags in _FLAG_SETS:
        path = build_library(_SOURCE, "dgs_dense", flags, "kernels")
        if path is not None:
            llvm.load_library_permanently(str(path))
            return True
    from games.native import fallback_notice

    fallback_notice("shield: one-state decisions of learned values (shield.fast_networks)",
                    "the numpy networks: the same decisions, about 10x the latency, "
                    "docs/shield.md")
    return False


AVAILABLE = _load_dense_kernel()  # the compiled kernels can run here
if HAVE_NUMBA:
    _c_dense = types.ExternalFunction("dgs_dense", types.void(
        types.intp, types.intp, types.intp, types.intp, types.int64, types.int64, types.int64,
        types.intp))

__all__ = ["Program", "pack", "program_of", "AVAILABLE", "HAVE_NUMBA", "unpack", "forward",
           "q_value", "control", "q_and_gradient", "opponent_action", "value", "q_given",
           "q_and_gradient_given", "ego_dim", "opponent_dim"]

_FAST = {"reassoc", "contract", "nsz", "arcp"}  # no nnan / ninf: NaN must survive
_OPP, _CRITIC_1, _CRITIC_2, _EGO = 0, 1, 2, 3  # rows of the network table
# rows of the action constants: mid, half range, lower, upper (ego), then the opponent's
_EGO_MID, _EGO_HALF, _EGO_LO, _EGO_HI, _OPP_MID, _OPP_HALF, _OPP_LO, _OPP_HI = range(8)


@dataclass(frozen=True)
class Program:
    """The packed networks of one trained game (see the module docstring).

    ``params (P,) float32``: every layer's W and b, 64-byte aligned; ``table (T,) int64``: a
    header of 8 offsets and sizes, then the layer table (rows ``(weight offset, in, out, bias
    offset)``), the network table (rows ``(first layer, layer count)`` of the opponent actor,
    critic twin 1, critic twin 2 and ego actor), ``dims = (n physical, n observation, m ego,
    m opponent)``, the observation index (the belief entries appended to the physical state) and
    an index scratch; ``consts (8, m_max) float64``: ego mid, half range, lower, upper, then the
    same for the opponent; ``work (rows, width) float32``: scratch. ``arrays`` is what the
    kernels take: four arrays (each array argument of a compiled call costs about 0.13 us).
    """

    params: np.ndarray
    table: np.ndarray
    consts: np.ndarray
    work: np.ndarray

    @property
    def arrays(self) -> tuple:
        return (self.params, self.table, self.consts, self.work)

    @property
    def layers(self) -> np.ndarray:
        return unpack(self.arrays)[1]

    @property
    def nets(self) -> np.ndarray:
        return unpack(self.arrays)[2]


def _table(layers, nets, dims, obs_index, width) -> np.ndarray:
    parts = [layers.ravel(), nets.ravel(), dims, obs_index, np.zeros(width, dtype=np.int64)]
    offsets = np.cumsum([8] + [p.size for p in parts])[:-1]
    header = np.array([layers.shape[0], offsets[0], offsets[1], offsets[2], offsets[3],
                       obs_index.size, offsets[4], width], dtype=np.int64)
    return np.concatenate([header, *[np.asarray(p, dtype=np.int64) for p in parts]])


_ALIGN = 16  # floats: 64 bytes, one cache line and one AVX-512 vector


def _aligned_zeros(shape, dtype) -> np.ndarray:
    """Zeros whose data starts on a 64-byte boundary (the C kernel's vector loads)."""
    n = int(np.prod(shape))
    itemsize = np.dtype(dtype).itemsize
    raw = np.zeros(n + 64 // itemsize, dtype=dtype)
    start = (-raw.ctypes.data % 64) // itemsize
    return raw[start:start + n].reshape(shape)


def _pad(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _pack(networks: list[list[tuple[np.ndarray, np.ndarray]]]):
    """Flat float32 parameters (every W and b starting 64-byte aligned; W row-major ``(in, out)``,
    transposed for heads of fewer than 16 outputs, see ``dense.c``), the layer table and the
    network table."""
    layers, nets, blocks, offset = [], [], [], 0
    for net in networks:
        nets.append((len(layers), len(net)))
        for w, b in net:
            w = np.ascontiguousarray(w, dtype=np.float32)
            b = np.ascontiguousarray(np.ravel(b), dtype=np.float32)
            if w.ndim != 2 or b.shape != (w.shape[1],):
                raise ValueError(f"layer: expected W (in, out) and b (out,), got {w.shape}, "
                                 f"{b.shape}")
            w_at, b_at = offset, offset + _pad(w.size)
            layers.append((w_at, w.shape[0], w.shape[1], b_at))
            # heads of fewer than 16 outputs are stored transposed (dense.c: one dot per output)
            stored = w.T.ravel() if w.shape[1] < 16 else w.ravel()
            blocks += [(w_at, stored), (b_at, b)]
            offset = b_at + _pad(b.size)
    params = _aligned_zeros(offset, np.float32)
    for at, values in blocks:
        params[at:at + values.size] = values
    return params, np.array(layers, dtype=np.int64), np.array(nets, dtype=np.int64)


def pack(networks) -> Program:
    """The ``Program`` of a network game description (``shield.protocols.NetworkGame``: the
    folded float32 layers of the opponent actor's and the ego actor's mean heads, the two critic
    twins, the action boxes and centres, the state dimension and the observation index)."""
    d_ = networks
    params, layers, nets = _pack([list(d_.opponent_layers), list(d_.critic_layers[0]),
                                  list(d_.critic_layers[1]), list(d_.ego_layers)])
    n = int(d_.state_dim)
    obs_index = np.asarray(d_.observation_index, dtype=np.int64).ravel()
    d = n + obs_index.size
    m_e, m_o = np.size(d_.ego_lower), np.size(d_.opponent_lower)
    if layers[nets[_CRITIC_1, 0], 1] != d + m_e + m_o or layers[nets[_OPP, 0], 1] != d:
        raise ValueError(f"networks: expected an observation of width {d} and a critic input of "
                         f"width {d + m_e + m_o}, got {layers[nets[_OPP, 0], 1]} and "
                         f"{layers[nets[_CRITIC_1, 0], 1]}")
    for twin in (_CRITIC_1, _CRITIC_2):  # the gradient reads hidden layers in (in, out) layout
        first, count = nets[twin]
        if count < 2 or (layers[first:first + count - 1, 2] < 16).any():
            raise NotImplementedError("compiled networks: the critic needs at least one hidden "
                                      "layer, each of at least 16 units")
    consts = np.zeros((8, max(m_e, m_o)))
    for row, values in ((_EGO_MID, d_.ego_mid), (_EGO_HALF, d_.ego_half_range),
                        (_EGO_LO, d_.ego_lower), (_EGO_HI, d_.ego_upper),
                        (_OPP_MID, d_.opponent_mid), (_OPP_HALF, d_.opponent_half_range),
                        (_OPP_LO, d_.opponent_lower), (_OPP_HI, d_.opponent_upper)):
        values = np.asarray(values, dtype=np.float64).ravel()
        consts[row, :values.size] = values
    width = _pad(int(max(layers[:, 1].max(), layers[:, 2].max())))
    rows = 1 + 2 * int(nets[:, 1].max())  # the input row, then one row per layer of two twins
    table = _table(layers, nets, np.array([n, d, m_e, m_o], dtype=np.int64), obs_index, width)
    return Program(params, table, consts, _aligned_zeros((rows, width), np.float32))


def program_of(value_function) -> Program | None:
    """The compiled program of a value function that describes its networks
    (``network_description()``, ``shield.protocols.NetworkGame``), or None where the kernels
    cannot run it (no numba, no C compiler, no description, or a network shape they do not
    cover)."""
    describe = getattr(value_function, "network_description", None)
    if not AVAILABLE or describe is None:
        return None
    try:
        return pack(describe())
    except NotImplementedError:
        return None


# --- kernels -----------------------------------------------------------------------------------

@njit(cache=True, nogil=True, inline="always")
def unpack(P):
    """``(params, layers, nets, dims, obs_index, consts, work, index)`` views of ``P``."""
    params, table, consts, work = P
    n_layers = table[0]
    layers = table[table[1]:table[1] + 4 * n_layers].reshape((n_layers, 4))
    nets = table[table[2]:table[2] + 8].reshape((4, 2))
    dims = table[table[3]:table[3] + 4]
    obs_index = table[table[4]:table[4] + table[5]]
    index = table[table[6]:table[6] + table[7]]
    return params, layers, nets, dims, obs_index, consts, work, index


@njit(cache=True, nogil=True)
def ego_dim(P):
    table = P[1]
    return table[table[3] + 2]


@njit(cache=True, nogil=True)
def opponent_dim(P):
    table = P[1]
    return table[table[3] + 3]


@njit(cache=True, nogil=True)
def _dense(params, layer, src, dst, index, relu):
    """``dst = src @ W + b`` (ReLU if ``relu``) for one layer row ``(w offset, in, out, b)``,
    by the C kernel ``dgs_dense`` (``dense.c``)."""
    ow, n_in, n_out, ob = layer[0], layer[1], layer[2], layer[3]
    _c_dense(params[ow:].ctypes.data, params[ob:].ctypes.data, src.ctypes.data,
             dst.ctypes.data, n_in, n_out, 1 if relu else 0, index.ctypes.data)


@njit(fastmath=_FAST, cache=True, nogil=True)
def forward(params, layers, first, count, work, row0, index):
    """The MLP of layers ``first .. first + count - 1`` on the input in ``work[0]``; layer ``l``'s
    output goes to ``work[row0 + l]`` (kept for back-propagation). Returns the output row."""
    src = work[0]
    for l in range(count):
        dst = work[row0 + l]
        _dense(params, layers[first + l], src, dst, index, l < count - 1)
        src = dst
    return src


@njit(cache=True, nogil=True)
def _observe(x, b, obs_index, out):
    n = x.shape[0]
    for i in range(n):
        out[i] = x[i]
    for k in range(obs_index.shape[0]):
        out[n + k] = b[obs_index[k]]


@njit(cache=True, nogil=True)
def _actor(params, layers, nets, which, consts, mid_row, m, work, index, out):
    """The deterministic action of actor ``which`` on the observation in ``work[0]``, clipped."""
    h = forward(params, layers, nets[which, 0], nets[which, 1], work, 1, index)
    for k in range(m):
        v = consts[mid_row, k] + consts[mid_row + 1, k] * np.tanh(np.float64(h[k]))
        out[k] = min(max(v, consts[mid_row + 2, k]), consts[mid_row + 3, k])


@njit(cache=True, nogil=True)
def _critic(params, layers, nets, work, index):
    """``(Q_1, Q_2)`` of the critic input in ``work[0]``; twin 1's layers in rows 1.., twin 2's
    after them."""
    count = nets[_CRITIC_1, 1]
    q1 = forward(params, layers, nets[_CRITIC_1, 0], count, work, 1, index)[0]
    q2 = forward(params, layers, nets[_CRITIC_2, 0], nets[_CRITIC_2, 1], work, 1 + count,
                 index)[0]
    return np.float64(q1), np.float64(q2)


@njit(cache=True, nogil=True)
def _critic_input(dims, obs_index, work, x, b, u, u_o):
    """Leave ``[o, u, u_o]`` in ``work[0]``."""
    d, m_e, m_o = dims[1], dims[2], dims[3]
    _observe(x, b, obs_index, work[0])
    for k in range(m_e):
        work[0, d + k] = u[k]
    for k in range(m_o):
        work[0, d + m_e + k] = u_o[k]


@njit(cache=True, nogil=True)
def _act(P, x, b, which, mid_row, dim_row, out):
    """Actor ``which``'s deterministic action for one state, clipped to its box, into ``out``."""
    params, layers, nets, dims, obs_index, consts, work, index = unpack(P)
    _observe(x, b, obs_index, work[0])
    _actor(params, layers, nets, which, consts, mid_row, dims[dim_row], work, index, out)


@njit(cache=True, nogil=True)
def opponent_action(P, x, b, out):
    """The opponent actor's deterministic action (the imagined adversary), clipped to its box."""
    _act(P, x, b, _OPP, _OPP_MID, 3, out)


@njit(cache=True, nogil=True)
def q_given(P, x, b, u, u_o):
    """``min_i Q_i(o, u, u_o)`` for a given opponent action (``q_value`` with ``u_o`` computed
    once when several controls are checked at one state)."""
    params, layers, nets, dims, obs_index, consts, work, index = unpack(P)
    _critic_input(dims, obs_index, work, x, b, u, u_o)
    q1, q2 = _critic(params, layers, nets, work, index)
    return min(q1, q2)


@njit(cache=True, nogil=True)
def q_value(P, x, b, u):
    """``min_i Q_i(o, u, pi_o(o))`` for one state (see the module docstring)."""
    u_o = np.empty(opponent_dim(P))
    opponent_action(P, x, b, u_o)
    return q_given(P, x, b, u, u_o)


@njit(cache=True, nogil=True)
def control(P, x, b, out):
    """The ego actor's deterministic action for one state, clipped to the box, into ``out``."""
    _act(P, x, b, _EGO, _EGO_MID, 2, out)


@njit(cache=True, nogil=True)
def q_and_gradient(P, x, b, u, grad):
    """``q_value`` and ``dQ/du`` (of the smaller twin) into ``grad``; returns Q."""
    u_o = np.empty(opponent_dim(P))
    opponent_action(P, x, b, u_o)
    return q_and_gradient_given(P, x, b, u, u_o, grad)


@njit(fastmath=_FAST, cache=True, nogil=True)
def q_and_gradient_given(P, x, b, u, u_o, grad):
    """``q_and_gradient`` for a given opponent action."""
    params, layers, nets, dims, obs_index, consts, work, index = unpack(P)
    _critic_input(dims, obs_index, work, x, b, u, u_o)
    q1, q2 = _critic(params, layers, nets, work, index)
    twin = _CRITIC_1 if q1 <= q2 else _CRITIC_2
    first, count = nets[twin, 0], nets[twin, 1]
    row0 = 1 if twin == _CRITIC_1 else 1 + nets[_CRITIC_1, 1]
    d, m_e = dims[1], dims[2]
    # g = dQ/dh_l for the hidden output of layer l = count - 2, then back through the ReLUs
    last = layers[first + count - 1]
    width = last[1]
    g = np.empty(width, dtype=np.float32)
    for i in range(width):
        g[i] = params[last[0] + i] if work[row0 + count - 2, i] > 0.0 else 0.0
    for l in range(count - 2, 0, -1):
        lay = layers[first + l]
        ow, n_in, n_out = lay[0], lay[1], lay[2]
        w = params[ow:ow + n_in * n_out].reshape((n_in, n_out))
        below = np.zeros(n_in, dtype=np.float32)
        for i in range(n_in):
            if work[row0 + l - 1, i] > 0.0:
                s = np.float32(0.0)
                for j in range(n_out):
                    s += w[i, j] * g[j]
                below[i] = s
        g = below
    lay = layers[first]
    ow, n_in, n_out = lay[0], lay[1], lay[2]
    w = params[ow:ow + n_in * n_out].reshape((n_in, n_out))
    for k in range(m_e):
        s = np.float32(0.0)
        for j in range(n_out):
            s += w[d + k, j] * g[j]
        grad[k] = s
    return min(q1, q2)


@njit(cache=True, nogil=True)
def value(P, x, b):
    """``V(z) = min_i Q_i(o, pi_e(o), pi_o(o))`` for one state (``LearnedGame.value``)."""
    u = np.empty(ego_dim(P))
    control(P, x, b, u)
    return q_value(P, x, b, u)
