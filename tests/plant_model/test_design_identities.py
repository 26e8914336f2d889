"""What no powder parameter moves, and Jenike at the acting stresses (issue 21, items 2-4 and 6).

Oracles: the t76 identity and the ratio floor are consequences of Eqs. 14, 17, 27-34 that hold
for any drag law (checked over powders that span laminar to inertial permeation); φ_e is checked
against a Mohr circle constructed numerically; Jenike's b_min and the vibration-curve shapes
against hand calculations.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from plant_model.bridge import G
from plant_model.design import design_hopper, effective_friction, ratio_floor
from plant_model.hopper import HopperGeometry
from plant_model.materials import REFERENCE_LIMESTONE
from plant_model.vibration import VibrationCurve, peak_velocity

DEG = math.pi / 180.0
V_PEAK = 2.0 * math.pi * 25.0 * 1e-3
RIG_A_160 = HopperGeometry(0.6, 0.16, 0.273, 30.0 * DEG)

#: Powders from Stokes-like to inertial permeation: d_eff 10 µm to 5 mm (Re about 0.003 to 300).
POWDERS = [
    dataclasses.replace(REFERENCE_LIMESTONE, permeation_size_m=d, porosity=eps)
    for d, eps in ((10e-6, 0.722), (33e-6, 0.722), (300e-6, 0.6), (5e-3, 0.85))
]


@pytest.mark.parametrize("powder", POWDERS, ids=lambda p: f"d{p.permeation_size_m * 1e6:g}um")
@pytest.mark.parametrize("gap_mm", [90.0, 160.0, 170.0])
def test_t76_times_t_idle_is_free_of_the_drag_law(powder, gap_mm):
    """t76·t_idle = Ψ_max·V/(A_outlet·g·(1 − b_min/b)) (Eq. 17 × Eq. 34: v_st cancels).

    The right side is built here from the geometry (A = π/4·b², the frustum of §6.1) without any
    velocity. Tolerance 1e-12 relative: each side is about ten correctly rounded operations
    (ε = 1.1e-16 each, v_st cancels exactly in exact arithmetic), so |error| < 2e-15; a t76 from
    anything but Eq. 17 (a fitted or integrated time, a drag-dependent factor) misses by far more.
    """
    hopper = dataclasses.replace(RIG_A_160, gap_width_m=gap_mm * 1e-3)
    d = design_hopper(hopper, powder, peak_velocity_m_s=V_PEAK)
    b, b_min = hopper.outlet_width_m, d.outlet.b_min_m
    area = math.pi / 4.0 * b * b
    r_big, r_small = hopper.diameter_m / 2.0, b / 2.0
    height = (r_big - r_small) / math.tan(hopper.half_angle_rad)
    volume = math.pi * height / 3.0 * (r_big**2 + r_big * r_small + r_small**2)
    expected = d.psi_max * volume / (area * G * (1.0 - b_min / b))
    assert_allclose(d.outlet.t76_s * d.eqs_33_34_t_idle_s, expected, rtol=1e-12)
    assert_allclose(d.t76_t_idle_s2, expected, rtol=1e-12)


def test_t76_identity_on_rig_a_is_2_09_s2_per_m3():
    """Rig A by hand: 0.8/(0.058535·9.81·(1 − 90.77/273)) = 2.088 s²/m³; so t76 >= 0.1 s with
    t_idle >= 40 s needs V >= 0.1·40/2.088 = 1.92 m³, against the frustum's 0.0444 m³."""
    d = design_hopper(RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=V_PEAK)
    per_volume = d.t76_t_idle_s2 / d.hopper_volume_m3
    assert_allclose(per_volume, 2.088, atol=0.002)
    assert_allclose(0.1 * 40.0 / per_volume, 1.92, atol=0.01)


@settings(max_examples=60, deadline=None)
@given(
    d_eff=st.floats(5e-6, 3e-3),
    eps=st.floats(0.3, 0.95),
    rho=st.floats(300.0, 2000.0),
    v_peak=st.floats(0.08, 0.3),
    gap=st.floats(0.1365, 0.29),
)
def test_ratio_floor_holds_for_any_powder(d_eff, eps, rho, v_peak, gap):
    """ṁ_I/ṁ_II >= A_gap/A_outlet wherever design gives the floor (b_gap >= b_outlet/2), and then
    t_op <= t_idle/(floor − 1): an invariant of Eq. 14, true for every drag law and density."""
    powder = dataclasses.replace(
        REFERENCE_LIMESTONE, permeation_size_m=d_eff, porosity=eps, bulk_density_kg_m3=rho
    )
    hopper = dataclasses.replace(RIG_A_160, gap_width_m=gap)
    d = design_hopper(hopper, powder, peak_velocity_m_s=v_peak)
    if d.ratio_floor is None:
        assert gap < hopper.outlet_width_m / 2 or d.gap.bridges or d.outlet.bridges
        return
    assert d.mass_flow_ratio >= d.ratio_floor * (1.0 - 1e-12)
    if d.eqs_33_34_t_op_s is not None and d.ratio_floor > 1.0:
        assert d.eqs_33_34_t_op_s <= d.t_op_ceiling_s * (1.0 + 1e-12)


