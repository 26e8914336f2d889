"""Where the paper's equations hold: Jenike's conical mass-flow limit and the permeation regime of Eq. 14."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from plant_model.design import design_hopper
from plant_model.errors import ModelError
from plant_model.hopper import HopperGeometry
from plant_model.mass_flow import MIN_EFFECTIVE_FRICTION_ANGLE_RAD, conical_mass_flow_limit
from plant_model.permeation import flow_regime, separation_ratio, viscous_share

DEG = math.pi / 180.0


def test_jenike_chart_value_phi_e_40_phi_x_22():
    """Jenike's conical chart (Bulletin 123): φ_e = 40°, φ_x = 22° allows about 24.2° from the vertical."""
    theta = float(conical_mass_flow_limit(40.0 * DEG, 22.0 * DEG))
    assert_allclose(math.degrees(theta), 24.2, atol=0.1)


@pytest.mark.parametrize("phi_x_deg", [0.0, 5.0, 22.0, 40.0])
def test_frictionless_bulk_limit_is_45_minus_phi_x(phi_x_deg):
    """At φ_e = 90° the arccos is 90° and arcsin(sin φ_x) = φ_x: θ_max = 45° − φ_x, by hand."""
    theta = float(conical_mass_flow_limit(90.0 * DEG, phi_x_deg * DEG))
    assert_allclose(math.degrees(theta), 45.0 - phi_x_deg, atol=1e-9)


def test_smooth_wall_limit_by_hand():
    """φ_x = 0: θ_max = 90° − ½·arccos[(1 − sin φ_e)/(2 sin φ_e)]; φ_e = 30°: arccos(1/2) = 60°, so 60°."""
    assert_allclose(math.degrees(float(conical_mass_flow_limit(30.0 * DEG, 0.0))), 60.0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    phi_e=st.floats(20.0, 89.0),
    a=st.floats(0.0, 1.0),
    b=st.floats(0.0, 1.0),
)
def test_limit_falls_as_the_wall_gets_rougher(phi_e, a, b):
    """A rougher wall (larger φ_x) never allows a shallower hopper; the limit stays in [0°, 90°]."""
    lo, hi = sorted((a * phi_e, b * phi_e))
    t_lo, t_hi = conical_mass_flow_limit(phi_e * DEG, np.array([lo, hi]) * DEG)
    assert t_hi <= t_lo + 1e-12
    assert 0.0 <= t_hi <= t_lo <= math.pi / 2


def test_wall_rougher_than_the_bulk_gives_no_mass_flow_and_broadcasts():
    theta = conical_mass_flow_limit(np.array([[30.0], [40.0]]) * DEG, np.array([22.0, 35.0, 45.0]) * DEG)
    assert theta.shape == (2, 3)
    assert theta[0, 1] == 0.0 and theta[0, 2] == 0.0 and theta[1, 2] == 0.0
    assert theta[1, 1] > 0.0


def test_effective_angle_outside_the_formula_is_an_error():
    assert_allclose(math.degrees(MIN_EFFECTIVE_FRICTION_ANGLE_RAD), 19.47, atol=0.005)
    with pytest.raises(ModelError, match=r"effective friction angle φ_e in \[19\.47°, 90°\], got 15"):
        conical_mass_flow_limit(15.0 * DEG, 10.0 * DEG)
    with pytest.raises(ModelError, match=r"wall friction angle φ_x >= 0, got -1"):
        conical_mass_flow_limit(40.0 * DEG, -1.0 * DEG)


def test_design_reports_funnel_flow_for_the_rigs_and_mass_flow_below_the_limit(limestone):
    """The rigs' 30° is beyond 23.4° (funnel at rest); 20° is within it, and the funnel warning goes.

    φ_e defaults to Tomas's stationary locus at the critical outlet stress, by hand:
    σ_1 = 2·1.35·1.52992·0.64279·814/0.46749 = 2161.4/0.46749 = 4623 Pa (0.46749 Eq. 6's bracket),
    σ_M = (4623 − 0.64279·814)/1.64279 = 2496 Pa, sin φ_e = 0.64279·3310/2496 = 0.8525, φ_e 58.48°;
    then (1 − 0.8525)/1.7051 = 0.08648, arccos 85.04°; arcsin(0.37461/0.8525) = 26.07°;
    90 − 42.52 − (22 + 26.07)/2 = 23.45°."""
    v = 2.0 * math.pi * 25.0 * 1e-3
    funnel = design_hopper(HopperGeometry(0.6, 0.16, 0.273, 30.0 * DEG), limestone, peak_velocity_m_s=v)
    mass = design_hopper(HopperGeometry(0.6, 0.16, 0.273, 20.0 * DEG), limestone, peak_velocity_m_s=v)
    assert funnel.cone_flow == "funnel" and any("funnel flow" in w for w in funnel.warnings)
    assert mass.cone_flow == "mass" and not any("funnel flow" in w for w in mass.warnings)
    assert funnel.to_dict()["mass_flow"]["cone"] == "funnel"
    assert_allclose(funnel.to_dict()["mass_flow"]["theta_max_cone_deg"], 23.45, atol=0.01)
    assert_allclose(funnel.to_dict()["mass_flow"]["phi_e_deg"], 58.48, atol=0.01)


# -- the permeation regime of Eq. 14 -------------------------------------------------------------


def test_regime_labels_at_the_stated_bounds():
    assert flow_regime([0.03, 0.999, 1.0, 999.0, 1000.0, 1001.0]).tolist() == [
        "laminar",
        "laminar",
        "transitional",
        "transitional",
        "transitional",
        "turbulent",
    ]


def test_reference_powder_permeates_laminar_with_a_darcy_t76(rig_a_160_design, limestone):
    """Re ≈ 0.03 at gap and outlet; in the Darcy limit t76 = 1/a1 with a1 = 18·K·η·(1 − ε)/(d²·ε·ρ_b).

    a1 from Eq. 9 with only the viscous term of Eq. 13, K = 1 + 0.692·(x + x²/2): an independent
    closed form, which Eq. 14's full solution must approach where the viscous term dominates.
    """
    d = rig_a_160_design
    eps, dst, rho_b, eta = (
        limestone.porosity,
        limestone.permeation_size_m,
        limestone.bulk_density_kg_m3,
        1.8e-5,
    )
    x = float(separation_ratio(eps))
    a1 = 18.0 * (1.0 + 0.692 * (x + 0.5 * x * x)) * eta * (1.0 - eps) / (dst**2 * eps * rho_b)
    for neck in (d.gap, d.outlet):
        assert 0.02 < neck.reynolds < 0.05
        assert neck.regime_dict()["regime"] == "laminar"
        assert neck.viscous_share > 0.98
        # The remaining ~1 % of Eu_B is the non-viscous terms: t76 a little below 1/a1.
        assert_allclose(neck.t76_s, 1.0 / a1, rtol=0.02)
        assert neck.t76_s < 0.01  # against the paper's "tenths of a second to seconds"


def test_viscous_share_falls_with_re():
    x = separation_ratio(0.722)
    shares = viscous_share(np.array([0.01, 1.0, 100.0, 1e4]), x)
    assert np.all(np.diff(shares) < 0.0) and shares[0] > 0.99 and shares[-1] < 0.1
