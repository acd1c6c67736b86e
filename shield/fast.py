"""The shield's compiled batch-1 decisions (numba): one call per control step, no Python inside.

``Shield.filter_single`` (and ``Shield.filter`` on one unbatched state) use these kernels when the
value function and the fallback are one trained game that offers a compiled program
(``network_description()``, packed by ``shield.fast_networks``), the monitor is the
value monitor, no latch is configured, and the mode is switch or blend with the closed-form QP.
Everything else takes the general path of ``shield.core``. ``RolloutMonitor.check`` on one state
uses ``rollout_single`` when the fallback and the value function are one trained game with a
compiled program, the adversary is that game or an ``AdversarySet`` of it and the bound
strategies (constant raw actions, the lateral intercept), and the scenario has a compiled joint
step (``games.compiled``).

The kernels are the general path's rules written for one row, in the same order and with the
same tolerances, and return the same ``Reason`` codes (tested against ``Shield.filter`` on random,
boundary and corrupted inputs):

``switch_single``: a state or belief that is not finite, or marginals off the simplex (the
belief parameters are checked for finiteness only) -> the default control (``BAD_STATE``); a
nominal that is not finite or outside the box -> the fallback (``BAD_NOMINAL``);
``Q(z, u_nom) >= margin`` -> ``u_nom`` (``CERTIFIED``); otherwise the fallback (``SWITCHED``,
or ``NONFINITE_VALUE`` for a NaN value). A fallback that is not finite gives the default
control (``FALLBACK_ERROR``).

``blend_single``: the same up to the rejection, then the blend of ``shield.core``: ``Q`` and
``dQ/du`` at the fallback control, the closed-form projection of ``u_nom`` onto the box and the
half-space ``Q(u_fb) + dQ/du (u - u_fb) >= margin + offset`` (``closed_form_single``, the one-row
twin of ``shield.qp.closed_form_blend``), kept only when it is no farther from ``u_nom`` than the
fallback and re-certified by ``Q(z, u_blend) >= margin`` (``BLENDED``; otherwise
``BLEND_INFEASIBLE`` / ``SWITCHED`` / ``BLEND_RECHECK_FAILED`` with the fallback).
"""

from __future__ import annotations

import math

import numpy as np

from games import compiled as _step

from . import fast_networks as _nets
from .reasons import Reason
from .tolerances import BELIEF_SUM_TOL, BELIEF_TOL, BOX_TOL, GEOMETRY_TOL

__all__ = ["switch_single", "fallback_single", "blend_single", "closed_form_single",
           "rollout_single", "state_ok", "AVAILABLE", "program_of", "ADVERSARY_NETWORK",
           "ADVERSARY_CONSTANT", "ADVERSARY_INTERCEPT"]

AVAILABLE = _nets.AVAILABLE
program_of = _nets.program_of
njit = _nets.njit

_CERTIFIED = int(Reason.CERTIFIED)
_SWITCHED = int(Reason.SWITCHED)
_BLENDED = int(Reason.BLENDED)
_BLEND_INFEASIBLE = int(Reason.BLEND_INFEASIBLE)
_BLEND_RECHECK_FAILED = int(Reason.BLEND_RECHECK_FAILED)
_NONFINITE_VALUE = int(Reason.NONFINITE_VALUE)
_BAD_NOMINAL = int(Reason.BAD_NOMINAL)
_BAD_STATE = int(Reason.BAD_STATE)
_FALLBACK_ERROR = int(Reason.FALLBACK_ERROR)


@njit(cache=True, nogil=True)
def state_ok(x, b, family_bounds):
    """Finite state and belief; the marginals >= -BELIEF_TOL and every family summing to 1
    within BELIEF_SUM_TOL. ``family_bounds (F + 1,)``: where each family's marginal starts, then
    where the marginals end (``HypothesisSpace.num_marginals``); the belief parameters after it
    are checked for finiteness only (``HypothesisSpace.belief_ok``)."""
    for v in x:
        if not np.isfinite(v):
            return False
    for v in b:
        if not np.isfinite(v):
            return False
    nf = family_bounds.shape[0] - 1
    for f in range(nf):
        s = 0.0
        for i in range(family_bounds[f], family_bounds[f + 1]):
            if b[i] < -BELIEF_TOL:
                return False
            s += b[i]
        if abs(s - 1.0) > BELIEF_SUM_TOL:
            return False
    return True


@njit(cache=True, nogil=True)
def _in_box(u, lo, hi):
    for k in range(u.shape[0]):
        if not (np.isfinite(u[k]) and u[k] >= lo[k] - BOX_TOL and u[k] <= hi[k] + BOX_TOL):
            return False
    return True


@njit(cache=True, nogil=True)
def _fallback(P, x, b, lo, hi, default, out, reason):
    """The fallback control into ``out`` (clipped), or the default control if it is not finite."""
    _nets.control(P, x, b, out)
    if not _in_box(out, lo, hi):
        out[:] = default
        return _FALLBACK_ERROR
    for k in range(out.shape[0]):
        out[k] = min(max(out[k], lo[k]), hi[k])
    return reason


