"""The joint step F of the crossing scenarios for one state, compiled (numba).

The shield's rollout monitor imagines 20 steps of the joint game for every control it checks; at
batch 1 the numpy step (inferred bound, projection, belief update, dynamics, margins) spends about
0.4 ms per step between small array calls. ``joint_program(scenario)`` encodes a scenario's
components as arrays and the kernels below advance one state without leaving compiled code:

* ``step(J, x, b, u_e, u_o, project, x_out, b_out, u_applied)``: ``JointDynamics.step_unchecked``
  (the opponent action projected onto the inferred bound when ``project``, the physical step, the
  belief update once per step);
* ``failure(J, x)`` and ``target(J, x)``: the scenario's margins.

Supported components (``joint_program`` raises ``NotImplementedError`` naming anything else, and
callers then use the numpy path): ego ``Bicycle5D`` (with the exact split at the speed and
steering bounds) or ``PointMass3D``; opponent ``Human2D`` or ``CrossingHuman1D``; hypothesis
families of ``BoxSet`` or equal-parameter ``GoalBandSet`` members with set-centre or constant
mixture likelihoods; ``BayesianUpdater`` or ``ClampedLogOddsUpdater``; ``RoadCrossingMargins``
or ``CrossingLineMargins``. Each kernel is the numpy code written for one row, in the same order;
``tests/test_compiled_step.py`` checks them against the numpy model on random states. Like every
numba kernel they do not check shapes (no bound checks): callers validate their inputs first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .belief import BayesianUpdater
from .dynamics import Bicycle5D, CrossingHuman1D, Human2D, PointMass3D, bicycle_rk4
from .hypotheses import PLAUSIBILITY_TOL
from .jit import HAVE_NUMBA, njit
from .scenarios.crossing18d import widening_left_edge

__all__ = ["JointProgram", "joint_program", "step", "failure", "target", "HAVE_NUMBA"]

# model kinds
_BICYCLE, _POINT_MASS = 0, 1
_HUMAN_2D, _HUMAN_1D = 0, 1
_ROAD, _LINE = 0, 1
_BAYES, _LOG_ODDS = 0, 1
_BOX, _BAND = 0, 1
# rows of ``ints``
(_EGO_KIND, _OPP_KIND, _N_EGO, _N_OPP, _M_O, _MARGIN_KIND, _UPDATER_KIND, _SPEED_TERM,
 _N_FAM, _N_JOINT) = range(10)


@dataclass(frozen=True)
class JointProgram:
    """A scenario's joint dynamics and margins as arrays (see the module docstring).

    ``ints``: kinds and sizes; ``ego (8,)``: ``dt, wheelbase, v_lo, v_hi, d_lo, d_hi``;
    ``margins (16,)``: the margin parameters of the scenario's kind; ``updater (2,)``: floor and
    the log-odds clamp; ``fam_i (F, 7)``: per family ``kind, K, belief start, uses set centres,
    number of observed axes, position index 0, 1``; ``fam_f (F, 10)``: ``threshold, sigma,
    gain (2), half width (2), full lower (2), full upper (2)``; ``hyp (F, K, 4)``: box
    ``lo0, lo1, hi0, hi1`` or band goal ``g0, g1``; ``axes (F, 2)``; ``comp_n (F, K)`` likelihood
    components (0: the set centre); ``comp_mu (F, K, C, 2)``; ``joint (J, F)``; ``full (2, 2)``:
    the opponent's physical box.
    """

    ints: np.ndarray
    ego: np.ndarray
    margins: np.ndarray
    updater: np.ndarray
    fam_i: np.ndarray
    fam_f: np.ndarray
    hyp: np.ndarray
    axes: np.ndarray
    comp_n: np.ndarray
    comp_mu: np.ndarray
    joint: np.ndarray
    full: np.ndarray

    @property
    def arrays(self) -> tuple:
        return (self.ints, self.ego, self.margins, self.updater, self.fam_i, self.fam_f,
                self.hyp, self.axes, self.comp_n, self.comp_mu, self.joint, self.full)


def _unsupported(what) -> NotImplementedError:
    return NotImplementedError(f"compiled joint step: {what} is not supported (the numpy path "
                               f"is used)")


def _refuse_admissible(space) -> None:
    if space.admissible is not None:
        raise _unsupported(f"an admissible set ({type(space.admissible).__name__})")


def joint_program(scenario) -> JointProgram:
    """Encode ``scenario`` (see the module docstring for what is supported)."""
    from .scenarios.crossing5d import ClampedLogOddsUpdater, CrossingLineMargins
    from .scenarios.crossing18d import RoadCrossingMargins

    dyn, space, upd, mar = (scenario.dynamics, scenario.hypotheses, scenario.updater,
                            scenario.margins)
    ints = np.zeros(10, dtype=np.int64)
    ego = np.zeros(8)
    if type(dyn.ego) is Bicycle5D:
        e = dyn.ego
        ints[_EGO_KIND] = _BICYCLE
        ego[:6] = (e.dt, e.wheelbase, *e.speed_bounds, *e.steer_bounds)
    elif type(dyn.ego) is PointMass3D:
        e = dyn.ego
        ints[_EGO_KIND] = _POINT_MASS
        ego[:4] = (e.dt, 0.0, *e.speed_bounds)
    else:
        raise _unsupported(type(dyn.ego).__name__)
    if type(dyn.opponent) is Human2D:
        ints[_OPP_KIND] = _HUMAN_2D
    elif type(dyn.opponent) is CrossingHuman1D:
        ints[_OPP_KIND] = _HUMAN_1D
    else:
        raise _unsupported(type(dyn.opponent).__name__)
    ints[_N_EGO], ints[_N_OPP] = dyn.ego.state_dim, dyn.opponent.state_dim
    ints[_M_O] = dyn.opponent.control_dim
    if ints[_M_O] > 2:
        raise _unsupported("an opponent control of more than 2 dimensions")
    margins = np.zeros(16)
    if type(mar) is RoadCrossingMargins:
        ints[_MARGIN_KIND], ints[_SPEED_TERM] = _ROAD, int(mar.speed_term)
        margins[:14] = (mar.right_edge_y, mar.two_lane_left_y, mar.four_lane_left_y,
                        mar.widening_start_x, mar.widening_end_x, *mar.footprint,
                        mar.collision_radius, mar.heading_limit, *mar.speed_bounds,
                        mar.completion_x)
    elif type(mar) is CrossingLineMargins:
        ints[_MARGIN_KIND] = _LINE
        margins[:5] = (mar.road_lower_y, mar.road_upper_y, mar.line_x, mar.collision_radius,
                       mar.completion_x)
    else:
        raise _unsupported(type(mar).__name__)
    updater = np.zeros(2)
    if type(upd) is BayesianUpdater:
        ints[_UPDATER_KIND] = _BAYES
        updater[0] = upd.floor
    elif type(upd) is ClampedLogOddsUpdater:
        ints[_UPDATER_KIND] = _LOG_ODDS
        updater[:] = (upd.floor, upd.max_log_odds)
    else:
        raise _unsupported(type(upd).__name__)

    _refuse_admissible(space)
    fams = space.families
    n_f, k_max = len(fams), max(f.size for f in fams)
    c_max = max([len(h.likelihood_means or ()) for f in fams for h in f.hypotheses] + [1])
    fam_i = np.zeros((n_f, 7), dtype=np.int64)
    fam_f = np.zeros((n_f, 10))
    hyp = np.zeros((n_f, k_max, 4))
    axes = np.zeros((n_f, 2), dtype=np.int64)
    comp_n = np.zeros((n_f, k_max), dtype=np.int64)
    comp_mu = np.zeros((n_f, k_max, c_max, 2))
    for f, (fam, sl) in enumerate(zip(fams, space.slices(), strict=True)):
        stacked = fam.stacked_sets
        if stacked is None or stacked[0] not in ("box", "band"):
            raise _unsupported(f"family {fam.name!r} with mixed, unequal or belief-dependent "
                               f"sets")
        fam_i[f, 1:5] = (fam.size, sl.start, int(fam.uses_set_centres), len(fam.observed_axes))
        fam_f[f, :2] = (fam.threshold, fam.sigma)
        axes[f, :len(fam.observed_axes)] = fam.observed_axes
        if stacked[0] == "box":
            fam_i[f, 0] = _BOX
            m = stacked[1].shape[1]
            hyp[f, :fam.size, 0:m] = stacked[1]
            hyp[f, :fam.size, 2:2 + m] = stacked[2]
        else:
            fam_i[f, 0] = _BAND
            _, goals, gain, half, lo, hi, pos = stacked
            fam_i[f, 5:7] = pos
            fam_f[f, 2:10] = (*gain, *half, *lo, *hi)
            hyp[f, :fam.size, 0:2] = goals
        for k, h in enumerate(fam.hypotheses):
            if h.likelihood_means is not None:
                mu = np.asarray(h.likelihood_means, dtype=float)
                comp_n[f, k] = mu.shape[0]
                comp_mu[f, k, :mu.shape[0], :mu.shape[1]] = mu
    full = np.zeros((2, 2))
    m_o = int(ints[_M_O])
    full[0, :m_o], full[1, :m_o] = space.full_lower, space.full_upper
    ints[_N_FAM], ints[_N_JOINT] = n_f, space.num_joint
    return JointProgram(ints, ego, margins, updater, fam_i, fam_f, hyp, axes, comp_n, comp_mu,
                        space.joint_index(), full)


# --- kernels -----------------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _time_to_bound(value, rate, lower, upper):
    t = np.inf
    if rate > 0.0:
        t = (upper - value) / rate
    elif rate < 0.0:
        t = (lower - value) / rate
    return t if t > 0.0 or t != t else 0.0


_rk4 = njit(cache=True, nogil=True)(bicycle_rk4)  # the numpy model's own RK4 segment


@njit(cache=True, nogil=True)
def _bicycle(ego, s, a, omega, out):
    dt, inv_l = ego[0], 1.0 / ego[1]
    v_lo, v_hi, d_lo, d_hi = ego[2], ego[3], ego[4], ego[5]
    x, y, v, psi, delta = s[0], s[1], s[2], s[3], s[4]
    t_v = _time_to_bound(v, a, v_lo, v_hi)
    t_d = _time_to_bound(delta, omega, d_lo, d_hi)
    if not (min(t_v, t_d) < dt):
        x, y, v, psi, delta = _rk4(x, y, v, psi, delta, a, omega, dt, inv_l)
    else:  # split at the bound times (Bicycle5D._split_step for one row)
        v_target = v_hi if a > 0 else v_lo
        d_target = d_hi if omega > 0 else d_lo
        elapsed, v_done, d_done = 0.0, False, False
        for _ in range(3):
            t_next = min(np.inf if v_done else t_v, np.inf if d_done else t_d)
            seg_end = min(t_next, dt)
            h = max(seg_end - elapsed, 0.0)
            x, y, v, psi, delta = _rk4(x, y, v, psi, delta, a, omega, h, inv_l)
            elapsed = seg_end
            if (not v_done) and t_v <= seg_end and t_v < dt:
                v, a, v_done = v_target, 0.0, True
            if (not d_done) and t_d <= seg_end and t_d < dt:
                delta, omega, d_done = d_target, 0.0, True
            if elapsed >= dt:
                break
    out[0], out[1], out[2] = x, y, v
    out[3] = (psi + np.pi) % (2.0 * np.pi) - np.pi
    out[4] = delta


@njit(cache=True, nogil=True)
def _point_mass(ego, s, a, w, out):
    dt, v_lo, v_hi = ego[0], ego[2], ego[3]
    x, y, v = s[0], s[1], s[2]
    t_v = min(_time_to_bound(v, a, v_lo, v_hi), dt)
    if t_v < dt:
        v_mid = v_hi if a > 0 else v_lo
    else:
        v_mid = v + a * t_v
    out[0] = x + v * t_v + 0.5 * a * t_v * t_v + v_mid * (dt - t_v)
    out[1] = y + w * dt
    out[2] = v_mid


@njit(cache=True, nogil=True)
def _family_boxes(J, f, x, lo, hi):
    """Per-hypothesis boxes of family ``f`` at ``x`` into ``lo, hi (K, 2)``."""
    fam_i, fam_f, hyp = J[4], J[5], J[6]
    k_count, m_o = fam_i[f, 1], J[0][_M_O]
    for k in range(k_count):
        if fam_i[f, 0] == _BOX:
            for i in range(m_o):
                lo[k, i], hi[k, i] = hyp[f, k, i], hyp[f, k, 2 + i]
        else:
            for i in range(2):
                v = fam_f[f, 2 + i] * (x[fam_i[f, 5 + i]] - hyp[f, k, i])
                v = min(max(v, fam_f[f, 6 + i]), fam_f[f, 8 + i])
                lo[k, i] = max(v - fam_f[f, 4 + i], fam_f[f, 6 + i])
                hi[k, i] = min(v + fam_f[f, 4 + i], fam_f[f, 8 + i])
    return k_count


@njit(cache=True, nogil=True)
def _project(J, x, b, u, out):
    """The nearest point of the inferred bound to ``u`` (HypothesisSpace.inferred_bound and
    InferredBound.project for one row, with the relaxation from the last family)."""
    ints, fam_i, fam_f, joint, full = J[0], J[4], J[5], J[10], J[11]
    n_f, n_j, m_o = ints[_N_FAM], ints[_N_JOINT], ints[_M_O]
    k_max = J[6].shape[1]
    lo_f = np.empty((n_f, k_max, 2))
    hi_f = np.empty((n_f, k_max, 2))
    for f in range(n_f):
        _family_boxes(J, f, x, lo_f[f], hi_f[f])
    lo = np.empty(2)
    hi = np.empty(2)
    for level in range(n_f, -1, -1):
        best, found = np.inf, False
        for j in range(n_j):
            plausible = True
            for f in range(level):
                if not b[fam_i[f, 2] + joint[j, f]] >= fam_f[f, 0] - PLAUSIBILITY_TOL:
                    plausible = False
                    break
            if not plausible:
                continue
            empty = False
            for i in range(m_o):
                lo[i], hi[i] = full[0, i], full[1, i]
                for f in range(level):
                    lo[i] = max(lo[i], lo_f[f, joint[j, f], i])
                    hi[i] = min(hi[i], hi_f[f, joint[j, f], i])
                if not lo[i] <= hi[i]:
                    empty = True
            if empty:
                continue
            dist = 0.0
            for i in range(m_o):
                c = min(max(u[i], lo[i]), hi[i])
                dist += (c - u[i]) * (c - u[i])
            if not found or dist < best:
                best, found = dist, True
                for i in range(m_o):
                    out[i] = min(max(u[i], lo[i]), hi[i])
        if found:
            return level
    return -1  # unreachable: level 0 is the full box


@njit(cache=True, nogil=True)
def _exponent(J, f, u, mu):
    """(u . mu - |mu|^2 / 2) / sigma^2 over the family's observed axes (games.belief)."""
    axes, n_axes, sigma = J[7], J[4][f, 4], J[5][f, 1]
    s = 0.0
    for a in range(n_axes):
        i = axes[f, a]
        s += u[i] * mu[i] - 0.5 * mu[i] * mu[i]
    return s / sigma ** 2