def test_ratio_floor_numbers_and_where_it_stops():
    """Rig A by hand: A_gap(160 mm) = π(0.6·0.16 − 0.16²) = 0.22117 m², A_outlet = π/4·0.273² =
    0.058535 m²: 3.778; 170 mm: 0.22970/0.058535 = 3.924. Below b_outlet/2 = 136.5 mm the gap may be
    slower than the outlet and the floor is not given: at 90 mm the model's ratio, 1.83, is below
    A_gap/A_outlet = 2.46, so claiming the floor there would be false."""
    for gap, floor in ((0.16, 3.778), (0.17, 3.924)):
        d = design_hopper(
            dataclasses.replace(RIG_A_160, gap_width_m=gap), REFERENCE_LIMESTONE, peak_velocity_m_s=V_PEAK
        )
        assert_allclose(d.ratio_floor, floor, atol=0.001)
        assert_allclose(d.t_op_ceiling_s, d.eqs_33_34_t_idle_s / (floor - 1.0), rtol=1e-3)
    d90 = design_hopper(
        dataclasses.replace(RIG_A_160, gap_width_m=0.09), REFERENCE_LIMESTONE, peak_velocity_m_s=V_PEAK
    )
    assert d90.ratio_floor is None and d90.to_dict()["ratio_floor"] is None
    assert d90.mass_flow_ratio < d90.gap.area_m2 / d90.outlet.area_m2
    assert (
        ratio_floor(
            gap_width_m=0.2,
            outlet_width_m=0.273,
            gap_b_min_m=0.05,
            outlet_b_min_m=0.05,
            gap_area_m2=1.0,
            outlet_area_m2=1.0,
        )
        is None
    )  # the gap's drive below the outlet's (b_min,gap/b_gap > b_min,outlet/b_outlet)


def test_phi_e_is_the_effective_locus_tangent_to_the_steady_circle():
    """An independent construction: the steady-state Mohr circle with major stress σ_1 that touches
    τ = tan φ_st·(σ + σ0) has centre p with p + sin φ_st·(p + σ0) = σ_1 (found by root finding), and
    φ_e = arcsin(radius/p). σ_1 = 2·1.35·1.52992·0.64279·814/0.46749 = 4623 Pa at the critical outlet."""
    p = REFERENCE_LIMESTONE
    sin_st = math.sin(p.stationary_friction_angle_rad)
    phi_e, source, sigma_1 = effective_friction(p)
    assert source == "yield_locus"
    assert_allclose(sigma_1, 4623.2, atol=0.5)
    centre = brentq(lambda c: c + sin_st * (c + p.tensile_strength_pa) - sigma_1, 1.0, sigma_1)
    radius = sin_st * (centre + p.tensile_strength_pa)
    assert_allclose(phi_e, math.asin(radius / centre), rtol=1e-9)
    assert_allclose(math.degrees(phi_e), 58.48, atol=0.01)
    cohesionless = dataclasses.replace(p, tensile_strength_pa=0.0)
    assert effective_friction(cohesionless)[0] == p.stationary_friction_angle_rad
    given_40 = dataclasses.replace(p, effective_friction_angle_rad=40.0 * DEG)
    assert effective_friction(given_40)[:2] == (40.0 * DEG, "given")


def test_jenike_b_min_beside_eq6():
    """Jenike's cone: H(30°) = 2 + 30/60 = 2.5, σ_c = 4623.2/1.35 = 3424.6 Pa, b = 2.5·3424.6/(751·9.81)
    = 1.1621 m, against Eq. 6's 2·sin 104°·3424.6/(751·9.81) = 0.9021 m (the shape factor 1.9406)."""
    d = design_hopper(RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=V_PEAK)
    j = d.to_dict()["jenike"]
    assert_allclose(j["jenike_h_cone"], 2.5, rtol=1e-12)
    assert_allclose(j["eq6_shape_factor_cone"], 2.0 * math.sin(104.0 * DEG), rtol=1e-12)
    assert_allclose(j["jenike_b_min_cone_m"], 1.1621, atol=2e-4)
    assert_allclose(j["eq6_b_min_cone_m"], d.b_min_rest_cone_m, rtol=1e-12)
    assert (
        j["plane_flow_mass_flow"] == "not checked" and d.to_dict()["mass_flow"]["plane_flow"] == "not checked"
    )