@njit(cache=True, nogil=True)
def fallback_single(P, x, b, box, out, reason):
    """The fallback control for one checked state into ``out`` (clipped to the box, or the
    default control if it is not inside it); returns ``reason``, or the fallback-error code then.
    The latch's held steps (``Shield._latch_single``) call it: their Q is already known."""
    return _fallback(P, x, b, box[0], box[1], box[2], out, reason)


@njit(cache=True, nogil=True)
def switch_single(P, x, b, u, margin, family_bounds, box, out):
    """Value monitor + switch for one state; the control goes to ``out``. ``box (4, m)``: the
    ego box's lower and upper bounds, the default control and the blend weights (one array: each
    array argument costs about 0.15 us to pass). Returns ``(reason, Q(z, u_nom))`` (NaN where not
    evaluated)."""
    lo, hi, default = box[0], box[1], box[2]
    if not state_ok(x, b, family_bounds):
        out[:] = default
        return _BAD_STATE, math.nan
    if not _in_box(u, lo, hi):
        return _fallback(P, x, b, lo, hi, default, out, _BAD_NOMINAL), math.nan
    q = _nets.q_value(P, x, b, u)
    if q >= margin:
        out[:] = np.minimum(np.maximum(u, lo), hi)
        return _CERTIFIED, q
    return _fallback(P, x, b, lo, hi, default, out,
                     _SWITCHED if np.isfinite(q) else _NONFINITE_VALUE), q


@njit(cache=True, nogil=True)
def closed_form_single(u_nom, lo, hi, a, bound, w, out):
    """The blend QP for one row (m <= 2): the point of ``[lo, hi] ∩ {a^T u >= bound}`` nearest to
    ``u_nom`` in the ``w``-weighted norm, into ``out``. Returns False when infeasible (``out``
    then holds NaN). The one-row twin of ``shield.qp.closed_form_blend``."""
    m = u_nom.shape[0]
    s = np.sqrt(w)
    un, ls, hs, an = u_nom * s, lo * s, hi * s, a / s
    p = np.minimum(np.maximum(un, ls), hs)
    if np.dot(an, p) >= bound - GEOMETRY_TOL:
        out[:] = p / s
        return True
    norm2 = np.dot(an, an)
    degenerate = norm2 <= GEOMETRY_TOL
    if degenerate:
        norm2 = 1.0
    foot = un + ((bound - np.dot(an, un)) / norm2) * an
    if m == 1:
        feasible = ((foot[0] >= ls[0] - BOX_TOL) and (foot[0] <= hs[0] + BOX_TOL)
                    and not degenerate)
        point = np.minimum(np.maximum(foot, ls), hs)
    else:
        direction = np.array([-an[1], an[0]])
        t_lo, t_hi = -np.inf, np.inf
        for k in range(2):
            d = direction[k]
            if abs(d) > GEOMETRY_TOL:
                t1 = (ls[k] - foot[k]) / d
                t2 = (hs[k] - foot[k]) / d
                t_lo = max(t_lo, min(t1, t2))
                t_hi = min(t_hi, max(t1, t2))
            elif not ((foot[k] >= ls[k] - BOX_TOL) and (foot[k] <= hs[k] + BOX_TOL)):
                t_hi = -np.inf
        feasible = (t_lo <= t_hi + GEOMETRY_TOL) and not degenerate
        t = min(max(0.0, t_lo), t_hi if feasible else t_lo)
        if not np.isfinite(t):
            t = 0.0
        point = np.minimum(np.maximum(foot + t * direction, ls), hs)
    if not feasible:
        out[:] = np.nan
        return False
    out[:] = point / s
    return True


