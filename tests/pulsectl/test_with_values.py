"""Scenario.with_values: SI values under the rules of a file's values, with no text parsed again.

The oracle is the loader itself on the same value written in its SI unit: both paths must build
the same Scenario, and refuse the same values with the same rule.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from pulsectl import units
from pulsectl.errors import ScenarioError
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(SCENARIOS / "rig_a_gap160.toml")


def by_text(scenario, written: dict):
    return parse_scenario(apply_overrides(scenario.raw, written), source=scenario.source)


@pytest.mark.parametrize(
    ("si", "written"),
    [
        ({"hopper.gap_width": 0.12}, {"hopper.gap_width": "0.12 m"}),  # a quantity
        ({"powder.porosity": 0.7}, {"powder.porosity": 0.7}),  # a bare number
        ({"control.mode": "level"}, {"control.mode": "level"}),  # a choice
        (
            {"sensors.seed": 7, "sensors.level_probe": False, "sensors.level_switches": [0.2, 0.6]},
            {"sensors.seed": 7, "sensors.level_probe": False, "sensors.level_switches": [0.2, 0.6]},
        ),
        (
            {"drive.amplitude": None, "drive.static_moment": 0.05, "drive.vibrating_mass": 50.0},
            {"drive.amplitude": None, "drive.static_moment": "0.05 kg*m", "drive.vibrating_mass": "50.0 kg"},
        ),
        (
            {"truth.hopper.volume_below_gap": 0.06, "truth.powder.porosity": 0.71},
            {"truth.hopper.volume_below_gap": "0.06 m^3", "truth.powder.porosity": 0.71},
        ),
        ({"drive.ramp_up": None}, {"drive.ramp_up": None}),  # removed: the default again
    ],
)
def test_with_values_builds_what_the_loader_builds_of_the_same_values(rig_a, si, written):
    new = rig_a.with_values(si)
    assert new == by_text(rig_a, written)
    assert new.truth == by_text(rig_a, written).truth
    assert new.raw == apply_overrides(rig_a.raw, written)  # what a file of it would say


def test_with_values_leaves_the_scenario_alone(rig_a):
    rig_a.with_values({"hopper.gap_width": 0.12})
    assert rig_a.hopper.gap_width_m == 0.16
    assert rig_a.raw["hopper"]["gap_width"] == "160 mm"


def test_with_values_parses_no_text(rig_a, monkeypatch):
    """No SI → string → parser round trip: with the unit parser gone, with_values still works."""

    def refuse(*args, **kwargs):
        raise AssertionError("with_values parsed a quantity's text")

    monkeypatch.setattr(units, "parse", refuse)
    assert rig_a.with_values({"hopper.gap_width": 0.12, "drive.frequency": 30.0}).drive.frequency_hz == 30.0


@pytest.mark.parametrize(
    ("si", "message"),
    [
        ({"control.psi_max": 1.5}, r"\[control\] psi_max must be in \(0, 1\], got 1.5$"),  # a key's rule
        ({"hopper.gap_width": 0.4}, r"\[hopper\] gap_width must be < diameter/2 = 0.3 m, got 0.4 m$"),
        ({"hopper.gap_width": "120 mm"}, r"\[hopper\] gap_width must be a number of m, got '120 mm'$"),
        ({"hopper.gap_width": math.nan}, r"\[hopper\] gap_width must be a finite number of m, got nan$"),
        ({"hopper.gap_width": True}, r"gap_width must be a number of m, got True$"),
        ({"sensors.seed": 1.5}, r"\[sensors\] seed must be an integer such as 0, got 1.5$"),
        ({"control.mode": "levle"}, r'mode must be one of .* got "levle" \(did you mean "level"\?\)$'),
        ({"hopper.gap_widht": 0.1}, r"gap_widht is not a key of \[hopper\]; did you mean gap_width\?$"),
        ({"truth.powder.porosity": 2.0}, r"\[truth.powder\] porosity must be in \(1 - 0.95\^3, 1\)"),
        ({"air.density": 3000.0}, r"\[air\] density must be < the particle density"),  # across sections
    ],
)
def test_with_values_refuses_what_the_loader_refuses(rig_a, si, message):
    with pytest.raises(ScenarioError, match=message) as caught:
        rig_a.with_values(si, source="rig.toml")
    assert str(caught.value).startswith("rig.toml: ")


def test_a_truth_friction_angle_replaces_the_nominal_shear_test_as_in_a_file():
    """[truth.powder] internal_friction_angle over a nominal shear test keeps the fit's other values."""
    s = load_scenario(SCENARIOS / "rig_a_gap160_shear_test.toml")
    assert s.shear_test is not None
    new = s.with_values({"truth.powder.internal_friction_angle": 0.7})
    old = by_text(s, {"truth.powder.internal_friction_angle": "0.7 rad"})
    assert new.truth is not None and new.truth.shear_test is None
    assert new.truth.powder.internal_friction_angle_rad == 0.7
    assert new.truth.powder.stationary_friction_angle_rad == s.powder.stationary_friction_angle_rad
    assert new.truth.powder.tensile_strength_pa == s.powder.tensile_strength_pa
    assert new.truth.powder == old.truth.powder