@njit(cache=True, nogil=True)
def _log_likelihood(J, f, x, u, out):
    """Per hypothesis of family ``f`` (BayesianUpdater.log_likelihood for one row)."""
    fam_i, comp_n, comp_mu = J[4], J[8], J[9]
    k_count = fam_i[f, 1]
    lo = np.empty((k_count, 2))
    hi = np.empty((k_count, 2))
    _family_boxes(J, f, x, lo, hi)
    centre = np.empty(2)
    for k in range(k_count):
        if comp_n[f, k] == 0:  # the set's centre (goal bands: the saturated nominal velocity)
            for i in range(2):
                if fam_i[f, 0] == _BAND:
                    fam_f, hyp = J[5], J[6]
                    v = fam_f[f, 2 + i] * (x[fam_i[f, 5 + i]] - hyp[f, k, i])
                    centre[i] = min(max(v, fam_f[f, 6 + i]), fam_f[f, 8 + i])
                else:
                    centre[i] = 0.5 * (lo[k, i] + hi[k, i])
            out[k] = _exponent(J, f, u, centre)
            continue
        n_c = comp_n[f, k]
        expo = np.empty(n_c)
        top = -np.inf
        for c in range(n_c):
            expo[c] = _exponent(J, f, u, comp_mu[f, k, c])
            top = max(top, expo[c])
        acc = 0.0
        for c in range(n_c):
            acc += math.exp(expo[c] - top)
        out[k] = top + math.log(acc / n_c)