def test_vibration_shapes_through_the_calibration_point_spread_67_to_105_mm():
    """At v_peak 0.10 m/s, three curves through (0, 451.4 mm) and (0.1571 m/s, 45.38 mm), by hand:
    f_cal = 45.38/451.4 = 0.10054; exponential to 0: exp(−0.10/0.1571·ln(1/0.10054)) = 0.2317,
    104.6 mm; hyperbola 1/(1 + 0.6366·8.946) = 0.1494, 67.4 mm; the default 0.06 + 0.94·e^−2 = 0.1872,
    84.5 mm. So the 90 mm gap flows or bridges depending on the shape."""
    d = design_hopper(RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=0.10)
    x = d.to_dict()["vibration_extrapolation"]
    assert x["extrapolated"] is True
    assert_allclose(np.array(x["gap_b_min_spread_m"]) * 1e3, [67.4, 104.6], atol=0.15)
    assert_allclose(x["gap_b_min_by_shape_m"]["scenario_curve"] * 1e3, 84.5, atol=0.1)
    lo, hi = x["gap_b_min_spread_m"]
    assert any("extrapolated" in w and f"{lo * 1e3:.1f}-{hi * 1e3:.1f} mm" in w for w in d.warnings)
    at_point = design_hopper(RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=V_PEAK)
    assert at_point.vibration_extrapolation.extrapolated is False
    assert not any("extrapolated" in w for w in at_point.warnings)
    spread = at_point.vibration_extrapolation.spread_m
    assert_allclose(spread[0], spread[1], rtol=1e-12)  # every shape passes through the point


def test_a_table_is_extrapolated_only_outside_its_points():
    curve = VibrationCurve(table_peak_velocity_m_s=(0.05, 0.2), table_wedge_b_min_m=(0.2, 0.05))
    assert curve.extrapolation(0.1, b_min_rest_wedge_m=0.45).extrapolated is False
    outside = curve.extrapolation(0.3, b_min_rest_wedge_m=0.45)
    assert outside.extrapolated is True and outside.spread_m is None


def test_frequency_and_amplitude_act_only_through_v_peak():
    """25 Hz × 1 mm (2.52 g) and 50 Hz × 0.5 mm (5.03 g) have one v_peak and so one design."""
    a = design_hopper(RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=float(peak_velocity(25.0, 1e-3)))
    b = design_hopper(RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=float(peak_velocity(50.0, 0.5e-3)))
    assert (2 * math.pi * 50) ** 2 * 0.5e-3 / G > 1.9 * (2 * math.pi * 25) ** 2 * 1e-3 / G
    assert a.to_dict() == b.to_dict()


def _eq14_by_hand(width_m, b_min_m, m, d_m, *, rho_b=751.0, eps=0.722, rho_f=1.2, eta=1.8e-5, theta=30 * DEG):
    """Eq. 14 with Eqs. 9, 10, 12, 13 written out from the paper and solved by bisection (brentq)."""
    x = (1 - eps) ** (1 / 3) / (0.95 - (1 - eps) ** (1 / 3))

    def residual(v):
        re = v / eps * d_m * rho_f / eta
        eu = (
            24 / re * (1 + 0.692 * (x + x * x / 2))
            + 4 / math.sqrt(re) * (1 + 0.12 * x**1.5)
            + 0.4
            + 0.891 * x * re**-0.1
        )
        dp = 0.75 * eu * rho_f / d_m * (1 - eps) / eps**2 * v * v
        return G * (1 - b_min_m / width_m) - (2 * (m + 1) * math.tan(theta) / width_m * v * v + dp / rho_b)

    return brentq(residual, 1e-15, 10.0, xtol=1e-20, rtol=1e-13)


def test_primary_particle_sizes_give_0_014_to_0_085_mm_s_at_the_outlet():
    """docs/model.md §6.6: d50 = 1.2-3 µm as d_ST gives rig A's outlet 0.0136-0.0847 mm/s (an earlier
    0.06-0.23 mm/s was wrong). Oracle: Eq. 14 solved here from the paper's equations."""
    for d_m, expected_mm_s in ((1.2e-6, 0.01356), (3e-6, 0.08474)):
        powder = dataclasses.replace(REFERENCE_LIMESTONE, permeation_size_m=d_m)
        d = design_hopper(RIG_A_160, powder, peak_velocity_m_s=V_PEAK)
        by_hand = _eq14_by_hand(0.273, d.outlet.b_min_m, 1, d_m)
        assert_allclose(d.outlet.velocity_m_s, by_hand, rtol=1e-9)
        assert_allclose(by_hand * 1e3, expected_mm_s, rtol=1e-3)


def test_phi_e_is_90_degrees_at_a_flow_factor_of_one():
    """ff = 1, by hand: σ_1/σ0 = 2 sin φ_st/(1 − sin φ_st), σ_M/σ0 = sin φ_st/(1 − sin φ_st), so
    sin φ_e = sin φ_st·(σ_M + σ0)/σ_M = 1 exactly; the limit is then 90° − 45° − φ_W = 23°, not an error."""
    p = dataclasses.replace(REFERENCE_LIMESTONE, flow_factor=1.0)
    phi_e, _, _ = effective_friction(p)
    assert_allclose(phi_e, math.pi / 2, atol=1e-7)
    d = design_hopper(RIG_A_160, p, peak_velocity_m_s=V_PEAK)
    assert_allclose(d.to_dict()["mass_flow"]["theta_max_cone_deg"], 45.0 - 22.0, atol=1e-5)
