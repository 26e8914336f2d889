"""The scenario loader, its units and its errors (pulsectl.scenario.load, pulsectl.units).

Every error is pinned with the file name, the key and the value the user wrote;
a Hypothesis test mutates a valid file at random and holds the loader to one
clean line of :class:`ScenarioError`, never another exception.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scenario_files import full_scenario, to_toml

from plant_model.errors import ModelError, NoArchFreeOutletError
from plant_model.hopper import frustum_volume
from plant_model.materials import AIR, REFERENCE_LIMESTONE
from plant_model.settings import ConsolidationSettings, SensorSettings
from pulsectl import units
from pulsectl.errors import PulsectlError, QuantityError, ScenarioError
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.scenario.sections import SECTIONS
from pulsectl.scenario.settings import ControlSettings, SimulationSettings

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
RIG_A_160 = SCENARIOS / "rig_a_gap160.toml"
SHIPPED = sorted(SCENARIOS.glob("*.toml"))


@pytest.fixture(scope="module")
def rig_a_raw() -> dict:
    with open(RIG_A_160, "rb") as f:
        return tomllib.load(f)


def write(path: Path, data: dict) -> Path:
    path.write_text(to_toml(data), encoding="utf-8")
    return path


def load_with(tmp_path: Path, base: dict, overrides: dict) -> object:
    """Load ``base`` with ``overrides`` applied, from a file in ``tmp_path``."""
    return load_scenario(write(tmp_path / "x.toml", apply_overrides(base, overrides)))


# --------------------------------------------------------------------------- the shipped files


def test_seventeen_scenarios_are_shipped():
    """Rig A: 4 gaps, the 3 s ramp, uncertain-plant, shear-test, truth and adaptive cases; rig B: 4
    gaps x 2 outlets (Table 1)."""
    names = {p.name for p in SHIPPED}
    assert len(names) == 17
    assert {
        "rig_a_gap40.toml",
        "rig_a_gap160_ramps3s.toml",
        "rig_a_gap160_ramps3s_uncertain.toml",
        "rig_a_gap160_shear_test.toml",
        "rig_a_gap160_truth.toml",
        "rig_a_gap160_adaptive.toml",
        "rig_b_gap325_outlet323.toml",
    } <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    scenario = load_scenario(path)
    assert scenario.source == str(path)
    assert scenario.name
    reference = load_scenario(RIG_A_160).powder  # the one reference limestone in all
    if scenario.shear_test is not None:  # its φ_i, φ_st, σ0 fitted: tests/pulsectl/test_shear_test.py
        fitted = ("internal_friction_angle_rad", "stationary_friction_angle_rad", "tensile_strength_pa")
        reference = dataclasses.replace(reference, **{f: getattr(scenario.powder, f) for f in fitted})
    assert scenario.powder == reference


def test_rig_a_gap160_in_si_units(rig_a_raw):
    """Table 1 rig A and the reference limestone of docs/model.md §7, converted to SI."""
    s = load_scenario(RIG_A_160)
    assert s.name == "Rig A (Coperion), 160 mm gap"
    assert_allclose(
        [s.fill_volume_m3, s.hopper.diameter_m, s.hopper.gap_width_m, s.hopper.outlet_width_m],
        [2.5, 0.6, 0.16, 0.273],
        rtol=1e-12,
    )
    assert_allclose(s.hopper.half_angle_rad, math.radians(30), rtol=1e-12)
    assert s.hopper.volume_below_gap_m3 is None
    assert_allclose(
        s.hopper.hopper_volume_m3, float(frustum_volume(0.6, 0.273, math.radians(30))), rtol=1e-12
    )
    assert_allclose(s.hopper.hopper_volume_m3, 0.0444, atol=5e-5)  # docs/model.md §7
    assert s.outlet_when_idle == "keeps_flowing"
    for name in (
        "bulk_density_kg_m3",
        "porosity",
        "permeation_size_m",
        "internal_friction_angle_rad",
        "stationary_friction_angle_rad",
        "wall_friction_angle_rad",
        "tensile_strength_pa",
        "flow_factor",
    ):
        assert_allclose(getattr(s.powder, name), getattr(REFERENCE_LIMESTONE, name), rtol=1e-12, err_msg=name)
    assert_allclose(s.primary_particle_size_m, 2e-6, rtol=1e-12)
    assert s.air == AIR
    assert (s.vibration.k_inf, s.vibration.v_c, s.vibration.is_table) == (0.06, 0.05, False)
    assert_allclose([s.drive.frequency_hz, s.drive.amplitude_m], [25.0, 1e-3], rtol=1e-12)
    assert (s.drive.ramp_up_s, s.drive.ramp_down_s) == (0.0, 0.0)
    assert_allclose(s.drive.peak_velocity_m_s, 0.157, atol=1e-3)  # docs/model.md §6.4
    assert s.control == ControlSettings(psi_max=0.8)
    assert s.control.psi_high == 0.8
    assert s.sensors == SensorSettings()
    assert s.consolidation == ConsolidationSettings()
    assert s.simulation == SimulationSettings()
    assert_allclose(s.initial_mass_kg, 2.5 * 751.0, rtol=1e-12)
    assert s.raw == rig_a_raw


def test_ramp_scenario_has_3_s_ramps():
    """The knife-edge case of docs/model.md §7: rig A, 160 mm gap, 3 s ramps."""
    s = load_scenario(SCENARIOS / "rig_a_gap160_ramps3s.toml")
    assert (s.drive.ramp_up_s, s.drive.ramp_down_s) == (3.0, 3.0)
    assert s.hopper == load_scenario(RIG_A_160).hopper


def test_rig_b_geometry():
    """Table 1 rig B: D 1300 mm, outlet 323 mm, 25 m³ used."""
    s = load_scenario(SCENARIOS / "rig_b_gap253_outlet323.toml")
    assert_allclose(
        [s.hopper.diameter_m, s.hopper.gap_width_m, s.hopper.outlet_width_m, s.fill_volume_m3],
        [1.3, 0.253, 0.323, 25.0],
        rtol=1e-12,
    )


def test_every_key_is_documented_in_the_readme():
    text = (SCENARIOS / "README.md").read_text(encoding="utf-8")
    for name, section in SECTIONS.items():
        assert f"### [{name}]" in text, name
        for key in section.keys:
            assert f"| `{key}` |" in text, f"[{name}] {key}"


def test_a_full_scenario_with_every_section_loads(tmp_path, rig_a_raw):
    data = full_scenario(rig_a_raw)
    s = load_scenario(write(tmp_path / "full.toml", data))
    assert s.control == ControlSettings(0.8, "level", 30.0, 60.0, 0.7, 0.2)
    assert s.sensors == SensorSettings((0.2, 0.8), 0.5, 0.01, 0.1, 0.001, 7, True, True, 0.2, 0.01)
    assert s.consolidation == ConsolidationSettings("step", 10.0, 0.5)
    assert s.simulation == SimulationSettings(7200.0, 1.0)
    assert_allclose(s.hopper.hopper_volume_m3, 0.05)
    assert s.vibration.is_table
    # The truth: its keys for the plant, the nominal ones elsewhere; k_inf and v_c replace the table.
    t = s.truth
    assert_allclose(
        [t.powder.permeation_size_m, t.hopper.hopper_volume_m3, t.drive.amplitude_m], [36e-6, 0.045, 1.1e-3]
    )
    assert not t.vibration.is_table and (t.vibration.k_inf, t.vibration.v_c) == (0.07, 0.06)
    assert (t.sensors, t.control, t.fill_volume_m3) == (s.sensors, s.control, s.fill_volume_m3)


# --------------------------------------------------------------------------- units


@pytest.mark.parametrize(
    ("text", "dimension", "si"),
    [
        ("160 mm", "length", 0.16),
        ("33 um", "length", 33e-6),
        ("33 µm", "length", 33e-6),
        ("160mm", "length", 0.16),
        ("30 deg", "angle", math.radians(30)),
        ("30°", "angle", math.radians(30)),
        ("0.5 rad", "angle", 0.5),
        ("90 arcmin", "angle", math.radians(1.5)),
        ("814 Pa", "pressure", 814.0),
        ("0.05 m/s", "velocity", 0.05),
        ("2.5 m^3", "volume", 2.5),
        ("2500 l", "volume", 2.5),
        ("751 kg/m^3", "density", 751.0),
        ("1.8e-5 Pa*s", "viscosity", 1.8e-5),
        ("25 Hz", "frequency", 25.0),
        ("1500 rpm", "frequency", 25.0),  # the rotation's frequency, not 2π times it
        ("3 s", "time", 3.0),
        ("2 h", "time", 7200.0),
        ("0.05 kg*m", "static_moment", 0.05),
        ("50 kg", "mass", 50.0),
        ("-5 mm", "length", -0.005),  # the sign is the loader's rule to judge
    ],
)
def test_parse_quantity_to_si(text, dimension, si):
    assert_allclose(units.parse_quantity(text, dimension), si, rtol=1e-12)


@pytest.mark.parametrize(
    ("text", "dimension", "message"),
    [
        ("30 mm", "angle", 'must be an angle such as "30 deg", got "30 mm" (a length)'),
        ("30", "angle", 'must be an angle such as "30 deg", got "30" without a unit'),
        ("30 percent", "angle", 'must be an angle such as "30 deg", got "30 percent" (a pure number)'),
        ("30 deg", "length", 'must be a length such as "160 mm", got "30 deg" (an angle)'),
        ("1 rad/s", "velocity", "(a rotational speed)"),
        ("nan mm", "length", 'must be a finite length such as "160 mm", got "nan mm"'),
        ("inf m", "length", "must be a finite length"),
        ("1e307 km", "length", "(too large)"),
        ("", "length", "got the empty string"),
        ("mm", "length", 'got "mm"'),
        ("5 furlongz", "length", '(unknown unit "furlongz")'),
        ("2 * 3 mm", "length", "(cannot read the unit"),
        (
            751,
            "density",
            'a string with a unit of density (kg/m^3) such as "751 kg/m^3", got the bare number 751',
        ),
        (True, "length", "got the boolean true"),
    ],
)
def test_parse_quantity_rejects(text, dimension, message):
    with pytest.raises(QuantityError, match=re.escape(message)):
        units.parse_quantity(text, dimension)


def test_quantity_error_is_a_value_error_and_the_registry_is_shared():
    assert issubclass(QuantityError, ValueError) and issubclass(QuantityError, PulsectlError)
    assert issubclass(ScenarioError, ValueError) and issubclass(ScenarioError, PulsectlError)
    assert units.ureg is units.registry()


def test_two_threads_that_parse_their_first_quantity_at_once_share_one_registry(monkeypatch):
    """The plant and the controller commands in one process start together (a real-time test does):
    a registry made twice gave units of two registries, which pint refuses to compare."""
    import threading

    import pint

    made, real = [], pint.UnitRegistry
    both_inside = threading.Barrier(2, timeout=0.5)

    def slow_registry():
        made.append(1)
        try:
            both_inside.wait()  # both threads inside at once, where a race is possible
        except threading.BrokenBarrierError:
            pass  # the lock kept the other thread out: no race
        return real()

    monkeypatch.setattr(units, "_registry", None, raising=False)
    monkeypatch.setattr(pint, "UnitRegistry", slow_registry)  # registry() imports pint when it builds
    got = []
    threads = [threading.Thread(target=lambda: got.append(units.registry())) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert len(made) == 1 and len(got) == 2 and got[0] is got[1]


@settings(max_examples=300, deadline=None)
@given(
    text=st.one_of(
        st.text(max_size=30),
        st.builds(
            lambda x, u: f"{x} {u}",
            st.floats(allow_nan=True, allow_infinity=True) | st.integers(),
            st.sampled_from(
                ["mm", "deg", "m/s", "kg/m^3", "Pa*s", "rpm", "%", "m^99", "°", "1/s", "kg m", "Hz"]
            )
            | st.text(max_size=10),
        ),
    ),
    dimension=st.sampled_from(sorted(units.DIMENSIONS)),
)
def test_parse_quantity_gives_a_finite_float_or_a_quantity_error(text, dimension):
    try:
        value = units.parse_quantity(text, dimension)
    except QuantityError as exc:
        assert "\n" not in str(exc)
    else:
        assert math.isfinite(value)


# --------------------------------------------------------------------------- each rule, pinned


def test_gap_width_message_of_the_style_guide(tmp_path, rig_a_raw):
    with pytest.raises(ScenarioError) as info:
        load_with(tmp_path, rig_a_raw, {"hopper.gap_width": "325 mm"})
    assert (
        str(info.value)
        == f"{tmp_path / 'x.toml'}: [hopper] gap_width must be < diameter/2 = 300 mm, got 325 mm"
    )


def test_bare_number_message(tmp_path, rig_a_raw):
    with pytest.raises(ScenarioError) as info:
        load_with(tmp_path, rig_a_raw, {"powder.bulk_density": 751})
    assert str(info.value) == (
        f"{tmp_path / 'x.toml'}: [powder] bulk_density must be a string with a unit of density (kg/m^3) "
        'such as "751 kg/m^3", got the bare number 751'
    )


RULES = [
    # (overrides, the message after "file: ")
    ({"hopper.half_angle": "30 mm"}, '[hopper] half_angle must be an angle such as "30 deg", got "30 mm"'),
    (
        {"hopper.half_angle": "30"},
        '[hopper] half_angle must be an angle such as "30 deg", got "30" without a unit',
    ),
    ({"hopper.half_angle": "90 deg"}, "[hopper] half_angle must be in (0 deg, 90 deg), got 90 deg"),
    ({"hopper.half_angle": "0 rad"}, "[hopper] half_angle must be in (0 deg, 90 deg), got 0 rad"),
    ({"hopper.gap_width": "0.35 m"}, "[hopper] gap_width must be < diameter/2 = 0.3 m, got 0.35 m"),
    ({"hopper.gap_width": "300 mm"}, "[hopper] gap_width must be < diameter/2 = 300 mm, got 300 mm"),
    ({"hopper.outlet_width": "600 mm"}, "[hopper] outlet_width must be < diameter = 600 mm, got 600 mm"),
    ({"hopper.outlet_width": "0.7 m"}, "[hopper] outlet_width must be < diameter = 0.6 m, got 0.7 m"),
    ({"hopper.diameter": "-600 mm"}, "[hopper] diameter must be > 0, got -600 mm"),
    ({"hopper.gap_width": "0 mm"}, "[hopper] gap_width must be > 0, got 0 mm"),
    ({"hopper.volume_below_gap": "0 m^3"}, "[hopper] volume_below_gap must be > 0, got 0 m^3"),
    ({"silo.fill_volume": "-2.5 m^3"}, "[silo] fill_volume must be > 0, got -2.5 m^3"),
    ({"powder.permeation_size": "0 um"}, "[powder] permeation_size must be > 0, got 0 um"),
    ({"powder.bulk_density": "0 kg/m^3"}, "[powder] bulk_density must be > 0, got 0 kg/m^3"),
    ({"powder.tensile_strength": "-1 Pa"}, "[powder] tensile_strength must be >= 0, got -1 Pa"),
    (
        {"powder.porosity": 0.1},
        "[powder] porosity must be in (1 - 0.95^3, 1) = (0.142625, 1) for Eq. 12, got 0.1",
    ),
    (
        {"powder.porosity": 1.0},
        "[powder] porosity must be in (1 - 0.95^3, 1) = (0.142625, 1) for Eq. 12, got 1.0",
    ),
    (
        {"powder.porosity": "0.722"},
        '[powder] porosity must be a bare number such as 0.722, got the string "0.722"',
    ),
    (
        {"powder.porosity": True},
        "[powder] porosity must be a bare number such as 0.722, got the boolean true",
    ),
    ({"powder.porosity": math.nan}, "[powder] porosity must be a finite number, got nan"),
    ({"powder.porosity": 10**400}, "[powder] porosity must be a finite number, got a huge integer"),
    ({"powder.flow_factor": 0.99}, "[powder] flow_factor must be >= 1, got 0.99"),
    (
        {"powder.wall_friction_angle": "95 deg"},
        "[powder] wall_friction_angle must be in (0 deg, 90 deg), got 95 deg",
    ),
    ({"control.psi_max": 0.0}, "[control] psi_max must be in (0, 1], got 0.0"),
    ({"control.psi_max": 1.5}, "[control] psi_max must be in (0, 1], got 1.5"),
    ({"control.psi_low": 0.8}, "[control] psi_low must be < psi_high (default psi_max) = 0.8, got 0.8"),
    (
        {"control.psi_low": 0.5, "control.psi_high": 0.4},
        "[control] psi_low must be < psi_high = 0.4, got 0.5",
    ),
    ({"control.t_op": "30 s"}, "[control] t_idle must be given together with t_op, got only t_op = 30 s"),
    ({"control.t_idle": "60 s"}, "[control] t_op must be given together with t_idle, got only t_idle = 60 s"),
    ({"control.t_op": "0 s", "control.t_idle": "60 s"}, "[control] t_op must be > 0, got 0 s"),
    (
        {"control.mode": "lvl"},
        '[control] mode must be one of "schedule", "level", "continuous", "adaptive", got "lvl"',
    ),
    (
        {"drive.static_moment": "0.05 kg*m", "drive.vibrating_mass": "50 kg"},
        "[drive] amplitude must not be given together with static_moment (give either amplitude, or "
        "static_moment and vibrating_mass), got amplitude = 1 mm and static_moment = 0.05 kg*m",
    ),
    ({"drive.amplitude": None}, "[drive] amplitude is missing: give either amplitude, or static_moment and"),
    (
        {"drive.amplitude": None, "drive.static_moment": "0.05 kg*m"},
        "[drive] vibrating_mass must be given together with static_moment",
    ),
    (
        {"drive.frequency": "25 mm"},
        '[drive] frequency must be a frequency such as "25 Hz", got "25 mm" (a length)',
    ),
    ({"drive.ramp_up": "-3 s"}, "[drive] ramp_up must be >= 0, got -3 s"),
    (
        {"vibration.table_peak_velocity": ["0 m/s", "0.1 m/s"]},
        "[vibration] table_wedge_b_min must be given together with table_peak_velocity, got only "
        'table_peak_velocity = ["0 m/s", "0.1 m/s"]',
    ),
    (
        {
            "vibration.table_peak_velocity": ["0 m/s", "0.1 m/s"],
            "vibration.table_wedge_b_min": ["452 mm", "80 mm"],
        },
        "[vibration] k_inf must not be given with a measured table",
    ),
    (
        {
            "vibration.k_inf": None,
            "vibration.v_c": None,
            "vibration.table_peak_velocity": ["0 m/s", "0.1 m/s"],
            "vibration.table_wedge_b_min": ["452 mm"],
        },
        "[vibration] table_wedge_b_min must have as many points as table_peak_velocity (2), "
        'got 1: ["452 mm"]',
    ),
    (
        {
            "vibration.k_inf": None,
            "vibration.v_c": None,
            "vibration.table_peak_velocity": ["0 m/s", 0.1],
            "vibration.table_wedge_b_min": ["452 mm", "8 mm"],
        },
        "[vibration] table_peak_velocity item 2 must be a string with a unit of velocity (m/s)",
    ),
    ({"vibration.k_inf": 1.5}, "[vibration] k_inf must be in [0, 1], got 1.5"),
    ({"sensors.level_switches": [0.2, 1.0]}, "[sensors] level_switches item 2 must be in (0, 1), got 1.0"),
    (
        {"sensors.level_switches": 0.2},
        "[sensors] level_switches must be a list of bare numbers, got the bare number 0.2",
    ),
    ({"sensors.seed": 1.5}, "[sensors] seed must be an integer such as 0, got the bare number 1.5"),
    ({"sensors.seed": -1}, "[sensors] seed must be >= 0, got -1"),
    ({"sensors.mass_noise": "-1 kg"}, "[sensors] mass_noise must be >= 0, got -1 kg"),
    (
        {"consolidation.model": "stp"},
        '[consolidation] model must be one of "none", "step", got "stp" (did you mean "step"?)',
    ),
    (
        {"consolidation.outlet_flow_factor": 0.0},
        "[consolidation] outlet_flow_factor must be in (0, 1], got 0.0",
    ),
    ({"simulation.until": "0 s"}, "[simulation] until must be > 0, got 0 s"),
    (
        {"simulation.sample_interval": "1 m"},
        '[simulation] sample_interval must be a time such as "3 s", got "1 m"',
    ),
    (
        {"hopper.outlet_when_idle": "keep_flowing"},
        '[hopper] outlet_when_idle must be one of "keeps_flowing", "bridges_below_b_min", got "keep_flowing" '
        '(did you mean "keeps_flowing"?)',
    ),
    (
        {"hopper.gap_width": "nan mm"},
        '[hopper] gap_width must be a finite length such as "160 mm", got "nan mm"',
    ),
    (
        {"hopper.gap_width": "1e400 mm"},
        '[hopper] gap_width must be a finite length such as "160 mm", got "1e400 mm"',
    ),
    (
        {"hopper.gap_width": ""},
        '[hopper] gap_width must be a length such as "160 mm" (a number, then a unit), got the',
    ),
    (
        {"hopper.gap_width": ["160 mm"]},
        '[hopper] gap_width must be a string with a unit of length (m) such as "160 mm", '
        'got the list ["160 mm"]',
    ),
    (
        {"hopper.gap_width": False},
        '[hopper] gap_width must be a string with a unit of length (m) such as "160 mm", '
        "got the boolean false",
    ),
    (
        {"hopper.gap_width": "160 mm\nx"},
        '[hopper] gap_width must be a length such as "160 mm", got "160 mm\\nx"',
    ),
    ({"name": 5}, 'name must be a string such as "Rig A, 160 mm gap", got the bare number 5'),
    ({"name": " "}, 'name must not be empty, got " "'),
]


@pytest.mark.parametrize(("overrides", "message"), RULES, ids=[m.split(",")[0][:60] for _, m in RULES])
def test_each_rule_names_file_key_and_value(tmp_path, rig_a_raw, overrides, message):
    path = tmp_path / "x.toml"
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{path}: {message}")):
        load_with(tmp_path, rig_a_raw, overrides)


def test_no_arch_free_outlet_names_flow_factor_and_friction_angles(tmp_path, rig_a_raw):
    """Eq. 6: for φ_i 32°, φ_st 40° the bracket vanishes at ff = 3.421; beyond it no outlet is arch-free."""
    path = tmp_path / "x.toml"
    message = (
        f"{path}: [powder] flow_factor must be < 3.42099 for Eq. 6 to have an arch-free outlet with "
        "internal_friction_angle = 32 deg and stationary_friction_angle = 40 deg, got 4.0"
    )
    with pytest.raises(ScenarioError, match="^" + re.escape(message) + "$") as info:
        load_with(tmp_path, rig_a_raw, {"powder.flow_factor": 4.0})
    assert isinstance(info.value.__cause__, NoArchFreeOutletError)
    load_with(tmp_path, rig_a_raw, {"powder.flow_factor": 3.42})  # just inside


def test_model_errors_are_wrapped_with_file_and_section(tmp_path, rig_a_raw):
    """A plant_model ModelError (here an amplitude M/m that underflows to 0) names file and section."""
    path = tmp_path / "x.toml"
    overrides = {
        "drive.amplitude": None,
        "drive.static_moment": "1e-300 kg*m",
        "drive.vibrating_mass": "1e100 kg",
    }
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{path}: [drive] amplitude_m must be")) as info:
        load_with(tmp_path, rig_a_raw, overrides)
    assert isinstance(info.value.__cause__, ModelError)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda d: d["hopper"].pop("gap_width"),
            '[hopper] gap_width is missing: it must be a length such as "160 mm"',
        ),
        (lambda d: d.pop("name"), 'name is missing: it must be a string such as "Rig A, 160 mm gap"'),
        (
            lambda d: d.pop("powder"),
            "[powder] section is missing; it needs bulk_density, porosity, permeation_size",
        ),
        (
            lambda d: d["hopper"].update(gap_widht="1 mm"),
            "[hopper] gap_widht is not a key of [hopper]; did you mean gap_width?",
        ),
        (
            lambda d: d["hopper"].update(colour="red"),
            "[hopper] colour is not a key of [hopper]; known: diameter, gap_width",
        ),
        (lambda d: d["hopper"].update(extra={"a": 1}), "[hopper] extra is not a key of [hopper]"),
        (lambda d: d.update(hoper={"a": 1}), "[hoper] is not a section; did you mean [hopper]?"),
        (lambda d: d.update(nme="x"), "nme is not a key; did you mean name?"),
        (lambda d: d.update(hopper="600 mm"), '[hopper] must be a table of keys, got "600 mm"'),
        (lambda d: d.update(air=[1, 2]), "[air] must be a table of keys, got the list [1, 2]"),
        (
            lambda d: d["hopper"].update(diameter={"value": 600}),
            "[hopper] diameter must be a string with a unit of length (m)",
        ),
    ],
)
def test_structure_errors(tmp_path, rig_a_raw, mutate, message):
    data = copy.deepcopy(rig_a_raw)
    mutate(data)
    path = write(tmp_path / "x.toml", data)
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{path}: {message}")):
        load_scenario(path)


def test_invalid_toml_is_one_line(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text('name = "unclosed\n[hopper\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{path}: invalid TOML: ")) as info:
        load_scenario(path)
    assert "\n" not in str(info.value)


def test_integer_beyond_python_digit_limit_is_invalid_toml(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("name = " + "9" * 5000 + "\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{path}: invalid TOML: ")):
        load_scenario(path)


def test_missing_file_and_directory(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{missing}: cannot read the scenario file (")):
        load_scenario(missing)
    with pytest.raises(ScenarioError, match="^" + re.escape(f"{tmp_path}: cannot read the scenario file (")):
        load_scenario(tmp_path)


def test_non_utf8_file(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(b'name = "Rig A \xe9"\n')
    with pytest.raises(
        ScenarioError, match="^" + re.escape(f"{path}: the scenario file must be UTF-8 text, got byte 0xe9")
    ):
        load_scenario(path)


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(b"\xef\xbb\xbf" + RIG_A_160.read_bytes())
    assert load_scenario(path).hopper == load_scenario(RIG_A_160).hopper


def test_parse_scenario_rejects_a_non_table():
    with pytest.raises(
        ScenarioError, match=r"^<string>: a scenario must be a table of sections, got the list \[\]"
    ):
        parse_scenario([])  # type: ignore[arg-type]


# --------------------------------------------------------------------------- overrides and raw


def test_apply_overrides_returns_a_new_table(rig_a_raw):
    before = copy.deepcopy(rig_a_raw)
    new = apply_overrides(
        rig_a_raw,
        {"hopper.gap_width": "120 mm", "control.t_op": "30 s", "control.t_idle": "60 s", "name": "B"},
    )
    assert rig_a_raw == before
    s = parse_scenario(new, "sweep")
    assert_allclose(s.hopper.gap_width_m, 0.12, rtol=1e-12)
    assert (s.control.t_op_s, s.control.t_idle_s, s.name, s.source) == (30.0, 60.0, "B", "sweep")


def test_apply_overrides_none_removes_a_key(rig_a_raw):
    new = apply_overrides(
        rig_a_raw,
        {"drive.amplitude": None, "drive.static_moment": "0.05 kg*m", "drive.vibrating_mass": "50 kg"},
    )
    assert "amplitude" not in new["drive"]
    assert_allclose(parse_scenario(new).drive.amplitude_m, 1e-3, rtol=1e-12)  # A = M_stat / m_vib


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"hopper.gap_wdth": "1 mm"},
            "<overrides>: [hopper] gap_wdth is not a key of [hopper]; did you mean gap_width?",
        ),
        ({"hoper.gap_width": "1 mm"}, "<overrides>: [hoper] is not a section; did you mean [hopper]?"),
        ({"gap_width": "1 mm"}, "<overrides>: gap_width is not a key;"),
        ({"a.b.c": 1}, "<overrides>: [a.b] is not a section;"),
    ],
)
def test_apply_overrides_rejects_unknown_keys(rig_a_raw, overrides, message):
    with pytest.raises(ScenarioError, match="^" + re.escape(message)):
        apply_overrides(rig_a_raw, overrides)


def test_raw_is_a_deep_copy(rig_a_raw):
    data = copy.deepcopy(rig_a_raw)
    s = parse_scenario(data, "x")
    data["hopper"]["gap_width"] = "1 mm"
    assert s.raw["hopper"]["gap_width"] == "160 mm"
    assert parse_scenario(s.raw, "x") == s


def test_control_settings_default_psi_high_is_psi_max():
    assert ControlSettings(psi_max=0.6).psi_high == 0.6
    with pytest.raises(ScenarioError):
        ControlSettings(t_op_s=30.0)


# --------------------------------------------------------------------------- never a traceback

_WRONG_UNITS = ["30 deg", "160 mm", "3 s", "50 kg", "814 Pa", "0.05 m/s", "2.5 m^3", "25 Hz", "1 %", "7"]
_KEYS = [(name, key) for name, section in SECTIONS.items() for key in section.keys] + [("", "name")]

_scalars = st.one_of(
    st.text(max_size=20),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.sampled_from(_WRONG_UNITS),
    st.builds(
        lambda x, u: f"{x} {u}", st.floats(), st.sampled_from(["mm", "deg", "m/s", "s", "kg", "Pa", "rpm"])
    ),
)
_values = st.one_of(
    _scalars,
    st.lists(_scalars, max_size=4),
    st.dictionaries(st.sampled_from(["a", "value", "gap_width"]), _scalars, max_size=2),
)


@st.composite
def mutated_files(draw) -> bytes:
    """The text of a valid scenario with one to three random mutations, sometimes broken as TOML."""
    with open(RIG_A_160, "rb") as f:
        data = full_scenario(tomllib.load(f)) if draw(st.booleans()) else tomllib.load(f)
    for _ in range(draw(st.integers(1, 3))):
        section, key = draw(st.sampled_from(_KEYS))
        table = data if not section else data.setdefault(section, {})
        if not isinstance(table, dict):
            continue
        op = draw(
            st.sampled_from(["delete", "delete_section", "unknown", "replace", "negate", "section_scalar"])
        )
        if op == "delete":
            table.pop(key, None)
        elif op == "delete_section" and section:
            data.pop(section, None)
        elif op == "unknown":
            table[draw(st.text(min_size=1, max_size=12))] = draw(_values)
        elif op == "negate" and isinstance(table.get(key), str):
            table[key] = "-" + table[key]
        elif op == "section_scalar" and section:
            data[section] = draw(_scalars)
        else:
            table[key] = draw(_values)
    text = to_toml(data).encode("utf-8")
    breakage = draw(st.sampled_from(["none", "none", "none", "insert", "delete", "truncate", "bytes"]))
    at = draw(st.integers(0, len(text)))
    if breakage == "insert":
        text = (
            text[:at]
            + draw(st.sampled_from(["[", "]", '"', "=", "\n", "{", "[[x]]\n", "a.b = 1\n"])).encode()
            + text[at:]
        )
    elif breakage == "delete":
        text = text[:at] + text[at + draw(st.integers(1, 20)) :]
    elif breakage == "truncate":
        text = text[:at]
    elif breakage == "bytes":
        text = text[:at] + draw(st.binary(min_size=1, max_size=4)) + text[at:]
    return text


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(content=mutated_files())
def test_a_mutated_file_loads_or_fails_in_one_clean_line(fuzz_dir, content):
    path = fuzz_dir / "mutated.toml"
    path.write_bytes(content)
    try:
        load_scenario(path)
    except ScenarioError as exc:
        message = str(exc)
        assert message.startswith(f"{path}: ")
        assert len(message.splitlines()) == 1, message


def test_psi_low_binds_only_where_it_is_used(rig_a_raw):
    """psi_low's default (0.1) is level mode's: a schedule for Ψ_max below it loads, and its
    Eqs. 33-34 times scale with Ψ_max (the fill and the drain of the volume are both linear in Ψ);
    in level mode, or where a file gives psi_low, psi_low must stay below psi_high."""
    from pulsectl.scenario.adapters import design_scenario

    def design(**overrides):
        return design_scenario(parse_scenario(apply_overrides(rig_a_raw, overrides), source="x.toml"))

    low, nominal = design(**{"control.psi_max": 0.05}), design()
    assert low.t_op_s == pytest.approx(nominal.t_op_s * 0.05 / 0.8, rel=1e-9)
    assert low.t_idle_s == pytest.approx(nominal.t_idle_s * 0.05 / 0.8, rel=1e-9)
    for overrides in (
        {"control.psi_max": 0.05, "control.mode": "level"},
        {"control.psi_max": 0.05, "control.psi_low": 0.1},
    ):
        with pytest.raises(ScenarioError, match=r"psi_low must be < psi_high \(default psi_max\) = 0.05"):
            parse_scenario(apply_overrides(rig_a_raw, overrides), source="x.toml")