@njit(cache=True, nogil=True)
def _update_belief(J, x, b, u, out):
    ints, upd, fam_i = J[0], J[3], J[4]
    for f in range(ints[_N_FAM]):
        k_count, start = fam_i[f, 1], fam_i[f, 2]
        ll = np.empty(k_count)
        _log_likelihood(J, f, x, u, ll)
        if ints[_UPDATER_KIND] == _LOG_ODDS:  # two hypotheses, clamped log-odds
            s_max = upd[1]
            p0, p1 = b[start], b[start + 1]
            s = (math.log(p0) if p0 > 0 else -np.inf) - (math.log(p1) if p1 > 0 else -np.inf)
            s = min(max(s + (ll[0] - ll[1]), -s_max), s_max)
            first = 1.0 / (1.0 + math.exp(-s))
            out[start], out[start + 1] = first, 1.0 - first
            continue
        floor = upd[0]
        top = -np.inf
        logit = np.empty(k_count)
        for k in range(k_count):
            p = b[start + k]
            logit[k] = (math.log(p) if p > 0 else -np.inf) + ll[k]
            top = max(top, logit[k])
        total = 0.0
        for k in range(k_count):
            logit[k] = math.exp(logit[k] - top)
            total += logit[k]
        for k in range(k_count):
            out[start + k] = floor + (1.0 - k_count * floor) * (logit[k] / total)


