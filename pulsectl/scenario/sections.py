"""The schema of a scenario file: :data:`ROOT_KEYS` and :data:`SECTIONS`, every key with its kind and rule.

The table is what the loader (:mod:`pulsectl.scenario.load`) reads files against, what
``scenarios/README.md`` documents (a test checks that every key is there), and what the sweep
and the scenario fuzzer draw keys from. Only rules between keys are code: a section's
``checks``, and the ``build`` that turns its values into fields of the
:class:`~pulsectl.scenario.settings.Scenario`.

To add a key, add one line to its section's ``keys``, use it in the section's ``build`` and
document it in ``scenarios/README.md``::

    "ramp_shape": Key(CHOICE, default="linear", choices=("linear", "s_curve")),

To add a section such as ``[can]``: write its frozen settings dataclass in
:mod:`pulsectl.scenario.settings`, add ``"can": Section(keys={...}, build=lambda v: {"can":
CanSettings(...)}, required=False)`` to :data:`SECTIONS`, and add a field with a default,
``can: CanSettings = CanSettings()``, at the end of :class:`~pulsectl.scenario.settings.Scenario`.

A sub-table such as ``[powder.shear_test]`` is a section with a dotted name; the loader parses
it with its parent, whose ``build`` reads it as ``values.subsection("shear_test")``. A key
whose value is a list of lists (one list a yield locus) is ``Key(..., many=True, rows="locus")``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping

from plant_model.errors import ModelError, ShearTestError
from plant_model.faults import parse as parse_plant_fault
from plant_model.hopper import HopperGeometry
from plant_model.mass_flow import MIN_EFFECTIVE_FRICTION_ANGLE_RAD
from plant_model.materials import DENSITY_TOLERANCE, MAX_PACKING_DENSITY, Fluid, Powder
from plant_model.settings import (
    CONSOLIDATION_MODELS,
    OUTLET_IDLE_BEHAVIOURS,
    ConsolidationSettings,
    SensorSettings,
)
from plant_model.shear import YieldLocusFit, check_yield_loci, fit_yield_loci
from plant_model.vibration import CALIBRATION_PEAK_VELOCITY_M_S, Drive, VibrationCurve, unbalance_amplitude
from pulsectl import units
from pulsectl.control.adaptive import AdaptiveSettings
from pulsectl.errors import QuantityError, ScenarioError, describe_value, show_value
from pulsectl.scenario.schema import (
    ACUTE_ANGLE,
    BOOLEAN,
    CHOICE,
    FRACTION,
    INTEGER,
    NON_EMPTY,
    NON_NEGATIVE,
    NUMBER,
    OPEN_FRACTION,
    POSITIVE,
    TEXT,
    UNIT_INTERVAL,
    Key,
    Rule,
    Section,
    SectionValues,
)
from pulsectl.scenario.settings import (
    CONTROL_MODES,
    DISTRIBUTIONS,
    PERCENT,
    UNCERTAIN_PARAMETERS,
    CanSettings,
    ControlSettings,
    FaultSettings,
    ParameterSpread,
    SimulationSettings,
    UncertaintySettings,
)


def _check_hopper_widths(v: SectionValues) -> None:
    d = v["diameter"]
    if not v["gap_width"] < d / 2:
        raise v.error(
            "gap_width",
            f"must be < diameter/2 = {v.in_unit_of('gap_width', d / 2)}, got {v.shown('gap_width')}",
        )
    if not v["outlet_width"] < d:
        raise v.error(
            "outlet_width",
            f"must be < diameter = {v.in_unit_of('outlet_width', d)}, got {v.shown('outlet_width')}",
        )


def _check_vibration_table(v: SectionValues) -> None:
    xs, ys = "table_peak_velocity", "table_wedge_b_min"
    if v.given(xs) != v.given(ys):
        present, missing = (xs, ys) if v.given(xs) else (ys, xs)
        raise v.error(
            missing, f"must be given together with {present}, got only {present} = {v.shown(present)}"
        )
    if not v.given(xs):
        return
    for key in ("k_inf", "v_c"):
        if v.given(key):
            raise v.error(key, f"must not be given with a measured table ({xs}, {ys}), got {v.shown(key)}")
    x, y = v[xs], v[ys]
    if len(x) < 2:
        raise v.error(xs, f"must have at least 2 points, got {v.shown(xs)}")
    if len(y) != len(x):
        raise v.error(ys, f"must have as many points as {xs} ({len(x)}), got {len(y)}: {v.shown(ys)}")
    if any(b <= a for a, b in itertools.pairwise(x)):
        raise v.error(xs, f"must be strictly increasing, got {v.shown(xs)}")
    if any(b > a for a, b in itertools.pairwise(y)):
        raise v.error(ys, f"must not increase with the peak velocity, got {v.shown(ys)}")


def _check_drive_amplitude(v: SectionValues) -> None:
    either = "give either amplitude, or static_moment and vibrating_mass"
    unbalance = [k for k in ("static_moment", "vibrating_mass") if v.given(k)]
    if v.given("amplitude") and unbalance:
        raise v.error(
            "amplitude",
            f"must not be given together with {unbalance[0]} ({either}), "
            f"got amplitude = {v.shown('amplitude')} and {unbalance[0]} = {v.shown(unbalance[0])}",
        )
    if not v.given("amplitude") and not unbalance:
        raise v.error("amplitude", f"is missing: {either}")
    if len(unbalance) == 1:
        present = unbalance[0]
        missing = "vibrating_mass" if present == "static_moment" else "static_moment"
        raise v.error(
            missing,
            f"must be given together with {present} (amplitude = static_moment/vibrating_mass), "
            f"got only {present} = {v.shown(present)}",
        )


def _check_control(v: SectionValues) -> None:
    if v.given("t_op") != v.given("t_idle"):
        present, missing = ("t_op", "t_idle") if v.given("t_op") else ("t_idle", "t_op")
        raise v.error(
            missing, f"must be given together with {present}, got only {present} = {v.shown(present)}"
        )
    if v["mode"] != "level" and not v.given("psi_low"):
        return  # psi_low's default is level mode's; a schedule need not keep above it
    if v.given("psi_high"):
        high, bound = v["psi_high"], f"psi_high = {v.shown('psi_high')}"
    else:
        high, bound = v["psi_max"], f"psi_high (default psi_max) = {v.shown('psi_max')}"
    if not v["psi_low"] < high:
        raise v.error("psi_low", f"must be < {bound}, got {v.shown('psi_low')}")


def _adaptive_settings(v: SectionValues) -> AdaptiveSettings:
    if not v["psi_low"] < v["psi_max"]:
        raise v.error(
            "psi_low", f"must be < psi_max = {v.shown('psi_max')} in adaptive mode, got {v.shown('psi_low')}"
        )
    if not v["margin"] < v["psi_max"]:
        raise v.error("margin", f"must be < psi_max = {v.shown('psi_max')}, got {v.shown('margin')}")
    if not v["flat_window"] > v["load_cell_period"]:
        raise v.error(
            "flat_window",
            f"must be > load_cell_period = {v.shown('load_cell_period')}, got {v.shown('flat_window')}",
        )
    return AdaptiveSettings(
        psi_max=v["psi_max"],
        psi_low=v["psi_low"],
        margin=v["margin"],
        margin_sigmas=v["margin_sigmas"],
        learning_cycles=v["learning_cycles"],
        initial_uncertainty=v["initial_uncertainty"],
        rate_noise_kg_s=v["rate_noise"],
        falling_threshold=v["falling_threshold"],
        sample_period_s=v["load_cell_period"],
        flat_window_s=v["flat_window"],
    )


def _check_sensors(v: SectionValues) -> None:
    if v["hopper_load_cells"]:
        return
    for key in ("hopper_mass_noise", "hopper_mass_resolution"):
        if v.given(key):
            raise v.error(
                key,
                f"must not be given without hopper_load_cells = true (no weighed hopper), got {v.shown(key)}",
            )


def _build_sensors(v: SectionValues) -> dict[str, object]:
    """[sensors]; the hopper's load cells have the silo's noise and resolution unless given their own."""

    def own_or_silo(key: str, silo: str) -> float:
        if not v["hopper_load_cells"]:
            return 0.0  # no weighed hopper: nothing to be noisy
        return v[silo] if v[key] is None else v[key]

    return {
        "sensors": SensorSettings(
            level_switches=v["level_switches"],
            mass_noise_kg=v["mass_noise"],
            level_noise=v["level_noise"],
            mass_resolution_kg=v["mass_resolution"],
            level_resolution=v["level_resolution"],
            seed=v["seed"],
            level_probe=v["level_probe"],
            hopper_load_cells=v["hopper_load_cells"],
            hopper_mass_noise_kg=own_or_silo("hopper_mass_noise", "mass_noise"),
            hopper_mass_resolution_kg=own_or_silo("hopper_mass_resolution", "mass_resolution"),
        )
    }


def _build_drive(v: SectionValues) -> dict[str, object]:
    amplitude = v["amplitude"]
    if amplitude is None:
        amplitude = float(unbalance_amplitude(v["static_moment"], v["vibrating_mass"]))
    drive = Drive(
        frequency_hz=v["frequency"], amplitude_m=amplitude, ramp_up_s=v["ramp_up"], ramp_down_s=v["ramp_down"]
    )
    return {"drive": drive}


# --------------------------------------------------------------------------- [powder.shear_test]

#: The keys of [powder.shear_test], by the argument of :func:`plant_model.shear.fit_yield_loci`.
_SHEAR_TEST_KEYS = {
    "pre_shear_normal_stress_pa": "pre_shear_normal_stress",
    "pre_shear_shear_stress_pa": "pre_shear_shear_stress",
    "normal_stress_pa": "normal_stress",
    "shear_stress_pa": "shear_stress",
}
#: The [powder] keys a shear test derives, and the fit's fields that give them.
_DERIVED_BY_SHEAR_TEST = {
    "internal_friction_angle": "internal_friction_angle_rad",
    "stationary_friction_angle": "stationary_friction_angle_rad",
    "tensile_strength": "tensile_strength_pa",
}


def _build_faults(v: SectionValues) -> dict[str, object]:
    """``[faults] plant``: each text in the grammar of :func:`plant_model.faults.parse`."""
    plant = []
    for i, text in enumerate(v["plant"]):
        try:
            plant.append(parse_plant_fault(text))
        except ModelError as exc:
            raise ScenarioError(f"{v.source}: [faults] plant[{i}]: {exc}") from None
    return {"faults": FaultSettings(plant=tuple(plant))}


def _check_shear_test(v: SectionValues) -> None:
    """All four keys or none; and loci the fit accepts (its rules, worded with the keys and values)."""
    if not v.any_given():
        return
    for key in _SHEAR_TEST_KEYS.values():
        if not v.given(key):
            spec = SECTIONS["powder.shear_test"].keys[key]
            raise v.error(
                key,
                f"is missing: it must be {spec.expected(plural=True)} (a shear test needs all four keys)",
            )
    args = [v[key] for key in _SHEAR_TEST_KEYS.values()]
    try:
        check_yield_loci(*args)
    except ShearTestError as exc:
        raise _shear_test_error(v, exc) from exc


def _shear_test_error(v: SectionValues, exc: ShearTestError) -> ScenarioError:
    key = _SHEAR_TEST_KEYS.get(exc.argument, "pre_shear_normal_stress")
    rule = exc.rule
    for argument, name in _SHEAR_TEST_KEYS.items():
        rule = rule.replace(argument, name)
    if exc.locus is None:
        return v.error(key, f"{rule}, got {v.shown(key)}")
    written = v.raw(key)[exc.locus]
    return v.error(f"{key} locus {exc.locus + 1}", f"{rule}, got {show_value(written)}")


def _fit_shear_test(v: SectionValues) -> YieldLocusFit | None:
    if not v.any_given():
        return None
    try:
        return fit_yield_loci(*(v[key] for key in _SHEAR_TEST_KEYS.values()))
    except ShearTestError as exc:
        raise _shear_test_error(v, exc) from exc


def _check_particle_density(v: SectionValues) -> None:
    """ρ_b = ρ_s·(1 − ε) within :data:`~plant_model.materials.DENSITY_TOLERANCE` where all three are given."""
    if not (v.given("particle_density") and v.given("bulk_density") and v.given("porosity")):
        return
    rho_s, eps, rho_b = v["particle_density"], v["porosity"], v["bulk_density"]
    expected = rho_s * (1.0 - eps)
    if abs(rho_b / expected - 1.0) > DENSITY_TOLERANCE:
        raise v.error(
            "bulk_density",
            f"must equal particle_density·(1 − porosity) = {v.shown('particle_density')}·(1 − {eps:g}) = "
            f"{v.in_unit_of('bulk_density', expected)} within {DENSITY_TOLERANCE:.1%}, "
            f"got {v.shown('bulk_density')} ({rho_b / expected - 1.0:+.1%})",
        )


def _build_powder(v: SectionValues) -> dict[str, object]:
    """[powder], with φ_i, φ_st and σ0 from [powder.shear_test] where it is given (never both)."""
    shear = v.subsection("shear_test")
    fit = _fit_shear_test(shear)
    derived: dict[str, float] = {}
    for key, field in _DERIVED_BY_SHEAR_TEST.items():
        if fit is not None:
            if v.given(key):
                raise v.error(
                    key,
                    f"must not be given together with [powder.shear_test], which derives it, "
                    f"got {key} = {v.shown(key)} and a shear test of {fit.n_loci} yield loci",
                )
            derived[key] = getattr(fit, field)
        elif not v.given(key):
            raise v.error(
                key,
                f"is missing: it must be {SECTIONS['powder'].keys[key].expected()} "
                "(or give [powder.shear_test] to derive it from yield loci)",
            )
        else:
            derived[key] = v[key]
    return {
        "powder": Powder(
            bulk_density_kg_m3=v["bulk_density"],
            porosity=v["porosity"],
            permeation_size_m=v["permeation_size"],
            internal_friction_angle_rad=derived["internal_friction_angle"],
            stationary_friction_angle_rad=derived["stationary_friction_angle"],
            wall_friction_angle_rad=v["wall_friction_angle"],
            tensile_strength_pa=derived["tensile_strength"],
            flow_factor=v["flow_factor"],
            effective_friction_angle_rad=v["effective_friction_angle"],
            particle_density_kg_m3=v["particle_density"],
            plane_flow_factor=v["plane_flow_factor"],
        ),
        "primary_particle_size_m": v["primary_particle_size"],
        "shear_test": fit,
    }


# --------------------------------------------------------------------------- [uncertainty]


def _uncertainty_keys() -> dict[str, Key]:
    keys = {
        "samples": Key(
            INTEGER,
            default=100,
            rule=Rule(lambda n: 1 <= n <= 100_000, "must be in [1, 100000]"),
            example="100",
        ),
        "seed": Key(INTEGER, default=0, rule=NON_NEGATIVE, example="1"),
        "share": Key(NUMBER, default=0.95, rule=FRACTION, example="0.95"),
        "distribution": Key(CHOICE, default="normal", choices=DISTRIBUTIONS),
        "floor": Key(NUMBER, default=0.25, rule=OPEN_FRACTION, example="0.25"),
    }
    for name, parameter in UNCERTAIN_PARAMETERS.items():
        keys[name] = (
            Key(NUMBER, rule=NON_NEGATIVE, example="0.02")
            if parameter.kind == NUMBER
            else Key(TEXT, example='"15 %"')
        )
    return keys


def _parse_spread(v: SectionValues, name: str) -> ParameterSpread:
    """The spread of ``name`` as written: "15 %" (relative), "3 um" (absolute), or a bare number."""
    kind = UNCERTAIN_PARAMETERS[name].kind
    written = v[name]
    if kind == NUMBER:
        return ParameterSpread(name, float(written), relative=False)
    match = PERCENT.fullmatch(written)
    if match is not None:
        value, relative = float(match.group(1)) / 100.0, True
    else:
        dim = units.DIMENSIONS[kind]
        try:
            value, relative = units.parse(written.strip().lstrip("±").strip(), kind).si, False
        except QuantityError:
            raise v.error(
                name,
                f'must be a relative spread such as "15 %" or {dim.with_article} such as "{dim.example}", '
                f"got {describe_value(written)}",
            ) from None
    if not (math.isfinite(value) and value >= 0.0):
        raise v.error(name, f"must be a spread >= 0, got {v.shown(name)}")
    return ParameterSpread(name, value, relative)


def _uncertainty_spreads(v: SectionValues) -> tuple[ParameterSpread, ...]:
    return tuple(_parse_spread(v, name) for name in UNCERTAIN_PARAMETERS if v.given(name))


def _check_uncertainty(v: SectionValues) -> None:
    spreads = _uncertainty_spreads(v)
    others = [k for k in ("samples", "seed", "share", "distribution", "floor") if v.given(k)]
    if others and not spreads:
        raise ScenarioError(
            f"{v.where()} needs at least one parameter spread ({', '.join(UNCERTAIN_PARAMETERS)}), "
            f"got only {', '.join(others)}"
        )


def _build_uncertainty(v: SectionValues) -> dict[str, object]:
    spreads = _uncertainty_spreads(v)
    if not spreads:
        return {"uncertainty": None}
    return {
        "uncertainty": UncertaintySettings(
            spreads=spreads,
            samples=v["samples"],
            seed=v["seed"],
            share=v["share"],
            distribution=v["distribution"],
            floor=v["floor"],
        )
    }


_POROSITY = Rule(
    lambda x: 1 - MAX_PACKING_DENSITY < x < 1,
    f"must be in (1 - 0.95^3, 1) = ({1 - MAX_PACKING_DENSITY:.6g}, 1) for Eq. 12",
)

_EFFECTIVE_ANGLE = Rule(
    lambda x: MIN_EFFECTIVE_FRICTION_ANGLE_RAD <= x < math.pi / 2,
    "must be in [19.47 deg, 90 deg) for Jenike's conical mass-flow limit (sin φ_e >= 1/3)",
)

#: The root of a scenario file: its keys other than sections.
ROOT_KEYS: Mapping[str, Key] = {
    "name": Key(TEXT, required=True, rule=NON_EMPTY, example='"Rig A, 160 mm gap"')
}

#: The schema of a scenario file, one :class:`Section` per TOML table, checked in this order.
SECTIONS: dict[str, Section] = {
    "silo": Section(
        keys={"fill_volume": Key("volume", required=True, rule=POSITIVE)},
        build=lambda v: {"fill_volume_m3": v["fill_volume"]},
    ),
    "hopper": Section(
        keys={
            "diameter": Key("length", required=True, rule=POSITIVE),
            "gap_width": Key("length", required=True, rule=POSITIVE),
            "outlet_width": Key("length", required=True, rule=POSITIVE),
            "half_angle": Key("angle", required=True, rule=ACUTE_ANGLE),
            "volume_below_gap": Key("volume", rule=POSITIVE),
            "outlet_when_idle": Key(CHOICE, default="keeps_flowing", choices=OUTLET_IDLE_BEHAVIOURS),
        },
        checks=(_check_hopper_widths,),
        build=lambda v: {
            "hopper": HopperGeometry(
                diameter_m=v["diameter"],
                gap_width_m=v["gap_width"],
                outlet_width_m=v["outlet_width"],
                half_angle_rad=v["half_angle"],
                volume_below_gap_m3=v["volume_below_gap"],
            ),
            "outlet_when_idle": v["outlet_when_idle"],
        },
    ),
    "powder": Section(
        keys={
            "bulk_density": Key("density", required=True, rule=POSITIVE),
            "porosity": Key(NUMBER, required=True, rule=_POROSITY, example="0.722"),
            "permeation_size": Key("length", required=True, rule=POSITIVE),
            "primary_particle_size": Key("length", rule=POSITIVE),
            "internal_friction_angle": Key("angle", rule=ACUTE_ANGLE),  # or [powder.shear_test]
            "stationary_friction_angle": Key("angle", rule=ACUTE_ANGLE),  # or [powder.shear_test]
            "wall_friction_angle": Key("angle", required=True, rule=ACUTE_ANGLE),
            "effective_friction_angle": Key("angle", rule=_EFFECTIVE_ANGLE),
            "tensile_strength": Key("pressure", rule=NON_NEGATIVE),  # or [powder.shear_test]
            "flow_factor": Key(
                NUMBER, required=True, rule=Rule(lambda x: x >= 1, "must be >= 1"), example="1.35"
            ),
            "plane_flow_factor": Key(NUMBER, rule=Rule(lambda x: x >= 1, "must be >= 1"), example="1.5"),
            "particle_density": Key("density", rule=POSITIVE),
        },
        checks=(_check_particle_density,),
        build=_build_powder,
    ),
    "powder.shear_test": Section(
        keys={
            "pre_shear_normal_stress": Key("pressure", many=True, rule=POSITIVE),
            "pre_shear_shear_stress": Key("pressure", many=True, rule=POSITIVE),
            "normal_stress": Key("pressure", many=True, rows="locus", rule=NON_NEGATIVE),
            "shear_stress": Key("pressure", many=True, rows="locus", rule=POSITIVE),
        },
        required=False,
        checks=(_check_shear_test,),
        build=lambda v: {},  # [powder] builds from it
    ),
    "air": Section(
        keys={
            "density": Key("density", default="1.2 kg/m^3", rule=POSITIVE),
            "viscosity": Key("viscosity", default="1.8e-5 Pa*s", rule=POSITIVE),
        },
        required=False,
        build=lambda v: {"air": Fluid(density_kg_m3=v["density"], viscosity_pa_s=v["viscosity"])},
    ),
    "vibration": Section(
        keys={
            "k_inf": Key(NUMBER, default=0.06, rule=UNIT_INTERVAL, example="0.06"),
            "v_c": Key("velocity", default="0.05 m/s", rule=POSITIVE),
            "table_peak_velocity": Key("velocity", many=True, rule=NON_NEGATIVE),
            "table_wedge_b_min": Key("length", many=True, rule=POSITIVE),
            "calibrated_at": Key("velocity", default=f"{CALIBRATION_PEAK_VELOCITY_M_S!r} m/s", rule=POSITIVE),
        },
        required=False,
        checks=(_check_vibration_table,),
        build=lambda v: {
            "vibration": VibrationCurve(
                k_inf=v["k_inf"],
                v_c=v["v_c"],
                table_peak_velocity_m_s=v["table_peak_velocity"],
                table_wedge_b_min_m=v["table_wedge_b_min"],
                calibrated_at_peak_velocity_m_s=v["calibrated_at"],
            )
        },
    ),
    "drive": Section(
        keys={
            "frequency": Key("frequency", required=True, rule=POSITIVE),
            "amplitude": Key("length", rule=POSITIVE),
            "static_moment": Key("static_moment", rule=POSITIVE),
            "vibrating_mass": Key("mass", rule=POSITIVE),
            "ramp_up": Key("time", default="0 s", rule=NON_NEGATIVE),
            "ramp_down": Key("time", default="0 s", rule=NON_NEGATIVE),
        },
        checks=(_check_drive_amplitude,),
        build=_build_drive,
    ),
    "control": Section(
        keys={
            "psi_max": Key(NUMBER, default=0.8, rule=FRACTION, example="0.8"),
            "mode": Key(CHOICE, default="schedule", choices=CONTROL_MODES),
            "t_op": Key("time", rule=POSITIVE),
            "t_idle": Key("time", rule=NON_NEGATIVE),
            "psi_high": Key(NUMBER, rule=FRACTION, example="0.8"),
            "psi_low": Key(
                NUMBER, default=0.1, rule=Rule(lambda x: 0 <= x < 1, "must be in [0, 1)"), example="0.1"
            ),
            # mode = "adaptive" (pulsectl.control.adaptive.AdaptiveSettings)
            "margin": Key(NUMBER, default=0.05, rule=Rule(lambda x: 0 <= x < 0.5, "must be in [0, 0.5)")),
            "margin_sigmas": Key(NUMBER, default=3.0, rule=NON_NEGATIVE, example="3"),
            "learning_cycles": Key(
                INTEGER, default=2, rule=Rule(lambda x: 1 <= x <= 100, "must be in [1, 100]")
            ),
            "initial_uncertainty": Key(NUMBER, default=0.3, rule=OPEN_FRACTION, example="0.3"),
            "rate_noise": Key(NUMBER, default=1e-3, rule=POSITIVE, example="0.001"),
            "falling_threshold": Key(NUMBER, default=0.2, rule=OPEN_FRACTION, example="0.2"),
            "load_cell_period": Key("time", default="1 s", rule=POSITIVE),
            "flat_window": Key("time", default="20 s", rule=POSITIVE),
        },
        required=False,
        checks=(_check_control,),
        build=lambda v: {
            "control": ControlSettings(
                psi_max=v["psi_max"],
                mode=v["mode"],
                t_op_s=v["t_op"],
                t_idle_s=v["t_idle"],
                psi_high=v["psi_high"],
                psi_low=v["psi_low"],
                adaptive=_adaptive_settings(v) if v["mode"] == "adaptive" else None,
            )
        },
    ),
    "sensors": Section(
        keys={
            "level_switches": Key(NUMBER, default=[], many=True, rule=OPEN_FRACTION),
            "mass_noise": Key("mass", default="0 kg", rule=NON_NEGATIVE),
            "level_noise": Key(NUMBER, default=0.0, rule=NON_NEGATIVE, example="0.01"),
            "mass_resolution": Key("mass", default="0 kg", rule=NON_NEGATIVE),
            "level_resolution": Key(NUMBER, default=0.0, rule=NON_NEGATIVE, example="0.01"),
            "seed": Key(INTEGER, default=0, rule=NON_NEGATIVE, example="0"),
            "level_probe": Key(BOOLEAN, default=True),
            "hopper_load_cells": Key(BOOLEAN, default=False),
            "hopper_mass_noise": Key("mass", rule=NON_NEGATIVE),  # default: mass_noise
            "hopper_mass_resolution": Key("mass", rule=NON_NEGATIVE),  # default: mass_resolution
        },
        required=False,
        checks=(_check_sensors,),
        build=_build_sensors,
    ),
    "consolidation": Section(
        keys={
            "model": Key(CHOICE, default="none", choices=CONSOLIDATION_MODELS),
            "exposure_time": Key("time", default="10 s", rule=POSITIVE),
            "outlet_flow_factor": Key(NUMBER, default=0.5, rule=FRACTION, example="0.5"),
        },
        required=False,
        build=lambda v: {
            "consolidation": ConsolidationSettings(
                model=v["model"],
                exposure_time_s=v["exposure_time"],
                outlet_flow_factor=v["outlet_flow_factor"],
            )
        },
    ),
    "can": Section(
        keys={
            "command_timeout": Key("time", default="60 ms", rule=POSITIVE),
            "status_timeout": Key("time", default="100 ms", rule=POSITIVE),
            "startup_timeout": Key("time", default="10 s", rule=POSITIVE),
            "sensor_timeout": Key("time", rule=POSITIVE),
            "faults": Key(TEXT, many=True, default=[], example='"DriveCommand:drop@10-12"'),
            "fault_seed": Key(INTEGER, default=0),
        },
        required=False,
        build=lambda v: {
            "can": CanSettings(
                command_timeout_s=v["command_timeout"],
                status_timeout_s=v["status_timeout"],
                startup_timeout_s=v["startup_timeout"],
                sensor_timeout_s=v["sensor_timeout"],
                faults=tuple(v["faults"]),
                fault_seed=v["fault_seed"],
            )
        },
    ),
    "faults": Section(
        keys={"plant": Key(TEXT, many=True, default=[], example='"level_switch:stuck_off@600"')},
        required=False,
        build=_build_faults,
    ),
    "simulation": Section(
        keys={
            "until": Key("time", rule=POSITIVE),
            "sample_interval": Key("time", default="1 s", rule=POSITIVE),
        },
        required=False,
        build=lambda v: {
            "simulation": SimulationSettings(until_s=v["until"], sample_interval_s=v["sample_interval"])
        },
    ),
    "uncertainty": Section(
        keys=_uncertainty_keys(),
        required=False,
        checks=(_check_uncertainty,),
        build=_build_uncertainty,
    ),
}


# --------------------------------------------------------------------------- [truth]

#: The sections whose keys ``[truth]`` overrides for the plant alone: ``[truth.powder]`` holds keys
#: of ``[powder]``, with their units and rules, and so on. The loader parses each key there against
#: its nominal section's table, then the nominal file with the truth's keys put in, with every rule.
TRUTH_SECTIONS = ("powder", "vibration", "hopper", "drive")

#: Keys that stand for one another (a rule of their section forbids giving both groups): a truth
#: that gives a key of one group replaces the nominal file's keys of the other.
TRUTH_ALTERNATIVES: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "drive": (("amplitude",), ("static_moment", "vibrating_mass")),
    "vibration": (("k_inf", "v_c"), ("table_peak_velocity", "table_wedge_b_min")),
    "powder": (tuple(_DERIVED_BY_SHEAR_TEST), ("shear_test",)),
}


def _truth_section(name: str) -> Section:
    """``[truth.NAME]``: the keys of ``[NAME]``, none required and none defaulted (an absent key is
    the nominal one); the rules between keys are checked on the nominal file with the truth put in."""
    keys = {
        key: dataclasses.replace(spec, required=False, default=None)
        for key, spec in SECTIONS[name].keys.items()
    }
    return Section(keys=keys, build=lambda v: {}, required=False)


SECTIONS["truth"] = Section(keys={}, build=lambda v: {}, required=False)
SECTIONS.update({f"truth.{name}": _truth_section(name) for name in TRUTH_SECTIONS})
