"""A scenario to the objects that do the work: the closed-form design, the plant, the controller.

Every mapping from a :class:`~pulsectl.scenario.settings.Scenario` to :mod:`plant_model` and to the
controller is written here once: :func:`design_scenario` (the closed form),
:func:`plant_config` (the event-driven plant), :func:`plant_inputs` (what the cycle
evaluators need, derived from the plant's configuration), :func:`schedule_times` and
:func:`make_controller` (the pulse controller of ``[control]``), and :func:`default_horizon_s`.

Model mismatch (``[truth]``) is decided here too, once: :func:`plant_scenario` is the
scenario the simulated plant runs on (the truth where there is one), and only
:func:`plant_config` and :func:`true_design` use it. The design, the controller and the
cycle evaluators of tuning (:func:`plant_inputs`) take the nominal scenario, as a plant's
engineer would: they know the lab sheet, not the powder.
"""

from __future__ import annotations

import math

import numpy as np

from plant_model.design import HopperDesign, design_hopper
from plant_model.faults import PlantFault
from plant_model.plant import PlantConfig, PlantInputs
from pulsectl.control import modes
from pulsectl.control.adaptive import AdaptiveController, NominalModel
from pulsectl.control.contract import Controller
from pulsectl.scenario.budget import HORIZON_FACTOR, MIN_HORIZON_S
from pulsectl.scenario.settings import Scenario


def design_scenario(scenario: Scenario) -> HopperDesign:
    """Both bottlenecks and the Ψ_max schedule of a scenario at its configured vibration."""
    return design_hopper(
        scenario.hopper,
        scenario.powder,
        peak_velocity_m_s=scenario.drive.peak_velocity_m_s,
        vibration=scenario.vibration,
        air=scenario.air,
        psi_max=scenario.control.psi_max,
        silo_fill_volume_m3=scenario.fill_volume_m3,
        outlet_when_idle=scenario.outlet_when_idle,
        shear_test=scenario.shear_test,
    )


def plant_scenario(scenario: Scenario) -> Scenario:
    """The scenario the simulated plant runs on: its ``[truth]`` where it has one, else itself."""
    return scenario.truth if scenario.truth is not None else scenario


def true_design(scenario: Scenario) -> HopperDesign | None:
    """The closed-form design of the plant's truth (what a controller that knew it would run); None
    without a ``[truth]``."""
    return None if scenario.truth is None else design_scenario(scenario.truth)


def plant_config(scenario: Scenario, *, watch_levels: tuple[float, ...] = ()) -> PlantConfig:
    """The simulated plant of a scenario: built from :func:`plant_scenario`, the truth where given,
    with the scenario's ``[faults] plant`` (the user's test, not the powder: the nominal file's)."""
    return _plant_config_of(plant_scenario(scenario), watch_levels, scenario.faults.plant)


def _plant_config_of(
    s: Scenario, watch_levels: tuple[float, ...] = (), faults: tuple[PlantFault, ...] = ()
) -> PlantConfig:
    return PlantConfig(
        hopper=s.hopper,
        powder=s.powder,
        drive=s.drive,
        fill_mass_kg=s.initial_mass_kg,
        air=s.air,
        vibration=s.vibration,
        outlet_when_idle=s.outlet_when_idle,
        sensors=s.sensors,
        consolidation=s.consolidation,
        psi_max=s.control.psi_max,
        watch_levels=watch_levels,
        faults=faults,
    )


def schedule_times(scenario: Scenario, design: HopperDesign) -> tuple[float | None, float | None]:
    """(t_op, t_idle) of schedule mode: the scenario's, or Eqs. 33-34 at psi_max.

    Eqs. 33-34 as written, also where they do not hold (``design.schedule_applies``
    False): the run then shows what that timer does, and the summary says why it fails.
    """
    c = scenario.control
    if c.t_op_s is not None:
        return c.t_op_s, c.t_idle_s
    t_op, t_idle = design.eqs_33_34_t_op_s, design.eqs_33_34_t_idle_s
    return t_op, ((t_idle if t_idle is not None else math.inf) if t_op is not None else None)


def make_controller(scenario: Scenario, design: HopperDesign) -> Controller:
    """The controller a scenario's ``[control]`` asks for (from the nominal scenario, never a truth),
    made by its mode's factory in :data:`pulsectl.control.modes.MODES`."""
    return modes.make(scenario.control.mode, ModeInputs(scenario, design))


class ModeInputs:
    """What a mode's factory gets of a scenario (:class:`pulsectl.control.modes.ModeSetup`)."""

    def __init__(self, scenario: Scenario, design: HopperDesign | None = None) -> None:
        self.scenario = scenario
        self._design = design

    @property
    def design(self) -> HopperDesign:
        if self._design is None:
            self._design = design_scenario(self.scenario)
        return self._design

    def schedule_times(self) -> tuple[float | None, float | None]:
        return schedule_times(self.scenario, self.design)

    def nominal_model(self) -> NominalModel:
        return nominal_model(self.scenario)

    def max_fill_s(self) -> float | None:
        return _max_fill_s(self.scenario)

    def max_drain_s(self) -> float | None:
        return _max_drain_s(self.scenario)