@njit(cache=True, nogil=True)
def step(J, x, b, u_e, u_o, project, x_out, b_out, u_applied):
    """One joint step for one state (``JointDynamics.step_unchecked``); writes the next state,
    the next belief and the opponent action actually applied."""
    ints, ego = J[0], J[1]
    m_o = ints[_M_O]
    if project:
        _project(J, x, b, u_o, u_applied)
    else:
        for i in range(m_o):
            u_applied[i] = u_o[i]
    n_e = ints[_N_EGO]
    if ints[_EGO_KIND] == _BICYCLE:
        _bicycle(ego, x, u_e[0], u_e[1], x_out)
    else:
        _point_mass(ego, x, u_e[0], u_e[1], x_out)
    dt = ego[0]
    for i in range(ints[_N_OPP]):
        x_out[n_e + i] = x[n_e + i] + dt * u_applied[i]
    _update_belief(J, x, b, u_applied, b_out)


@njit(cache=True, nogil=True)
def nan_min(a, b):
    """``np.minimum``: NaN if either is NaN."""
    if a != a or b != b:
        return np.nan
    return a if a < b else b


@njit(cache=True, nogil=True)
def _fmax(a, b):
    return max(a, b)


@njit(cache=True, nogil=True)
def _fmin(a, b):
    return min(a, b)


