"""Eqs. 8-13 (Kaskas drag, Molerus bed resistance, air permeation), plant_model.permeation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from tolerances import assert_close, near_pole

from plant_model.errors import ModelError
from plant_model.permeation import (
    bed_euler_number,
    drag_coefficient,
    pressure_gradient,
    reynolds_number,
    separation_ratio,
)

#: 1 − ε may not reach 0.95³ (Eq. 12).
EPS_MIN = 1.0 - 0.95**3


def test_eq8_drag_coefficient_known_values():
    """Eq. 8: c_D = 24/Re + 4/√Re + 0.4 at Re = 1, 4, 100, 1e4 (hand values), 1e-12 relative."""
    re = np.array([1.0, 4.0, 100.0, 1e4])
    expected = [28.4, 6.0 + 2.0 + 0.4, 0.24 + 0.4 + 0.4, 0.0024 + 0.04 + 0.4]
    assert_allclose(drag_coefficient(re), expected, rtol=1e-12)


def test_eq8_drag_coefficient_stokes_and_newton_limits():
    """Eq. 8: c_D·Re → 24 as Re → 0 (Stokes), c_D → 0.4 at Re = 2e5 (within 2.5 %)."""
    assert_allclose(drag_coefficient(1e-10) * 1e-10, 24.0, rtol=1e-4)
    assert_allclose(drag_coefficient(2e5), 0.4, rtol=2.5e-2)


@pytest.mark.parametrize("re", [1e-3, 0.03, 1.0, 50.0, 1e4])
def test_eq13_bed_euler_tends_to_drag_coefficient_as_x_to_0(re):
    """Eq. 13 → Eq. 8 as ε → 1 (x → 0): Eu_B(Re, x) → c_D(Re), and exactly at x = 0 (1e-12)."""
    assert_allclose(bed_euler_number(re, 0.0), drag_coefficient(re), rtol=1e-12)
    eps = np.array([0.999, 0.99999, 1.0 - 1e-9])
    x = separation_ratio(eps)
    assert np.all(np.diff(x) < 0.0)
    gap = np.abs(bed_euler_number(re, x) / drag_coefficient(re) - 1.0)
    assert np.all(np.diff(gap) < 0.0)
    assert gap[-1] < 1e-2
    assert_allclose(separation_ratio(1.0), 0.0, atol=1e-15)


def test_eq13_known_value_by_hand():
    """Eq. 13 at Re = 0.5, x = 2 by hand.

    24/Re·{1+0.692·(2+2)} + 4/√Re·{1+0.12·2^1.5} + 0.4 + 0.891·2·Re^-0.1.
    """
    re, x = 0.5, 2.0
    expected = (
        48.0 * (1.0 + 0.692 * 4.0)
        + 4.0 / math.sqrt(0.5) * (1.0 + 0.12 * 2.0**1.5)
        + 0.4
        + 0.891 * 2.0 * 0.5**-0.1
    )
    assert_allclose(bed_euler_number(re, x), expected, rtol=1e-12)


def test_eq10_reynolds_number():
    """Eq. 10: Re = (u_r/ε)·d_ST·ρ_f/η; reference limestone at 10 mm/s gives Re ≈ 0.0305."""
    re = reynolds_number(
        0.01, porosity=0.722, permeation_size_m=33e-6, fluid_density_kg_m3=1.2, viscosity_pa_s=1.8e-5
    )
    assert_allclose(re, 0.01 / 0.722 * 33e-6 * 1.2 / 1.8e-5, rtol=1e-12)
    assert_allclose(re, 0.0305, rtol=2e-3)


@settings(max_examples=100, deadline=None)
@given(eps=st.floats(EPS_MIN + 1e-6, 1.0))
def test_eq12_separation_ratio_by_hand(eps):
    """Eqs. 11-12: x = (1−ε)^(1/3) / (0.95 − (1−ε)^(1/3)), to round-off times the condition number.

    Near the pole (1 − ε → 0.95³) x = s/(0.95 − s) amplifies the relative error of s = (1−ε)^(1/3)
    (a few ULP: cbrt in the code, pow here) by κ = d ln x / d ln s = 0.95/(0.95 − s), up to 2.6e6
    at the edge drawn here; a fixed 1e-12 fails there on another CPU (3e-10 seen on AVX2).
    """
    s = (1.0 - eps) ** (1.0 / 3.0)
    assert_close(separation_ratio(eps), s / (0.95 - s), near_pole(0.95 / (0.95 - s)))


def test_eq12_separation_ratio_reference_limestone():
    """Eq. 12 at ε = 0.722: (0.278)^(1/3) = 0.65265..., x = 2.1949."""
    assert_allclose(separation_ratio(0.722), 2.1949, atol=5e-5)


@pytest.mark.parametrize("eps", [EPS_MIN, 0.1, 0.0, -0.5, 1.0 + 1e-9, 1.5])
def test_eq12_porosity_outside_range_raises(eps):
    """Eq. 12: (1−ε) must be < 0.95³ = 0.857375 and >= 0; outside, ModelError."""
    with pytest.raises(ModelError, match="porosity must be in"):
        separation_ratio(eps)
    with pytest.raises(ModelError, match="porosity must be in"):
        pressure_gradient(0.01, porosity=eps, permeation_size_m=33e-6)


def test_eq12_array_with_one_bad_porosity_raises():
    """Eq. 12 vectorized: one out-of-range porosity in an array raises."""
    with pytest.raises(ModelError):
        separation_ratio(np.array([0.5, 0.722, 0.1]))


def test_eq9_pressure_gradient_zero_at_rest():
    """Eq. 9: dp/dh_B = 0 at u_r = v = 0 (no NaN from 24/Re), also inside an array."""
    grad = pressure_gradient(np.array([0.0, 0.01]), porosity=0.722, permeation_size_m=33e-6)
    assert grad[0] == 0.0
    assert np.isfinite(grad).all() and grad[1] > 0.0


@settings(max_examples=100, deadline=None)
@given(
    v=st.floats(1e-7, 1.0),
    eps=st.floats(0.15, 0.99),
    d=st.floats(1e-6, 5e-4),
    rho_f=st.floats(0.5, 2.0),
    eta=st.floats(1e-5, 3e-5),
)
def test_eq9_pressure_gradient_by_hand(v, eps, d, rho_f, eta):
    """Eq. 9 with Eqs. 10, 12, 13 written out: (3/4)·Eu_B·(ρ_f/d)·((1−ε)/ε²)·v², to round-off.

    Some 20 operations, a few of them pow (64 ULP), times the condition number of Eq. 12's
    x = s/(0.95 − s) in s, 0.95/(0.95 − s): up to 350 at ε = 0.15 (5e-12 relative).
    """
    re = v / eps * d * rho_f / eta
    s = (1.0 - eps) ** (1.0 / 3.0)
    x = s / (0.95 - s)
    eu = (
        24.0 / re * (1.0 + 0.692 * (x + x * x / 2.0))
        + 4.0 / math.sqrt(re) * (1.0 + 0.12 * x**1.5)
        + 0.4
        + 0.891 * x * re**-0.1
    )
    expected = 0.75 * eu * rho_f / d * (1.0 - eps) / eps**2 * v * v
    got = pressure_gradient(
        v, porosity=eps, permeation_size_m=d, fluid_density_kg_m3=rho_f, viscosity_pa_s=eta
    )
    assert_close(got, expected, near_pole(0.95 / (0.95 - s), ulps=64))