#: A level-mode operation longer than this many nominal fills from empty to full means a switch
#: that does not rise: the truths' spread of the volume and flows (±30 %) fits well inside it.
FILL_TIME_FACTOR = 1.5


def _max_drain_s(scenario: Scenario) -> float | None:
    """The longest a full volume takes to drain, idle: FILL_TIME_FACTOR nominal drains at ṁ_II,
    plus the ramp-down and the slack; None where the outlet stops while idle (it may hold powder)."""
    from pulsectl.control.controller import DRIVE_SLACK_S

    if scenario.outlet_when_idle != "keeps_flowing":
        return None
    flows = plant_inputs(scenario).flow_model()
    q2 = float(flows.outlet_flow(0.0))
    if not q2 > 0.0:
        return None
    return FILL_TIME_FACTOR * flows.capacity_kg / q2 + scenario.drive.ramp_down_s + DRIVE_SLACK_S


def _max_fill_s(scenario: Scenario) -> float | None:
    """The longest a fill of the volume from empty to full may take: FILL_TIME_FACTOR nominal fills
    (at ṁ_I − ṁ_II of the running frequency) plus the ramp-up and the drive's slack; None where
    the nominal gap cannot fill the volume (ṁ_I <= ṁ_II)."""
    from pulsectl.control.controller import DRIVE_SLACK_S

    flows = plant_inputs(scenario).flow_model()
    f = scenario.drive.frequency_hz
    net = float(flows.gap_flow(f)) - float(flows.outlet_flow(f))
    if not net > 0.0:
        return None
    return FILL_TIME_FACTOR * flows.capacity_kg / net + scenario.drive.ramp_up_s + DRIVE_SLACK_S


def nominal_model(scenario: Scenario) -> NominalModel:
    """What the adaptive controller believes of the plant: drive, volume, ṁ_I(f), ṁ_II and sensors."""
    flows = plant_inputs(scenario).flow_model()
    drive, sensors = scenario.drive, scenario.sensors
    f = np.linspace(0.0, drive.frequency_hz, 801)
    return NominalModel(
        frequency_hz=drive.frequency_hz,
        ramp_up_s=drive.ramp_up_s,
        ramp_down_s=drive.ramp_down_s,
        capacity_kg=flows.capacity_kg,
        outlet_flow_kg_s=float(flows.outlet_flow(drive.frequency_hz)),
        frequency_table_hz=f,
        gap_flow_table_kg_s=np.asarray(flows.gap_flow(f), dtype=float),
        level_switches=tuple(sensors.level_switches),
        mass_noise_kg=sensors.mass_noise_kg,
        mass_resolution_kg=sensors.mass_resolution_kg,
        capacity_range=capacity_range(scenario),
    )


#: The spreads that move the volume's capacity ρ_b·V.
_CAPACITY_SPREADS = ("bulk_density", "volume_below_gap")


def capacity_range(scenario: Scenario) -> tuple[float, float] | None:
    """The range of the true capacity ρ_b·V that ``[uncertainty]`` allows, as shares of the nominal.

    A normal spread: 1 ± 3σ, σ the hypot of the relative spreads of bulk_density and
    volume_below_gap (first order of the product), and not below the product of the draws'
    floors; a uniform: the product of (1 ± half-width), each low end at least the floor. (1, 1)
    where neither is spread (the capacity is known); None without an [uncertainty] section.
    """
    from pulsectl.scenario.settings import UNCERTAIN_PARAMETERS

    u = scenario.uncertainty
    if u is None:
        return None
    shares = []
    for spread in u.spreads:
        if spread.name not in _CAPACITY_SPREADS:
            continue
        p = UNCERTAIN_PARAMETERS[spread.name]
        x0 = abs(float(getattr(getattr(scenario, p.section), p.nominal or p.field)))
        shares.append(spread.spread if spread.relative else spread.spread / x0)
    if not shares:
        return (1.0, 1.0)
    floor = u.floor ** len(shares)
    if u.distribution == "uniform":
        low = math.prod(max(1.0 - r, u.floor) for r in shares)
        return (low, math.prod(1.0 + r for r in shares))
    sigma = math.hypot(*shares)
    return (min(max(1.0 - 3.0 * sigma, floor), 1.0), 1.0 + 3.0 * sigma)


def make_adaptive_controller(scenario: Scenario) -> AdaptiveController:
    """``[control] mode = "adaptive"`` on the nominal model; a one-line ScenarioError if it cannot run."""
    return modes.make("adaptive", ModeInputs(scenario))  # type: ignore[return-value]


def default_horizon_s(design: HopperDesign) -> float:
    """Where a run without ``until`` stops if the silo never empties."""
    if design.eq23_silo_discharge_time_s is None:
        return MIN_HORIZON_S
    return max(HORIZON_FACTOR * design.eq23_silo_discharge_time_s, MIN_HORIZON_S)


def plant_inputs(scenario: Scenario) -> PlantInputs:
    """What the cycle evaluators need of a scenario: the inputs of its plant, on the nominal values
    (tuning searches with the model it has, never with the ``[truth]``)."""
    return _plant_config_of(scenario).inputs()
