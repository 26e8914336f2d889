"""Eqs. 16-26 (incipient flow, discharge times) and Eq. 7 integrated numerically, plant_model.discharge."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from plant_model.bridge import CONE, WEDGE, G
from plant_model.discharge import (
    discharge_time,
    height_at_time,
    incipient_time,
    integrate_incipient_flow,
    residence_time,
    steady_discharge_velocity,
    time_to_height,
    velocity_at_height,
    velocity_at_time,
)

finite = dict(allow_nan=False, allow_infinity=False)
v_sts = st.floats(1e-4, 1.0, **finite)
t76s = st.floats(1e-4, 1.0, **finite)

#: Largest shortfall of Eq. 23 below Eq. 24 for V/(A·v_st·t76) > 2, in units of t76 (derived below).
EQ24_BOUND = math.log(2.0) - math.log(1.0 + math.sqrt(1.0 - math.exp(-4.0)))


def test_eq16_eq17_velocity_at_t76_is_tanh1():
    """Eqs. 16-17: v(t76) = tanh(1)·v_st ≈ 0.7616·v_st (the name t76)."""
    assert_allclose(velocity_at_time(2e-3, 0.01, 2e-3), math.tanh(1.0) * 0.01, rtol=1e-14)
    assert_allclose(math.tanh(1.0), 0.7616, atol=5e-5)


def test_eq18_velocity_at_3_t76_is_0995():
    """Eq. 18: v(3·t76) = tanh(3)·v_st = 0.995·v_st."""
    assert_allclose(velocity_at_time(3.0, 0.02, 1.0), 0.995 * 0.02, rtol=5e-4)
    assert_allclose(velocity_at_time(3.0, 0.02, 1.0), math.tanh(3.0) * 0.02, rtol=1e-14)


def test_eq17_incipient_time_by_hand_and_nan_when_bridging():
    """Eq. 17: t76 = v_st / [g(1 − b_min/b)]; NaN where b <= b_min (the bridge holds)."""
    t76 = incipient_time([0.01, 0.0, 0.0], [0.273, 0.05, 0.04], [0.0908, 0.05, 0.0454])
    assert_allclose(t76[0], 0.01 / (G * (1.0 - 0.0908 / 0.273)), rtol=1e-14)
    assert np.isnan(t76[1:]).all()


@settings(max_examples=100, deadline=None)
@given(t_rel=st.floats(0.0, 50.0, **finite), v_st=v_sts, t76=t76s)
def test_eq20_eq21_height_and_time_are_inverse(t_rel, v_st, t76):
    """Eq. 21 is the exact inverse of Eq. 20: time_to_height(h(t)) = t (1e-9 relative to t + t76)."""
    t = t_rel * t76
    h = height_at_time(t, v_st, t76)
    assert float(h) >= 0.0
    assert_allclose(time_to_height(h, v_st, t76), t, rtol=1e-9, atol=1e-9 * t76)


@settings(max_examples=100, deadline=None)
@given(h_rel=st.floats(1e-6, 100.0, **finite), v_st=v_sts, t76=t76s)
def test_eq21_eq20_time_and_height_are_inverse(h_rel, v_st, t76):
    """Eq. 20 inverts Eq. 21: h(time_to_height(h)) = h (1e-9 relative)."""
    h = h_rel * v_st * t76
    assert_allclose(height_at_time(time_to_height(h, v_st, t76), v_st, t76), h, rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(t_rel=st.floats(0.0, 20.0, **finite), v_st=v_sts, t76=t76s)
def test_eq22_velocity_at_height_matches_velocity_at_time(t_rel, v_st, t76):
    """Eq. 22 ∘ Eq. 20 = Eq. 16: v(h(t)) = v_st·tanh(t/t76) (1e-9 of v_st)."""
    t = t_rel * t76
    h = height_at_time(t, v_st, t76)
    assert_allclose(
        velocity_at_height(h, v_st, t76), velocity_at_time(t, v_st, t76), rtol=1e-9, atol=1e-9 * v_st
    )


def test_eq20_height_by_hand_and_slope_is_velocity():
    """Eq. 20: h(t) = v_st·t76·ln cosh(t/t76); dh/dt = v(t) (central difference, 1e-6)."""
    v_st, t76 = 0.01, 1.5e-3
    t = np.array([0.1, 1.0, 3.0, 10.0]) * t76
    assert_allclose(height_at_time(t, v_st, t76), v_st * t76 * np.log(np.cosh(t / t76)), rtol=1e-12)
    dt = 1e-6 * t76
    slope = (height_at_time(t + dt, v_st, t76) - height_at_time(t - dt, v_st, t76)) / (2 * dt)
    assert_allclose(slope, velocity_at_time(t, v_st, t76), rtol=1e-6)
    # far into steady flow (t = 1e6 t76) ln cosh must not overflow: h → v_st·(t − t76·ln 2)
    assert_allclose(height_at_time(1e6 * t76, v_st, t76), v_st * t76 * (1e6 - math.log(2.0)), rtol=1e-12)


def test_eq24_bound_derivation():
    """Eq. 24 vs Eq. 23, the bound derived here.

    With s = V/(A v_st t76): t23 − t24 = t76·[ln(1 + sqrt(1 − e^(−2s))) − ln 2] <= 0, and its size
    falls monotonically in s, so for s > 2 it stays below t76·(ln 2 − ln(1 + sqrt(1 − e^(−4)))),
    which is about 0.0046·t76.
    """
    assert_allclose(EQ24_BOUND, 0.00461, atol=1e-5)
    s = np.linspace(2.0, 50.0, 2000)
    gap = math.log(2.0) - np.log1p(np.sqrt(1.0 - np.exp(-2.0 * s)))
    assert np.all(np.diff(gap) <= 0.0)
    assert_allclose(gap[0], EQ24_BOUND, rtol=1e-12)


@settings(max_examples=150, deadline=None)
@given(s=st.floats(2.0, 1e4, **finite), area=st.floats(1e-3, 2.0, **finite), v_st=v_sts, t76=t76s)
def test_eq24_within_stated_bound_of_eq23(s, area, v_st, t76):
    """Eq. 24 ≈ Eq. 23 for V/(A v t76) > 2: 0 <= t24 − t23 <= t76·(ln 2 − ln(1 + sqrt(1 − e^−4)))."""
    volume = s * area * v_st * t76
    exact = float(discharge_time(volume, area, v_st, t76))
    approx = float(discharge_time(volume, area, v_st, t76, approximate=True))
    tol = 1e-12 * exact
    assert -tol <= approx - exact <= t76 * EQ24_BOUND + tol
    assert_allclose(approx, volume / (area * v_st) + t76 * math.log(2.0), rtol=1e-12)


def test_eq23_by_hand_and_bound_is_sharp_at_s_2():
    """Eq. 23 written out; at s = 2 the gap to Eq. 24 equals the bound (1e-9 of t76)."""
    area, v_st, t76 = 0.05853, 0.0101, 1.5e-3
    volume = 2.0 * area * v_st * t76
    mean = volume / (area * v_st)
    by_hand = mean + t76 * math.log(1.0 + math.sqrt(1.0 - math.exp(-2.0 * mean / t76)))
    exact = discharge_time(volume, area, v_st, t76)
    assert_allclose(exact, by_hand, rtol=1e-12)
    approx = discharge_time(volume, area, v_st, t76, approximate=True)
    assert_allclose(approx - exact, t76 * EQ24_BOUND, atol=1e-9 * t76)


def test_eq25_eq26_residence_time():
    """Eq. 25: t̄_V = V/(A_d v_st); Eq. 26: t_V ≈ t̄_V + t76·ln 2 (= Eq. 24)."""
    assert_allclose(residence_time(2.5, 0.05853, 0.0101), 2.5 / (0.05853 * 0.0101), rtol=1e-14)
    t_bar = residence_time([1.0, 2.0], 0.5, [0.01, 0.02])
    assert_allclose(t_bar, [200.0, 200.0], rtol=1e-14)
    assert_allclose(
        discharge_time(2.5, 0.05853, 0.0101, 1.5e-3, approximate=True),
        residence_time(2.5, 0.05853, 0.0101) + 1.5e-3 * math.log(2.0),
        rtol=1e-14,
    )


# --- Eq. 7 integrated numerically ---------------------------------------------------------------

OUTLET = dict(width_m=0.273, b_min_m=0.0908, shape=CONE)
GAP = dict(width_m=0.160, b_min_m=0.0454, shape=WEDGE)


@pytest.mark.parametrize("neck", [OUTLET, GAP], ids=["outlet", "gap"])
def test_eq7_full_re_dependence_converges_to_eq14(limestone_kwargs, neck):
    """Eq. 7 from rest with the full Re dependence reaches v_st of Eq. 14 within 1e-5 after 20·t76."""
    b, b_min, m = neck["width_m"], neck["b_min_m"], neck["shape"]
    v_st = float(steady_discharge_velocity(b, b_min, shape=m, **limestone_kwargs))
    t76 = float(incipient_time(v_st, b, b_min))
    t = np.linspace(0.0, 30.0 * t76, 301)
    run = integrate_incipient_flow(t, b, b_min, shape=m, **limestone_kwargs)
    assert run.success, run.message
    assert np.all(np.diff(run.velocity_m_s) >= -1e-12 * v_st)  # accelerates monotonically from rest
    late = run.velocity_m_s[t >= 20.0 * t76]
    assert_allclose(late, v_st, rtol=1e-5)


@pytest.mark.parametrize("neck", [OUTLET, GAP], ids=["outlet", "gap"])
def test_eq7_frozen_drag_is_tanh_law_eq16(limestone_kwargs, neck):
    """Eq. 7 with the bracket frozen at steady state (assumption of Eqs. 16-26) = v_st·tanh(t/t76), 1e-8."""
    b, b_min, m = neck["width_m"], neck["b_min_m"], neck["shape"]
    v_st = float(steady_discharge_velocity(b, b_min, shape=m, **limestone_kwargs))
    t76 = float(incipient_time(v_st, b, b_min))
    t = np.linspace(0.0, 10.0 * t76, 201)
    run = integrate_incipient_flow(t, b, b_min, shape=m, frozen_drag=True, **limestone_kwargs)
    assert run.success, run.message
    assert_allclose(run.velocity_m_s, velocity_at_time(t, v_st, t76), rtol=1e-8, atol=1e-8 * v_st)
    assert_allclose(run.velocity_m_s[1:], velocity_at_time(t[1:], v_st, t76), rtol=1e-8)


def test_eq7_bridge_holds_stays_at_rest(limestone_kwargs):
    """Eq. 7 with b <= b_min: the bridge holds, v = 0 throughout."""
    run = integrate_incipient_flow(np.linspace(0, 1, 5), 0.04, 0.0454, shape=WEDGE, **limestone_kwargs)
    assert run.success
    assert np.all(run.velocity_m_s == 0.0)