@njit(cache=True, nogil=True)
def blend_single(P, x, b, u, margin, offset, family_bounds, box, out):
    """Value monitor + closed-form blend for one state (see the module docstring; ``box`` as for
    ``switch_single``). Returns ``(reason, Q(z, u_nom))``; the control goes to ``out``."""
    lo, hi, default, w = box[0], box[1], box[2], box[3]
    if not state_ok(x, b, family_bounds):
        out[:] = default
        return _BAD_STATE, math.nan
    if not _in_box(u, lo, hi):
        return _fallback(P, x, b, lo, hi, default, out, _BAD_NOMINAL), math.nan
    # the imagined adversary's action: one per state, used by all three checks
    u_o = np.empty(_nets.opponent_dim(P))
    _nets.opponent_action(P, x, b, u_o)
    q = _nets.q_given(P, x, b, u, u_o)
    if q >= margin:
        out[:] = np.minimum(np.maximum(u, lo), hi)
        return _CERTIFIED, q
    # the fallback only where the nominal is not certified (the same reasons as the general
    # path, which computes it for every row because latching needs it)
    m = u.shape[0]
    u_fb = np.empty(m)
    fb = _fallback(P, x, b, lo, hi, default, u_fb, _SWITCHED)
    out[:] = u_fb
    if fb != _SWITCHED:
        return fb, q
    if not np.isfinite(q):
        return _NONFINITE_VALUE, q
    grad = np.empty(m)
    q_fb = _nets.q_and_gradient_given(P, x, b, u_fb, u_o, grad)
    usable = np.isfinite(q_fb)
    for k in range(m):
        usable = usable and np.isfinite(grad[k])
    if usable:
        bound = margin + offset - q_fb + np.dot(grad, u_fb)
    else:
        grad[:] = 0.0
        bound = 1.0
    blended = np.empty(m)
    if not closed_form_single(u, lo, hi, grad, bound, w, blended) or not usable:
        return _BLEND_INFEASIBLE, q
    blended = np.minimum(np.maximum(blended, lo), hi)
    if np.sum(w * (blended - u) ** 2) > np.sum(w * (u_fb - u) ** 2) + GEOMETRY_TOL:
        return _SWITCHED, q
    q_blend = _nets.q_given(P, x, b, blended, u_o)
    if q_blend >= margin:
        out[:] = blended
        return _BLENDED, q
    return _BLEND_RECHECK_FAILED, q


ROLLOUT_OK, ROLLOUT_BAD_FALLBACK, ROLLOUT_BAD_ADVERSARY = 0, 1, 2


ADVERSARY_NETWORK, ADVERSARY_CONSTANT, ADVERSARY_INTERCEPT = 0, 1, 2


@njit(cache=True, nogil=True)
def rollout_single(P, J, x, b, u, horizon, project, terminal, terminal_margin, adversary,
                   constant, intercept):
    """``RolloutMonitor.check`` for one state, with one trained game as fallback and (terminal
    check) value, and the scenario's compiled joint step ``J`` (``games.compiled``): one step of
    ``u``, then ``horizon`` steps of the fallback, against the imagined adversary projected onto
    the inferred bound when ``project``.

    The imagined adversary (``shield.adversaries``): ``ADVERSARY_NETWORK``, the game's opponent
    actor; ``ADVERSARY_CONSTANT``, the raw action ``constant`` (m_o,) every step
    (``ConstantAdversary``); ``ADVERSARY_INTERCEPT``, ``InterceptAdversary``: control
    ``intercept[0]`` at the box's upper bound when the ego's lateral position (state index
    ``intercept[1]``) is >= the opponent's (``intercept[2]``), else at its lower bound, the others
    0. Raw actions are clipped to the opponent's box as the numpy monitor does.

    Returns ``(status, certified, finite, worst margin)``; status ``ROLLOUT_BAD_FALLBACK`` /
    ``ROLLOUT_BAD_ADVERSARY`` when a network returned a non-finite action (the numpy monitor
    raises then)."""
    m_o = J[0][4]
    x_cur, b_cur, u_cur = x.copy(), b.copy(), u.copy()
    x_next, b_next = np.empty_like(x), np.empty_like(b)
    u_o, applied = np.empty(m_o), np.empty(m_o)
    lo_o, hi_o = J[11][0, :m_o], J[11][1, :m_o]
    alive, failed, worst = True, False, np.inf
    for k in range(horizon + 1):
        if k > 0:
            _nets.control(P, x_cur, b_cur, u_cur)
            for i in range(u_cur.shape[0]):
                if not np.isfinite(u_cur[i]):
                    return ROLLOUT_BAD_FALLBACK, False, False, worst
        if adversary == ADVERSARY_NETWORK:
            _nets.opponent_action(P, x_cur, b_cur, u_o)
        elif adversary == ADVERSARY_CONSTANT:
            u_o[:] = constant
        else:
            u_o[:] = 0.0
            k_vy = intercept[0]
            u_o[k_vy] = hi_o[k_vy] if x_cur[intercept[1]] >= x_cur[intercept[2]] else lo_o[k_vy]
        for i in range(m_o):
            if not np.isfinite(u_o[i]):
                return ROLLOUT_BAD_ADVERSARY, False, False, worst
            u_o[i] = min(max(u_o[i], lo_o[i]), hi_o[i])
        _step.step(J, x_cur, b_cur, u_cur, u_o, project, x_next, b_next, applied)
        x_cur, x_next = x_next, x_cur
        b_cur, b_next = b_next, b_cur
        g = _step.failure(J, x_cur)
        worst = _step.nan_min(worst, g)
        if not g >= 0:
            failed = True
        if failed or _step.target(J, x_cur) >= 0:
            alive = False
            break
    finite = np.isfinite(worst) or not failed
    certified = not failed
    if terminal:
        v = _nets.value(P, x_cur, b_cur)
        finite = finite and (np.isfinite(v) or not alive)
        certified = certified and ((not alive) or (np.isfinite(v) and v >= terminal_margin))
    return ROLLOUT_OK, certified and finite, finite, worst
