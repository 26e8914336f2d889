"""What a scenario is once loaded: frozen settings objects in SI units, and :class:`Scenario` itself.

The physics objects (hopper, powder, air, vibration, drive, sensors, consolidation) are
:mod:`plant_model`'s; the settings of the controller, the simulation, the CAN nodes and the
uncertainty of tuning are here, each checking its invariants in ``__post_init__``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from plant_model.faults import PlantFault
from plant_model.hopper import HopperGeometry
from plant_model.materials import Fluid, Powder
from plant_model.settings import (
    OUTLET_IDLE_BEHAVIOURS,
    ConsolidationSettings,
    SensorSettings,
)
from plant_model.shear import YieldLocusFit
from plant_model.vibration import Drive, VibrationCurve
from pulsectl.control.adaptive import AdaptiveSettings
from pulsectl.control.modes import MODES
from pulsectl.errors import ScenarioError
from pulsectl.scenario.schema import FRACTION, OPEN_FRACTION

#: How the controller runs the drive: a timed schedule (t_op, t_idle, Eqs. 33-34
#: where not given), on the level Ψ between psi_low and psi_high, continuously, or
#: adaptive (learned from the load cells and a level switch); the names of the registry
#: :data:`pulsectl.control.modes.MODES`, read live (a mode registered later is a choice too).
CONTROL_MODES = MODES.keys()


# --------------------------------------------------------------------------- domain objects


@dataclass(frozen=True)
class ControlSettings:
    """How the pulse controller runs the drive ([control]).

    Parameters
    ----------
    psi_max : float
        Ψ_max of Eqs. 33-34, the filling degree a pulse may reach; in (0, 1].
    mode : str
        One of :data:`CONTROL_MODES`.
    t_op_s, t_idle_s : float or None
        Fixed operation (> 0) and idle (>= 0) times of the schedule, in s; both
        or neither. None: the schedule takes Eqs. 33-34.
    psi_high, psi_low : float
        Level mode: the drive stops at Ψ >= psi_high (default ``psi_max``) and
        starts at Ψ <= psi_low; 0 <= psi_low < psi_high <= 1. Adaptive mode keeps
        Ψ above psi_low.
    adaptive : AdaptiveSettings or None
        Adaptive mode's settings (margin, learning cycles, filter); None outside adaptive mode
        (in adaptive mode, None becomes the defaults at psi_max and psi_low).
    """

    psi_max: float = 0.8
    mode: str = "schedule"
    t_op_s: float | None = None
    t_idle_s: float | None = None
    psi_high: float | None = None
    psi_low: float = 0.1
    adaptive: AdaptiveSettings | None = None

    def __post_init__(self) -> None:
        if not FRACTION.test(self.psi_max):  # the schema's rule of [control] psi_max, the one home of it
            raise ScenarioError(f"psi_max {FRACTION.text}, got {self.psi_max!r}")
        if self.mode not in CONTROL_MODES:
            raise ScenarioError(f"mode must be one of {', '.join(CONTROL_MODES)}, got {self.mode!r}")
        if (self.t_op_s is None) != (self.t_idle_s is None):
            raise ScenarioError(
                f"t_op_s and t_idle_s must be given together, got {self.t_op_s!r}, {self.t_idle_s!r}"
            )
        if self.t_op_s is not None and not (math.isfinite(self.t_op_s) and self.t_op_s > 0.0):
            raise ScenarioError(f"t_op_s must be a finite number > 0, got {self.t_op_s!r}")
        if self.t_idle_s is not None and not (math.isfinite(self.t_idle_s) and self.t_idle_s >= 0.0):
            raise ScenarioError(f"t_idle_s must be a finite number >= 0, got {self.t_idle_s!r}")
        if self.psi_high is None:
            object.__setattr__(self, "psi_high", self.psi_max)
        if not (0.0 <= self.psi_low < 1.0 and 0.0 < self.psi_high <= 1.0) or (
            self.mode == "level" and not self.psi_low < self.psi_high  # the band level mode keeps
        ):
            raise ScenarioError(
                "0 <= psi_low < psi_high <= 1 must hold, "
                f"got psi_low {self.psi_low!r}, psi_high {self.psi_high!r}"
            )
        if self.mode == "adaptive" and self.adaptive is None:
            object.__setattr__(self, "adaptive", AdaptiveSettings(psi_max=self.psi_max, psi_low=self.psi_low))


@dataclass(frozen=True)
class SimulationSettings:
    """How long to simulate and how often to sample ([simulation]).

    Parameters
    ----------
    until_s : float or None
        End of the simulated time, in s, > 0; None runs until the silo is empty.
    sample_interval_s : float
        Interval of the recorded samples, in s; > 0.
    """

    until_s: float | None = None
    sample_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if self.until_s is not None and not (math.isfinite(self.until_s) and self.until_s > 0.0):
            raise ScenarioError(f"until_s must be a finite number > 0, got {self.until_s!r}")
        if not (math.isfinite(self.sample_interval_s) and self.sample_interval_s > 0.0):
            raise ScenarioError(
                f"sample_interval_s must be a finite number > 0, got {self.sample_interval_s!r}"
            )


@dataclass(frozen=True)
class CanSettings:
    """``[can]``: the nodes' safety timeouts and the faults to inject (:mod:`pulsectl.canbus.faults`)."""

    command_timeout_s: float = 0.06
    status_timeout_s: float = 0.1
    startup_timeout_s: float = 10.0
    #: None: a few cycles of the DBC's HopperSensors (the controller node derives it).
    sensor_timeout_s: float | None = None
    faults: tuple[str, ...] = ()
    fault_seed: int = 0