_left_edge = njit(cache=True, nogil=True)(widening_left_edge)


@njit(cache=True, nogil=True)
def failure(J, x):
    """The failure margin g(x) (>= 0 safe) of the scenario's margins."""
    ints, m = J[0], J[2]
    if ints[_MARGIN_KIND] == _LINE:
        road = nan_min(x[1] - m[0], m[1] - x[1])
        return nan_min(road, math.hypot(x[0] - m[2], x[1] - x[3]) - m[3])
    right, two, four, ws, we = m[0], m[1], m[2], m[3], m[4]
    f_lo, f_hi, s_lo, s_hi = m[5], m[6], m[7], m[8]
    left = _left_edge(x[0], two, four, ws, we, _fmax, _fmin)
    sp, cp = math.sin(x[3]), math.cos(x[3])
    road = np.inf
    for lon, lat in ((f_lo, s_lo), (f_lo, s_hi), (f_hi, s_lo), (f_hi, s_hi)):
        yc = x[1] + sp * lon + cp * lat
        road = nan_min(road, nan_min(left - yc, yc - right))
    out = m[10] - abs(x[3])
    out = nan_min(out, road)
    out = nan_min(out, math.hypot(x[0] - x[5], x[1] - x[6]) - m[9])
    if ints[_SPEED_TERM]:
        out = nan_min(out, nan_min(x[2] - m[11], m[12] - x[2]))
    return out


@njit(cache=True, nogil=True)
def target(J, x):
    """The target margin l(x) (>= 0: the ego has passed the completion line)."""
    ints, m = J[0], J[2]
    return x[0] - (m[4] if ints[_MARGIN_KIND] == _LINE else m[13])
