"""The FMU's variables: what an importer sets, reads and tunes, with units, from one scenario.

The one table of the FMU's interface: :func:`interface_of` gives the inputs (the drive's run
request, target frequency and fault reset), the outputs (Ψ, the three masses, ṁ_I and ṁ_II, the
drive's frequency and state, the gap's bridged flag, and the sensors the scenario's ``[sensors]``
has) and the parameters (the scenario keys a user tunes, :data:`PARAMETERS`), each with its FMI
type, causality, variability, unit and start value. The slave registers them, the stepper reads
the outputs through them, the tests check the modelDescription.xml against them.

Units are SI, as FMI expects; each is declared once in :data:`UNITS` with its base-unit exponents.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from plant_model.plant import DRIVE_STATES, HopperPlant, Observation
from pulsectl.scenario.adapters import plant_config
from pulsectl.scenario.settings import Scenario

#: ``drive.state`` as an Integer: 0 off, 1 accelerating, 2 running, 3 decelerating, 4 fault (the
#: plant's order, which is also DS_State's in the DBC).
DRIVE_STATE_CODES = {state: code for code, state in enumerate(DRIVE_STATES)}

#: The units of the FMU's variables and their SI base-unit exponents (modelDescription's UnitDefinitions).
UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "m3": {"m": 3},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "kg": {"kg": 1},
    "kg/s": {"kg": 1, "s": -1},
}

#: Read an output from the plant and the observation of the same instant.
Reader = Callable[[HopperPlant, Observation], Any]


@dataclass(frozen=True)
class Variable:
    """One FMI scalar variable.

    ``type`` is ``Real``, ``Integer`` or ``Boolean``; ``causality`` ``parameter``, ``input`` or
    ``output``; ``variability`` ``fixed`` (parameters), ``discrete`` or ``continuous``. Parameters
    and inputs have a start value (``initial="exact"``, implicit for inputs); outputs are computed
    (``"calculated"``).
    ``key`` is the scenario key a parameter sets (``hopper.gap_width``), ``file_unit`` the unit
    its SI value is written in for the scenario loader; ``read`` gives an output's value.
    """

    name: str
    type: str
    causality: str
    variability: str
    description: str
    unit: str | None = None
    start: Any = None
    minimum: float | None = None
    maximum: float | None = None
    key: str | None = None
    file_unit: str | None = None
    read: Reader | None = None

    @property
    def initial(self) -> str | None:
        """FMI's ``initial``: none for an input (FMI 2.0 allows none there; it is exact)."""
        return {"output": "calculated", "parameter": "exact"}.get(self.causality)


@dataclass(frozen=True)
class ScenarioParameter:
    """A scenario key exposed as an FMI parameter: its SI unit, how the loader reads it, its value."""

    key: str
    unit: str | None
    file_unit: str | None
    value: Callable[[Scenario], float]
    description: str
    minimum: float | None = None
    maximum: float | None = None
    #: Exposed only where the scenario's file gives the key (``drive.amplitude``: a file may give the
    #: unbalance instead, and both at once is an error).
    only_where_given: bool = False


#: The scenario keys an FMU user tunes, as FMI parameters (variability fixed: set before initialization).
PARAMETERS = (
    ScenarioParameter("silo.fill_volume", "m3", "m^3", lambda s: s.fill_volume_m3, "used silo volume", 0.0),
    ScenarioParameter("hopper.gap_width", "m", "m", lambda s: s.hopper.gap_width_m, "annular gap b_gap", 0.0),
    ScenarioParameter(
        "hopper.outlet_width", "m", "m", lambda s: s.hopper.outlet_width_m, "outlet width b_outlet", 0.0
    ),
    ScenarioParameter(
        "hopper.volume_below_gap",
        "m3",
        "m^3",
        lambda s: s.hopper.hopper_volume_m3,
        "V_hopper of Eq. 32, the volume below the gap (start: the file's, or the frustum)",
        0.0,
    ),
    ScenarioParameter(
        "drive.amplitude",
        "m",
        "m",
        lambda s: s.drive.amplitude_m,
        "vibration amplitude A",
        0.0,
        only_where_given=True,
    ),
    ScenarioParameter(
        "drive.ramp_up",
        "s",
        "s",
        lambda s: s.drive.ramp_up_s,
        "drive ramp from 0 to the nominal frequency",
        0.0,
    ),
    ScenarioParameter(
        "drive.ramp_down",
        "s",
        "s",
        lambda s: s.drive.ramp_down_s,
        "drive ramp from the nominal frequency to 0",
        0.0,
    ),
    ScenarioParameter(
        "control.psi_max",
        None,
        None,
        lambda s: s.control.psi_max,
        "Ψ_max: above it vibration counts as consolidating exposure (dimensionless)",
        0.0,
        1.0,
    ),
)

#: The inputs' names.
RUN, FREQUENCY_SETPOINT, FAULT_RESET = "drive.run", "drive.frequency_setpoint", "drive.fault_reset"


@dataclass(frozen=True)
class FmuInterface:
    """The variables of one scenario's FMU, in value-reference order: parameters, inputs, outputs."""

    parameters: tuple[Variable, ...]
    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]

    @property
    def variables(self) -> tuple[Variable, ...]:
        return (*self.parameters, *self.inputs, *self.outputs)