@dataclass(frozen=True)
class FaultSettings:
    """``[faults]``: the plant's own faults to inject (:mod:`plant_model.faults`), parsed."""

    plant: tuple[PlantFault, ...] = ()


@dataclass(frozen=True)
class Scenario:
    """One silo, vibrating hopper, powder, drive and controller, in SI units (see :func:`load_scenario`).

    ``raw`` is the table the scenario was parsed from (a deep copy; with the values of
    :meth:`with_values` written in SI), for files and summaries; it takes no part in ``==``,
    nor does ``parsed``, the loader's values that :meth:`with_values` changes.
    """

    name: str
    source: str
    fill_volume_m3: float
    hopper: HopperGeometry
    outlet_when_idle: str
    powder: Powder
    air: Fluid
    vibration: VibrationCurve
    drive: Drive
    control: ControlSettings
    sensors: SensorSettings
    consolidation: ConsolidationSettings
    simulation: SimulationSettings
    primary_particle_size_m: float | None = None
    raw: dict = field(default_factory=dict, repr=False, compare=False)
    uncertainty: UncertaintySettings | None = None
    can: CanSettings = field(default_factory=CanSettings)
    faults: FaultSettings = field(default_factory=FaultSettings)
    #: φ_i, φ_st and σ0 fitted to [powder.shear_test], which ``powder`` holds; None without one.
    shear_test: YieldLocusFit | None = None
    #: The plant's own scenario where ``[truth]`` overrides keys for the plant alone (the simulated
    #: plant runs on it; the design, the controller and tuning on this one); None without a truth.
    truth: Scenario | None = None
    #: The loader's parsed values by section (``""`` the root), which :meth:`with_values` changes;
    #: empty for a scenario built by hand.
    parsed: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fill_volume_m3) and self.fill_volume_m3 > 0.0):
            raise ScenarioError(
                f"{self.source}: fill_volume_m3 must be a finite number > 0, got {self.fill_volume_m3!r}"
            )
        if self.outlet_when_idle not in OUTLET_IDLE_BEHAVIOURS:
            raise ScenarioError(
                f"{self.source}: outlet_when_idle must be one of {', '.join(OUTLET_IDLE_BEHAVIOURS)}, "
                f"got {self.outlet_when_idle!r}"
            )

    def with_values(self, changes: Mapping[str, object], *, source: str | None = None) -> Scenario:
        """This scenario with keys set to SI values, under the rules of a file's values:
        ``s.with_values({"hopper.gap_width": 0.12})`` (see :func:`pulsectl.scenario.load.with_values`)."""
        from pulsectl.scenario.load import with_values  # the loader builds Scenario: no import at the top

        return with_values(self, changes, source=source)

    @property
    def initial_mass_kg(self) -> float:
        """Mass of powder in the silo at the start, fill volume times bulk density, in kg."""
        return self.fill_volume_m3 * self.powder.bulk_density_kg_m3


# --------------------------------------------------------------------------- [uncertainty]


