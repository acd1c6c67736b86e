"""Dynamics against closed forms and an independent ODE reference.

Tolerances:
* Straight-line motion (delta = omega = 0, constant a): the integrand v(t) cos(psi) is linear in t,
  and RK4 on an integrand that depends on t only is Simpson's rule, exact for cubics. The only
  error is rounding: 1e-9 over 20 steps.
* Constant turn (constant delta, a = omega = 0): psi is linear in t (RK4 exact), x and y are
  Simpson's rule applied to v cos(psi0 + w t). Simpson's error per step of length h is
  h^5 / 2880 max|f''''| with |f''''| <= v w^4, so over T seconds the global error is at most
  T v w^4 h^4 / 2880; the tests use that bound (plus rounding).
* Bound hits inside a step: the step is split at the hit time, so each piece is again exact (linear
  v, constant psi) or Simpson on a short piece; the reference is scipy's DOP853 at 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from games import Bicycle5D, CrossingDynamics, CrossingHuman1D, Human2D, PointMass3D

BIKE = Bicycle5D()
POINT = PointMass3D()
L = BIKE.wheelbase
DT = BIKE.dt


def wrap(angle):
    return np.angle(np.exp(1j * np.asarray(angle)))


def roll(model, state, control, steps):
    state = np.asarray(state, float)
    for _ in range(steps):
        state = model.step(state, control)
    return state


# --- Bicycle5D: closed forms -------------------------------------------------------------------

@pytest.mark.parametrize("psi0", [0.0, 0.3, -1.2, 2.5])
@pytest.mark.parametrize("a", [0.5, -0.4, 0.0])
def test_bicycle_straight_line_matches_closed_form(psi0, a):
    x0, y0, v0, steps = 3.0, -2.0, 10.0, 20
    t = steps * DT
    out = roll(BIKE, [x0, y0, v0, psi0, 0.0], [a, 0.0], steps)
    s = v0 * t + 0.5 * a * t * t
    expected = [x0 + s * np.cos(psi0), y0 + s * np.sin(psi0), v0 + a * t, psi0, 0.0]
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("delta", [0.2, -0.2, 0.35, -0.05])
@pytest.mark.parametrize("v", [4.0, 12.0])
def test_bicycle_constant_turn_is_a_circle_of_radius_l_over_tan_delta(delta, v):
    x0, y0, psi0, steps = 1.0, 2.0, 0.4, 30
    t = steps * DT
    w = v * np.tan(delta) / L
    radius = L / np.tan(delta)
    out = roll(BIKE, [x0, y0, v, psi0, delta], [0.0, 0.0], steps)
    psi_t = psi0 + w * t
    x_t = x0 + radius * (np.sin(psi_t) - np.sin(psi0))
    y_t = y0 - radius * (np.cos(psi_t) - np.cos(psi0))
    tol = t * v * w**4 * DT**4 / 2880 + 1e-9
    assert abs(out[0] - x_t) <= tol
    assert abs(out[1] - y_t) <= tol
    assert abs(wrap(out[3] - psi_t)) <= 1e-9
    assert out[2] == v and out[4] == delta
    # the path stays on the circle around the centre (x0 - R sin psi0, y0 + R cos psi0)
    centre = np.array([x0 - radius * np.sin(psi0), y0 + radius * np.cos(psi0)])
    assert abs(np.hypot(*(out[:2] - centre)) - abs(radius)) <= 2 * tol


def test_bicycle_heading_is_wrapped():
    out = roll(BIKE, [0.0, 0.0, 15.0, 3.0, 0.35], [0.0, 0.0], 5)
    assert -np.pi <= out[3] < np.pi


# --- Bicycle5D: exact bound handling ------------------------------------------------------------

@pytest.mark.parametrize("v0, a, bound", [(19.9, 4.0, 20.0), (19.99, 1.0, 20.0), (0.3, -6.0, 0.0),
                                          (0.05, -1.0, 0.0)])
def test_bicycle_speed_bound_inside_step_is_exact(v0, a, bound):
    x0 = 7.0
    t_hit = (bound - v0) / a
    assert 0 < t_hit < DT
    out = BIKE.step([x0, 1.0, v0, 0.0, 0.0], [a, 0.0])
    x_exact = x0 + v0 * t_hit + 0.5 * a * t_hit**2 + bound * (DT - t_hit)
    assert out[2] == bound
    np.testing.assert_allclose(out[0], x_exact, rtol=0, atol=1e-12)
    assert out[1] == 1.0 and out[3] == 0.0


def test_bicycle_at_speed_bound_pushing_outward_stays_there():
    out = BIKE.step([0.0, 0.0, 20.0, 0.0, 0.0], [4.0, 0.0])
    assert out[2] == 20.0 and abs(out[0] - 2.0) <= 1e-12
    out = BIKE.step([0.0, 0.0, 0.0, 0.0, 0.0], [-6.0, 0.0])
    assert out[2] == 0.0 and out[0] == 0.0


@pytest.mark.parametrize("d0, omega, bound", [(0.3, 2.5, 0.35), (-0.3, -2.5, -0.35),
                                              (0.34, 0.5, 0.35)])
def test_bicycle_steer_bound_inside_step_is_exact(d0, omega, bound):
    v, psi0 = 10.0, 0.1
    t_hit = (bound - d0) / omega
    assert 0 < t_hit < DT
    out = BIKE.step([0.0, 0.0, v, psi0, d0], [0.0, omega])
    assert out[4] == bound
    # psi' = v tan(delta(t)) / L, integrated by hand: int tan = -log(cos) / omega
    psi_exact = psi0 + v / L * ((np.log(np.cos(d0)) - np.log(np.cos(bound))) / omega
                                + np.tan(bound) * (DT - t_hit))
    # the ramp piece is Simpson's rule on f(t) = v tan(d0 + omega t) / L; its error is at most
    # t_hit^5 / 2880 max|f''''|, with tan'''' = 8 tan (1 + tan^2) (2 + 3 tan^2) at |delta| <= 0.35
    tb = np.tan(0.35)
    f4 = v / L * omega**4 * 8 * tb * (1 + tb**2) * (2 + 3 * tb**2)
    assert abs(out[3] - psi_exact) <= t_hit**5 / 2880 * f4 + 1e-12


def _hit_times(state, control, model=BIKE):
    """Times in [0, dt) at which v and delta reach the bound they move toward (inf if none)."""
    _, _, v0, _, d0 = state
    a, omega = control
    out = []
    for value, rate, (lo, hi) in ((v0, a, model.speed_bounds), (d0, omega, model.steer_bounds)):
        t_hit = np.inf
        if rate != 0:
            with np.errstate(over="ignore"):  # a subnormal rate: the hit time is inf
                t_hit = max(((hi if rate > 0 else lo) - value) / rate, 0.0)
        out.append(t_hit if t_hit < model.dt else np.inf)
    return out


def _breaks(state, control, model=BIKE):
    return [0.0] + sorted(t for t in _hit_times(state, control, model) if t < np.inf) + [model.dt]


def _ramp(value, rate, lo, hi, t):
    return np.clip(value + rate * t, lo, hi)


def _reference_bicycle_step(state, control, model=BIKE):
    """Independent reference: v and delta as saturating ramps, x/y/psi by DOP853 piecewise."""
    x, y, v0, psi, d0 = state
    a, omega = control
    (v_lo, v_hi), (d_lo, d_hi) = model.speed_bounds, model.steer_bounds

    def rhs(t, s):
        v = _ramp(v0, a, v_lo, v_hi, t)
        d = _ramp(d0, omega, d_lo, d_hi, t)
        return [v * np.cos(s[2]), v * np.sin(s[2]), v * np.tan(d) / model.wheelbase]

    breaks = _breaks(state, control, model)
    s = np.array([x, y, psi])
    for t0, t1 in zip(breaks[:-1], breaks[1:], strict=True):
        if t1 > t0:
            s = solve_ivp(rhs, (t0, t1), s, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    return np.array([s[0], s[1], _ramp(v0, a, v_lo, v_hi, model.dt), s[2],
                     _ramp(d0, omega, d_lo, d_hi, model.dt)])


def _textbook_rk4_step(state, control, model=BIKE):
    """Classic RK4 on the full 5-state ODE, one RK4 step per piece between the bound-hit times,
    with a saturated input set to zero after its hit (written here independently)."""
    (v_lo, v_hi), (d_lo, d_hi) = model.speed_bounds, model.steer_bounds
    s = np.array(state, float)
    a, omega = control

    def f(s, a, omega):
        return np.array([s[2] * np.cos(s[3]), s[2] * np.sin(s[3]), a,
                         s[2] * np.tan(s[4]) / model.wheelbase, omega])

    t_v, t_d = _hit_times(state, control, model)
    breaks = _breaks(state, control, model)
    for t0, t1 in zip(breaks[:-1], breaks[1:], strict=True):
        h = t1 - t0
        k1 = f(s, a, omega)
        k2 = f(s + 0.5 * h * k1, a, omega)
        k3 = f(s + 0.5 * h * k2, a, omega)
        k4 = f(s + h * k3, a, omega)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if t1 == t_v and a != 0:
            s[2], a = (v_hi if a > 0 else v_lo), 0.0
        if t1 == t_d and omega != 0:
            s[4], omega = (d_hi if omega > 0 else d_lo), 0.0
    s[3] = wrap(s[3])
    return s


@pytest.mark.parametrize("state, control, v_end, d_end", [
    # v hits 20 at t = 0.0125, delta hits -0.35 at t = 0.02
    ([5.0, 3.0, 19.95, 0.2, -0.3], [4.0, -2.5], 20.0, -0.35),
    # the order reversed: delta hits 0.35 at t = 0.004, v hits 0 at t = 0.0333
    ([5.0, 3.0, 0.2, 0.2, 0.34], [-6.0, 2.5], 0.0, 0.35),
])
def test_bicycle_both_bounds_inside_one_step(state, control, v_end, d_end):
    state, control = np.array(state), np.array(control)
    out = BIKE.step(state, control)
    assert out[2] == v_end and out[4] == d_end
    np.testing.assert_allclose(out, _textbook_rk4_step(state, control), rtol=0, atol=1e-12)
    # against the exact flow: RK4 is 4th order, so two steps of dt/2 must cut the error by
    # about 2^4 = 16 (we ask for 8) unless it is at the reference's own accuracy already
    ref = _reference_bicycle_step(state, control)
    half = Bicycle5D(dt=DT / 2)
    err_full = np.max(np.abs(out - ref))
    err_half = np.max(np.abs(half.step(half.step(state, control), control) - ref))
    assert err_full < 1e-5
    assert err_half < err_full / 8 or err_full < 1e-10


@given(v0=st.floats(0.0, 20.0), d0=st.floats(-0.35, 0.35), a=st.floats(-6.0, 4.0),
       omega=st.floats(-2.5, 2.5), psi=st.floats(-3.0, 3.0))
def test_bicycle_step_is_piecewise_rk4_and_respects_bounds(v0, d0, a, omega, psi):
    state = np.array([0.0, 0.0, v0, psi, d0])
    out = BIKE.step(state, [a, omega])
    assert 0.0 <= out[2] <= 20.0 and -0.35 <= out[4] <= 0.35
    np.testing.assert_allclose(out[2], np.clip(v0 + a * DT, 0.0, 20.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[4], np.clip(d0 + omega * DT, -0.35, 0.35), rtol=0, atol=1e-12)
    ref = _textbook_rk4_step(state, [a, omega])
    np.testing.assert_allclose(out[[0, 1, 2, 4]], ref[[0, 1, 2, 4]], rtol=0, atol=1e-12)
    assert abs(wrap(out[3] - ref[3])) <= 1e-12


# --- PointMass3D ------------------------------------------------------------------------------

def test_point_mass_straight_line_matches_closed_form():
    out = roll(POINT, [1.0, 2.0, 10.0], [1.5, -0.5], 20)
    t = 20 * DT
    np.testing.assert_allclose(out, [1.0 + 10.0 * t + 0.75 * t * t, 2.0 - 0.5 * t, 10.0 + 1.5 * t],
                               rtol=0, atol=1e-9)


@given(v0=st.floats(0.0, 20.0), a=st.floats(-6.0, 4.0), w=st.floats(-2.0, 2.0))
def test_point_mass_speed_bounds_piecewise_exact(v0, a, w):
    out = POINT.step([10.0, 3.0, v0], [a, w])
    v_free = v0 + a * DT
    if (v_free > 20.0 or v_free < 0.0):
        bound = 20.0 if v_free > 20.0 else 0.0
        t_hit = (bound - v0) / a
        x_exact = 10.0 + v0 * t_hit + 0.5 * a * t_hit**2 + bound * (DT - t_hit)
        assert out[2] == bound
    else:
        x_exact = 10.0 + v0 * DT + 0.5 * a * DT**2
        np.testing.assert_allclose(out[2], v_free, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0], x_exact, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[1], 3.0 + w * DT, rtol=0, atol=1e-12)


@pytest.mark.parametrize("v0, a, bound", [(19.9, 4.0, 20.0), (0.3, -6.0, 0.0)])
def test_point_mass_speed_bound_hand_case(v0, a, bound):
    t_hit = (bound - v0) / a
    out = POINT.step([0.0, 0.0, v0], [a, 0.0])
    assert out[2] == bound
    assert abs(out[0] - (v0 * t_hit + 0.5 * a * t_hit**2 + bound * (DT - t_hit))) <= 1e-12


def test_humans_are_velocity_integrators():
    np.testing.assert_allclose(Human2D().step([80.0, 10.0], [0.5, -7.0]), [80.05, 9.3],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(CrossingHuman1D().step([4.0], [2.0]), [4.2], rtol=0, atol=1e-12)
    assert CrossingHuman1D(line_x=90.0).position(np.array([[3.0]])).tolist() == [[90.0, 3.0]]


# --- batching -----------------------------------------------------------------------------------

def _random_bicycle_batch(rng, shape):
    state = np.stack([rng.uniform(-10, 10, shape), rng.uniform(-5, 5, shape),
                      rng.choice([0.05, 10.0, 19.95], shape), rng.uniform(-3, 3, shape),
                      rng.choice([-0.34, 0.0, 0.34], shape)], axis=-1)
    control = np.stack([rng.uniform(-6, 4, shape), rng.uniform(-2.5, 2.5, shape)], axis=-1)
    return state, control


@pytest.mark.parametrize("model", [BIKE, POINT, Human2D(), CrossingHuman1D()],
                         ids=lambda m: type(m).__name__)
def test_batch_over_leading_axes_equals_loop(model, rng):
    shape = (3, 4)
    if model is BIKE:
        state, control = _random_bicycle_batch(rng, shape)
    else:
        state = rng.uniform(0.0, 20.0, shape + (model.state_dim,))
        lo, hi = model.control_lower, model.control_upper
        control = lo + (hi - lo) * rng.uniform(size=shape + (model.control_dim,))
    out = model.step(state, control)
    assert out.shape == shape + (model.state_dim,)
    for i in range(shape[0]):
        for j in range(shape[1]):
            np.testing.assert_allclose(out[i, j], model.step(state[i, j], control[i, j]),
                                       rtol=0, atol=1e-12)


def test_bicycle_batch_with_mixed_bound_hits_equals_loop(rng):
    # a batch where some elements hit bounds and others do not exercises the split path
    state, control = _random_bicycle_batch(rng, (50,))
    out = BIKE.step(state, control)
    for k in range(50):
        np.testing.assert_allclose(out[k], BIKE.step(state[k], control[k]), rtol=0, atol=1e-12)


def test_control_broadcasts_against_state_batch():
    state = np.tile([0.0, 0.0, 10.0, 0.0, 0.0], (4, 1))
    out = BIKE.step(state, [1.0, 0.0])
    assert out.shape == (4, 5)
    np.testing.assert_array_equal(out, np.tile(BIKE.step(state[0], [1.0, 0.0]), (4, 1)))


def test_crossing_dynamics_stacks_ego_and_opponent(rng):
    dyn = CrossingDynamics(BIKE, Human2D())
    x = np.array([[10.0, 4.0, 12.0, 0.1, 0.05, 80.0, 15.0]])
    out = dyn.step(x, [[1.0, 0.5]], [[0.3, -4.0]])
    np.testing.assert_allclose(out[:, :5], BIKE.step(x[:, :5], [[1.0, 0.5]]), rtol=0, atol=0)
    np.testing.assert_allclose(out[:, 5:], [[80.03, 14.6]], rtol=0, atol=1e-12)
    assert dyn.state_names == ("x", "y", "v", "psi", "delta", "x_h", "y_h")


# --- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize("model, state, control, match", [
    (BIKE, [0, 0, 10, 0, 0], [4.1, 0.0], "expected values inside"),
    (BIKE, [0, 0, 10, 0, 0], [-6.1, 0.0], "expected values inside"),
    (BIKE, [0, 0, 10, 0, 0], [0.0, 2.6], "expected values inside"),
    (BIKE, [0, 0, 10, 0, 0], [0.0, -2.6], "expected values inside"),
    (POINT, [0, 0, 10], [0.0, 2.1], "expected values inside"),
    (POINT, [0, 0, 10], [4.5, 0.0], "expected values inside"),
    (Human2D(), [80, 5], [0.0, 2.5], "expected values inside"),
    (Human2D(), [80, 5], [-0.8, 0.0], "expected values inside"),
    (CrossingHuman1D(), [5], [-8.5], "expected values inside"),
    (BIKE, [0, 0, 10, 0], [0.0, 0.0], r"state: expected shape \(\.\.\., 5\)"),
    (BIKE, [0, 0, 10, 0, 0], [0.0], r"control: expected shape \(\.\.\., 2\)"),
    (BIKE, [0, 0, np.nan, 0, 0], [0.0, 0.0], "state: expected finite"),
    (BIKE, [0, 0, 10, 0, 0], [np.inf, 0.0], "control: expected finite"),
    (POINT, 3.0, [0.0, 0.0], r"expected shape \(\.\.\., 3\)"),
])
def test_bad_input_raises(model, state, control, match):
    with pytest.raises(ValueError, match=match):
        model.step(state, control)


def test_controls_within_tolerance_of_the_box_are_accepted():
    BIKE.step([0, 0, 10, 0, 0], [4.0 + 1e-10, -2.5 - 1e-10])


def test_non_numeric_input_raises_type_error():
    with pytest.raises(TypeError, match="expected an array of numbers"):
        BIKE.step("abc", [0.0, 0.0])


@pytest.mark.parametrize("kwargs, match", [
    (dict(wheelbase=0.0), "wheelbase > 0"),
    (dict(dt=-0.1), "dt > 0"),
    (dict(speed_bounds=(5.0, 1.0)), "speed_bounds: expected lower <= upper"),
    (dict(steer_bounds=(0.3, -0.3)), "steer_bounds: expected lower <= upper"),
])
def test_bicycle_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Bicycle5D(**kwargs)


def test_point_mass_and_joint_config_validation():
    with pytest.raises(ValueError, match="accel_bounds: expected lower <= upper"):
        PointMass3D(accel_bounds=(1.0, -1.0))
    with pytest.raises(ValueError, match="dt: expected > 0"):
        PointMass3D(dt=0.0)
    with pytest.raises(ValueError, match="expected equal dt"):
        CrossingDynamics(Bicycle5D(dt=0.1), Human2D(dt=0.05))


@pytest.mark.parametrize("ego_control, opponent_control, match", [
    ([5.0, 0.0], [0.0, 0.0], "ego_control: expected values inside"),
    ([0.0, 0.0], [0.0, 3.0], "opponent_control: expected values inside"),
    ([0.0, 0.0], [0.0], r"opponent_control: expected shape \(\.\.\., 2\)"),
    ([np.nan, 0.0], [0.0, 0.0], "ego_control: expected finite"),
])
def test_crossing_dynamics_bad_input(ego_control, opponent_control, match):
    dyn = CrossingDynamics(BIKE, Human2D())
    with pytest.raises(ValueError, match=match):
        dyn.step([0, 0, 10, 0, 0, 80, 5], ego_control, opponent_control)