def interface_of(scenario: Scenario) -> FmuInterface:
    """The FMU's variables for ``scenario``: its tunable keys, the drive's inputs, its outputs and sensors.

    >>> from pulsectl.scenario import load_scenario
    >>> fmu = interface_of(load_scenario("scenarios/rig_a_gap160.toml"))
    >>> [v.name for v in fmu.inputs]
    ['drive.run', 'drive.frequency_setpoint', 'drive.fault_reset']
    >>> next(v for v in fmu.parameters if v.name == "hopper.gap_width").start
    0.16
    """
    return FmuInterface(_parameters(scenario), _inputs(scenario), _outputs(scenario))


def _parameters(scenario: Scenario) -> tuple[Variable, ...]:
    out = []
    for p in PARAMETERS:
        section, _, key = p.key.rpartition(".")
        table = scenario.raw.get(section)
        if p.only_where_given and not (isinstance(table, dict) and key in table):
            continue
        out.append(
            Variable(
                p.key,
                "Real",
                "parameter",
                "fixed",
                f"[{section}] {key}: {p.description}",
                p.unit,
                start=float(p.value(scenario)),
                minimum=p.minimum,
                maximum=p.maximum,
                key=p.key,
                file_unit=p.file_unit,
            )
        )
    return tuple(out)


def _inputs(scenario: Scenario) -> tuple[Variable, ...]:
    return (
        Variable(
            RUN,
            "Boolean",
            "input",
            "discrete",
            "run request: true runs the drive, false ramps it to stop",
            start=False,
        ),
        Variable(
            FREQUENCY_SETPOINT,
            "Real",
            "input",
            "discrete",
            "target running frequency of the unbalanced motor (taken while drive.run is true)",
            "Hz",
            start=scenario.drive.frequency_hz,
            minimum=0.0,
        ),
        Variable(
            FAULT_RESET,
            "Boolean",
            "input",
            "discrete",
            "a rising edge clears a latched drive fault; the drive then starts on a rising edge of drive.run",
            start=False,
        ),
    )


def _outputs(scenario: Scenario) -> tuple[Variable, ...]:
    sensors = plant_config(scenario).sensors
    out = [
        _out(
            "psi",
            "Real",
            "continuous",
            "filling degree Ψ of the volume below the gap (dimensionless)",
            None,
            lambda p, o: p.psi,
        ),
        _out(
            "psi_run_peak",
            "Real",
            "continuous",
            "highest Ψ since the last run request after a stop: this cycle's peak so far (dimensionless)",
            None,
            lambda p, o: (p.run_peaks_psi() or [p.psi])[-1],
        ),
        _out("silo_mass", "Real", "continuous", "powder in the silo", "kg", lambda p, o: p.silo_kg),
        _out(
            "hopper_mass",
            "Real",
            "continuous",
            "powder in the volume below the gap",
            "kg",
            lambda p, o: p.hopper_kg,
        ),
        _out(
            "discharged_mass",
            "Real",
            "continuous",
            "powder discharged through the outlet",
            "kg",
            lambda p, o: p.discharged_kg,
        ),
        _out(
            "gap_flow",
            "Real",
            "continuous",
            "ṁ_I, mass flow through the annular gap",
            "kg/s",
            lambda p, o: p.current_flows()[0],
        ),
        _out(
            "outlet_flow",
            "Real",
            "continuous",
            "ṁ_II, mass flow through the outlet",
            "kg/s",
            lambda p, o: p.current_flows()[1],
        ),
        _out(
            "drive.frequency",
            "Real",
            "continuous",
            "actual frequency of the drive (it ramps to the target)",
            "Hz",
            lambda p, o: o.frequency_hz,
        ),
        _out(
            "drive.state",
            "Integer",
            "discrete",
            "drive state: " + ", ".join(f"{c} {s}" for s, c in DRIVE_STATE_CODES.items()),
            None,
            lambda p, o: DRIVE_STATE_CODES[o.drive_state],
        ),
        _out(
            "drive.fault_code",
            "Integer",
            "discrete",
            "latched drive fault code, 0 for none",
            None,
            lambda p, o: o.drive_fault,
        ),
        _out(
            "gap_bridged",
            "Boolean",
            "discrete",
            "the annular gap bridges (passes nothing)",
            None,
            lambda p, o: p.gap_bridged,
        ),
        _out(
            "sensors.load_cells",
            "Real",
            "continuous",
            "reading of the silo's load cells: silo plus hopper contents ([sensors] noise and resolution)",
            "kg",
            lambda p, o: o.mass_kg,
        ),
    ]
    if sensors.level_probe:
        out.append(
            _out(
                "sensors.level",
                "Real",
                "continuous",
                "reading of the level probe, Ψ (dimensionless)",
                None,
                lambda p, o: o.level_psi,
            )
        )
    if sensors.hopper_load_cells:
        out.append(
            _out(
                "sensors.hopper_load_cells",
                "Real",
                "continuous",
                "reading of the vibrating hopper's load cells",
                "kg",
                lambda p, o: o.hopper_mass_kg,
            )
        )
    for i, level in enumerate(sensors.level_switches):
        out.append(
            _out(
                f"sensors.level_switch_{i + 1}",
                "Boolean",
                "discrete",
                f"point level switch at Ψ = {level:g}: covered",
                None,
                _switch(i),
            )
        )
    return tuple(out)


def _out(
    name: str, type_: str, variability: str, description: str, unit: str | None, read: Reader
) -> Variable:
    return Variable(name, type_, "output", variability, description, unit, read=read)


def _switch(i: int) -> Reader:
    return lambda p, o: o.switches[i]