class UncertainParameter(NamedTuple):
    """Where an uncertain parameter lives: ``section`` is both the scenario's table and the attribute
    of :class:`Scenario` (and of :class:`plant_model.plant.PlantInputs`) holding the object whose
    ``field`` it is; ``kind`` the kind of an absolute spread; ``nominal`` the attribute the nominal
    value is read from where that is not ``field`` (the frustum's default volume)."""

    section: str
    kind: str
    field: str
    nominal: str | None = None


#: The parameters an ``[uncertainty]`` section may vary, the one table the sampling
#: (:mod:`pulsectl.analysis.uncertainty`) and the parameter sets
#: (:func:`pulsectl.analysis.cycles.with_parameters`)
#: derive from. Dimensionless ones take an absolute spread as a bare number; the others a
#: relative spread ("15 %") or an absolute one in their dimension ("3 um").
UNCERTAIN_PARAMETERS: Mapping[str, UncertainParameter] = {
    "permeation_size": UncertainParameter("powder", "length", "permeation_size_m"),
    "porosity": UncertainParameter("powder", "number", "porosity"),
    "bulk_density": UncertainParameter("powder", "density", "bulk_density_kg_m3"),
    "tensile_strength": UncertainParameter("powder", "pressure", "tensile_strength_pa"),
    "k_inf": UncertainParameter("vibration", "number", "k_inf"),
    "v_c": UncertainParameter("vibration", "velocity", "v_c"),
    "volume_below_gap": UncertainParameter("hopper", "volume", "volume_below_gap_m3", "hopper_volume_m3"),
    "amplitude": UncertainParameter("drive", "length", "amplitude_m"),
}
#: Sampling distributions: the spread is the standard deviation of a normal, or
#: the half-width of a uniform, around the nominal value.
DISTRIBUTIONS = ("normal", "uniform")
#: A relative spread as written: "15 %", "±15 %".
PERCENT = re.compile(r"\s*(?:±|\+/-|\+-)?\s*((?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*%\s*")


@dataclass(frozen=True)
class ParameterSpread:
    """The spread of one uncertain parameter (a key of :data:`UNCERTAIN_PARAMETERS`).

    ``spread`` is a fraction of the nominal value where ``relative`` (0.15 for
    "15 %"), else an absolute value in SI units; σ of a normal or the half-width
    of a uniform, as :attr:`UncertaintySettings.distribution` says.
    """

    name: str
    spread: float
    relative: bool

    def __post_init__(self) -> None:
        if self.name not in UNCERTAIN_PARAMETERS:
            raise ScenarioError(
                f"uncertain parameter must be one of {', '.join(UNCERTAIN_PARAMETERS)}, got {self.name!r}"
            )
        if not (math.isfinite(self.spread) and self.spread >= 0.0):
            raise ScenarioError(f"spread of {self.name} must be a finite number >= 0, got {self.spread!r}")


@dataclass(frozen=True)
class UncertaintySettings:
    """Sampled powder and vibration parameters for robust tuning ([uncertainty]).

    Parameters
    ----------
    spreads : tuple of ParameterSpread
        At least one.
    samples : int
        Number of sampled parameter sets, >= 1.
    seed : int
        Seed of the generator; the same seed gives the same samples.
    share : float
        Share of the samples that must keep Ψ <= psi_max, in (0, 1].
    distribution : str
        One of :data:`DISTRIBUTIONS`.
    floor : float
        The lowest value a draw of a parameter with a dimension takes, as a share of its nominal
        value, in (0, 1): a plant far below it (d_eff at 1 %: a discharge 10⁴ times as long) is
        another powder, not an uncertain one.
    """

    spreads: tuple[ParameterSpread, ...]
    samples: int = 100
    seed: int = 0
    share: float = 0.95
    distribution: str = "normal"
    floor: float = 0.25

    def __post_init__(self) -> None:
        if not self.spreads:
            raise ScenarioError("uncertainty needs at least one parameter spread")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 1:
            raise ScenarioError(f"samples must be an integer >= 1, got {self.samples!r}")
        if not FRACTION.test(self.share):
            raise ScenarioError(f"share {FRACTION.text}, got {self.share!r}")
        if not OPEN_FRACTION.test(self.floor):
            raise ScenarioError(f"floor {OPEN_FRACTION.text}, got {self.floor!r}")
        if self.distribution not in DISTRIBUTIONS:
            raise ScenarioError(
                f"distribution must be one of {', '.join(DISTRIBUTIONS)}, got {self.distribution!r}"
            )
