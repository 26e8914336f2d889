"""``[truth]``: the simulated plant runs on overrides the design, the controller and tuning never see.

Oracles: Eqs. 32-34 in closed form (a nominal timer on a larger true volume fills it
to Ψ_max·V/V_true), the identity of a truth equal to the nominal file, and the
loader's one-line errors under the truth's own section names.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pulsectl.errors import ScenarioError
from pulsectl.scenario.adapters import (
    design_scenario,
    make_controller,
    plant_config,
    plant_inputs,
    plant_scenario,
    true_design,
)
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.simulation.run import simulate

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"


def variant(**overrides):
    base = load_scenario(RIG_A_160)
    return parse_scenario(apply_overrides(base.raw, overrides), source="rig_a_gap160 truth")


def test_a_truth_equal_to_the_nominal_values_gives_the_identical_run():
    nominal = variant()
    same = variant(
        **{
            "truth.hopper.gap_width": nominal.raw["hopper"]["gap_width"],
            "truth.powder.permeation_size": nominal.raw["powder"]["permeation_size"],
            "truth.drive.amplitude": nominal.raw["drive"]["amplitude"],
        }
    )
    assert same.truth is not None
    a, b = simulate(nominal, until_s=1200.0), simulate(same, until_s=1200.0)
    assert a.trace.keys() == b.trace.keys()
    for column in a.trace:
        np.testing.assert_array_equal(a.trace[column], b.trace[column], err_msg=column)
    assert a.events == b.events
    common = set(a.summary) - {"truth", "source"}
    assert {k: a.summary[k] for k in common} == {k: b.summary[k] for k in common}
    # The run is exactly at the truth's ideal: Eqs. 33-34 fill to Ψ_max and the outlet runs at ṁ_II.
    assert a.summary["truth"] is None
    assert_allclose(b.summary["truth"]["max_psi_margin"], 0.0, atol=1e-9)
    assert b.summary["truth"]["design"] == a.summary["design"]


def test_a_larger_true_volume_lowers_max_psi_under_the_nominal_timer_as_eqs_32_34_predict():
    nominal = variant()
    v_nominal = nominal.hopper.hopper_volume_m3
    v_true = 1.5 * v_nominal
    s = variant(**{"truth.hopper.volume_below_gap": f"{v_true!r} m^3"})
    r = simulate(s, until_s=3600.0)
    # Independent calculation: the timer runs t_op of Eq. 33 for the nominal volume; the flows do
    # not depend on the volume, so the true volume gains (ṁ_I − ṁ_II)·t_op of mass, spread over V_true.
    d = design_scenario(nominal)
    m1, m2, rho = d.gap.mass_flow_kg_s, d.outlet.mass_flow_kg_s, nominal.powder.bulk_density_kg_m3
    t_op = 0.8 * rho * v_nominal / (m1 - m2)
    expected_peak = (m1 - m2) * t_op / (rho * v_true)
    assert_allclose(expected_peak, 0.8 / 1.5, rtol=1e-12)  # = Ψ_max·V/V_true
    assert_allclose(r.summary["max_psi"], expected_peak, rtol=1e-9)
    assert_allclose(r.summary["cycle_peak_psi"][:-1], expected_peak, rtol=1e-9)
    # The controller kept the nominal timer; the truth's own design would have run longer.
    assert_allclose(r.summary["t_op_s"], t_op, rtol=1e-9)
    truth = r.summary["truth"]
    assert_allclose(truth["design"]["t_op_s"], 1.5 * t_op, rtol=1e-9)
    assert_allclose(truth["max_psi_margin"], 0.8 - expected_peak, rtol=1e-9)
    # The outlet limits both: the idle of Eq. 34 drains the smaller charge, throughput stays ṁ_II.
    assert_allclose(truth["design"]["outlet_mass_flow_kg_s"], m2, rtol=1e-12)
    assert_allclose(truth["throughput_ratio"], r.summary["mean_throughput_kg_s"] / m2, rtol=1e-12)


def test_design_controller_and_tuning_use_the_nominal_values_the_plant_the_truth():
    nominal = variant()
    s = variant(**{"truth.powder.permeation_size": "45 um", "truth.drive.amplitude": "0.9 mm"})
    assert s.powder == nominal.powder and s.drive == nominal.drive
    assert s.truth.powder.permeation_size_m == pytest.approx(45e-6)
    assert s.truth.drive.amplitude_m == pytest.approx(0.9e-3)
    assert design_scenario(s) == design_scenario(nominal)
    assert plant_inputs(s) == plant_inputs(nominal)
    assert (
        make_controller(s, design_scenario(s)).t_op_s
        == make_controller(nominal, design_scenario(nominal)).t_op_s
    )
    assert plant_scenario(s) is s.truth
    assert plant_config(s).powder == s.truth.powder and plant_config(s).drive == s.truth.drive
    # A larger d_eff lets more air in: the true flows are faster than the nominal ones (Eq. 14).
    assert true_design(s).outlet.mass_flow_kg_s > design_scenario(nominal).outlet.mass_flow_kg_s
    assert true_design(nominal) is None


def test_truth_amplitude_replaces_a_nominal_unbalance():
    s = variant(
        **{
            "drive.amplitude": None,
            "drive.static_moment": "0.1 kg*m",
            "drive.vibrating_mass": "100 kg",
            "truth.drive.amplitude": "1.2 mm",
        }
    )
    assert s.drive.amplitude_m == pytest.approx(1e-3)
    assert s.truth.drive.amplitude_m == pytest.approx(1.2e-3)


def test_truth_tensile_strength_replaces_a_shear_test_and_keeps_its_fitted_angles():
    base = load_scenario(ROOT / "scenarios" / "rig_a_gap160_shear_test.toml")
    s = parse_scenario(apply_overrides(base.raw, {"truth.powder.tensile_strength": "900 Pa"}))
    assert s.truth.powder.tensile_strength_pa == pytest.approx(900.0)
    assert_allclose(
        s.truth.powder.internal_friction_angle_rad, base.powder.internal_friction_angle_rad, rtol=1e-12
    )
    assert_allclose(
        s.truth.powder.stationary_friction_angle_rad, base.powder.stationary_friction_angle_rad, rtol=1e-12
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"truth.powder.porosity": 2.0},
            r"\[truth.powder\] porosity must be in \(1 - 0.95\^3, 1\).*got 2.0$",
        ),
        (
            {"truth.hopper.gap_width": "400 mm"},
            r"\[truth.hopper\] gap_width must be < diameter/2 = 300 mm, got 400 mm$",
        ),
        ({"truth.drive.static_moment": "0.1 kg*m"}, r"\[truth.drive\] vibrating_mass must be given together"),
        ({"truth.vibration.v_c": "-1 m/s"}, r"\[truth.vibration\] v_c must be > 0, got -1 m/s$"),
    ],
)
def test_a_bad_truth_value_is_one_line_naming_the_truth_section(overrides, message):
    with pytest.raises(ScenarioError, match=message) as info:
        variant(**overrides)
    assert "\n" not in str(info.value)


def test_an_unknown_truth_key_or_table_is_named_with_a_suggestion():
    base = load_scenario(RIG_A_160).raw
    with pytest.raises(
        ScenarioError,
        match=r"\[truth.powder\] porosty is not a key of \[truth.powder\]; did you mean porosity\?",
    ):
        parse_scenario({**base, "truth": {"powder": {"porosty": 0.7}}}, source="f.toml")
    with pytest.raises(
        ScenarioError,
        match=r"\[truth\] silo is not a sub-table of \[truth\]; known: powder, vibration, hopper, drive",
    ):
        parse_scenario({**base, "truth": {"silo": {"fill_volume": "1 m^3"}}}, source="f.toml")


def test_an_empty_truth_is_no_truth():
    s = parse_scenario({**load_scenario(RIG_A_160).raw, "truth": {"powder": {}}})
    assert s.truth is None


def test_the_can_loop_runs_the_truth_too():
    """simulate --bus virtual: the plant node's plant is the truth, the controller node's timer nominal."""
    from pulsectl.canbus.loop import CanLoop
    from pulsectl.canbus.simbus import simulated_bus_pair
    from pulsectl.simulation.run import Simulation

    nominal = variant()
    v_true = 1.5 * nominal.hopper.hopper_volume_m3
    s = variant(**{"truth.hopper.volume_below_gap": f"{v_true!r} m^3"})
    with simulated_bus_pair() as buses:
        loop = CanLoop(buses)
        r = Simulation(s, until_s=400.0, loop=loop).run()
    assert loop.plant_node.plant.capacity_kg == pytest.approx(v_true * s.powder.bulk_density_kg_m3)
    # The nominal t_op, give or take the bus latency (a few ms of 19.6 s), on 1.5 times the volume.
    assert_allclose(r.summary["max_psi"], 0.8 / 1.5, rtol=1e-3)
    assert r.summary["truth"]["max_psi_margin"] == pytest.approx(0.8 - r.summary["max_psi"])
