"""The FMI 2.0 co-simulation slave: :class:`HopperSlave`, a pythonfmu ``Fmi2Slave`` on :class:`PlantStepper`.

The FMU's ``resources/`` holds the scenario file and :data:`~pulsectl.fmu.build.BUILD_INFO` (written by
:func:`pulsectl.fmu.build.build_fmu`); the slave loads the scenario from there, so the FMU
stands alone. Its variables are :func:`pulsectl.fmu.interface.interface_of`'s.

pythonfmu turns a Python exception into fmi2Fatal and frees the instance (later calls on it
would crash the host), so nothing an importer sends may raise here: a bad input or parameter
is logged as an fmi2Error message naming the variable and refused (the input keeps its last
valid value), and the next ``fmi2DoStep`` returns fmi2Discard without advancing, until a valid
value is set. The state is plain values (:meth:`PlantStepper.snapshot`), serialised as JSON.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from plant_model.errors import ModelError
from pulsectl import __version__
from pulsectl.errors import PulsectlError
from pulsectl.fmu.build import BUILD_INFO
from pulsectl.fmu.interface import FAULT_RESET, FREQUENCY_SETPOINT, RUN, UNITS, Variable, interface_of
from pulsectl.fmu.stepper import DriveInputs, FmuError, PlantStepper, check_frequency
from pulsectl.scenario.adapters import default_horizon_s, design_scenario
from pulsectl.scenario.load import load_scenario

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}


class HopperSlave(Fmi2Slave):
    """One scenario's hopper plant as an FMI 2.0 co-simulation slave (see the module's notes)."""

    author = "pulsectl"
    license = "MIT"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        resources = Path(_resource_path(self.resources))
        info = json.loads((resources / BUILD_INFO).read_text(encoding="utf-8"))
        self.scenario = load_scenario(resources / info["scenario_file"])
        self.modelName = info["model_identifier"]
        self.version = __version__
        self.description = f"pulsectl hopper plant of {info['source']}: {self.scenario.name}"
        design = design_scenario(self.scenario)
        stop = design.silo_discharge_time_s or default_horizon_s(design)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=float(stop), step_size=0.1)
        self.interface = interface_of(self.scenario)
        self._parameters = {v.name: v.start for v in self.interface.parameters}
        self._inputs = {v.name: v.start for v in self.interface.inputs}
        self._refused: dict[str, str] = {}  # a refused input or parameter: its message
        self._stepper: PlantStepper | None = None
        self._stepper_parameters: dict[str, float] | None = None
        self._start_time_s = 0.0
        self._initialized = False
        self._types = {v.name: v.type for v in self.interface.variables}
        for v in self.interface.variables:
            self.register_variable(self._variable(v), nested=False)

    # -- variables -------------------------------------------------------------

    def _variable(self, v: Variable):
        kind = _TYPES[v.type]
        common = {
            "causality": Fmi2Causality[v.causality],
            "variability": Fmi2Variability[v.variability],
            "initial": None if v.initial is None else Fmi2Initial[v.initial],
            "description": v.description,
        }
        if v.causality == "output":
            return kind(v.name, getter=lambda: self._output(v.name), **common)
        table = self._parameters if v.causality == "parameter" else self._inputs
        return kind(
            v.name,
            start=v.start,
            getter=lambda: table[v.name],
            setter=lambda value: self._set(table, v, value),
            **common,
        )

    def _set(self, table: dict[str, Any], v: Variable, value: Any) -> None:
        if v.causality == "parameter" and self._initialized:
            self.log(
                f"parameter {v.name} is fixed once the initialization has ended; {value!r} refused, "
                f"it stays {table[v.name]!r}",
                Fmi2Status.error,
            )
            return
        if v.causality == "parameter":
            self._refused.pop("parameters", None)  # the plant is built anew with the new value
        if v.type == "Real":
            value = float(value)
            try:
                if v.name == FREQUENCY_SETPOINT:
                    check_frequency(value, v.name)
                elif not math.isfinite(value):
                    raise FmuError(f"parameter {v.name} must be a finite number, got {value!r}")
            except FmuError as exc:
                self._refuse(v.name, str(exc))
                return
        elif v.type == "Boolean":
            value = bool(value)
        table[v.name] = value
        self._refused.pop(v.name, None)

    def _refuse(self, name: str, message: str) -> None:
        self._refused[name] = message
        self.log(f"{message}; refused, {name} stays {self._value_of(name)!r}", Fmi2Status.error)

    def _value_of(self, name: str) -> Any:
        return self._parameters.get(name, self._inputs.get(name))

    def _output(self, name: str) -> Any:
        stepper = self._ensure_stepper()
        value = None if stepper is None else stepper.values[name]
        if value is None:  # no plant (its parameters are refused): NaN, or 0 for Integer and Boolean
            return math.nan if self._types[name] == "Real" else 0
        return value

    def _ensure_stepper(self) -> PlantStepper | None:
        """The plant of the present parameters, built (again) where they changed before the
        initialization ended; None where the scenario refuses them (tried again once one is set)."""
        if self._stepper is not None and (self._initialized or self._stepper_parameters == self._parameters):
            return self._stepper
        self._stepper = None
        if "parameters" in self._refused:
            return None
        try:
            self._stepper = PlantStepper(
                self.scenario, parameters=self._parameters, start_time_s=self._start_time_s
            )
        except (PulsectlError, ModelError) as exc:
            self._refuse("parameters", str(exc))
            return None
        self._stepper_parameters = dict(self._parameters)
        return self._stepper

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's modelDescription plus the units, the ranges and the outputs' InitialUnknowns."""
        root = super().to_xml(model_options or {})
        units = Element("UnitDefinitions")
        for name, exponents in UNITS.items():
            SubElement(
                SubElement(units, "Unit", name=name), "BaseUnit", {k: str(e) for k, e in exponents.items()}
            )
        cosim = list(root).index(root.find("CoSimulation"))
        root.insert(cosim + 1, units)
        by_name = {v.name: v for v in self.interface.variables}
        for element in root.find("ModelVariables"):
            v = by_name[element.get("name")]
            typed = element[0]
            if v.unit is not None:
                typed.set("unit", v.unit)
            if v.minimum is not None:
                typed.set("min", repr(float(v.minimum)))
            if v.maximum is not None:
                typed.set("max", repr(float(v.maximum)))
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for index, v in enumerate(self.interface.variables, start=1):
            if v.causality == "output":
                SubElement(initial, "Unknown", index=str(index))
        return root

    # -- FMI calls -------------------------------------------------------------------

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        if float(start_time) != self._start_time_s and not self._initialized:
            self._stepper = None  # a plant read before now started at 0 s
        self._start_time_s = float(start_time)

    def exit_initialization_mode(self) -> None:
        self._ensure_stepper()
        self._initialized = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance the plant from ``current_time`` by ``step_size``: False (fmi2Discard) where it cannot."""
        if self._refused:
            for message in self._refused.values():
                self.log(f"step from t = {current_time!r} s refused: {message}", Fmi2Status.error)
            return False
        stepper = self._ensure_stepper()
        if stepper is None:
            return False
        inputs = DriveInputs(
            run=bool(self._inputs[RUN]),
            frequency_hz=float(self._inputs[FREQUENCY_SETPOINT]),
            fault_reset=bool(self._inputs[FAULT_RESET]),
        )
        try:
            stepper.step(current_time, step_size, inputs)
        except (PulsectlError, ModelError) as exc:
            self.log(f"step from t = {current_time!r} s by {step_size!r} s failed: {exc}", Fmi2Status.error)
            return False
        return True

    # -- FMU state (canGetAndSetFMUstate, canSerializeFMUstate) ---------------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        stepper = self._ensure_stepper()
        return {
            "parameters": dict(self._parameters),
            "inputs": dict(self._inputs),
            "refused": dict(self._refused),
            "stepper": None if stepper is None else stepper.snapshot(),
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        try:
            # In place: the variables' getters and setters hold these dicts.
            for mine, theirs in ((self._parameters, state["parameters"]), (self._inputs, state["inputs"])):
                mine.update({name: theirs[name] for name in mine})
            self._refused = dict(state["refused"])
            self._stepper = None
            stepper = self._ensure_stepper()
            if stepper is not None and state["stepper"] is not None:
                stepper.restore(state["stepper"])
        except (KeyError, TypeError, ValueError) as exc:
            self._refuse("state", f"the FMU state cannot be restored ({type(exc).__name__}: {exc})")


def _resource_path(resources: str | None) -> str:
    """The resources directory as a path (pythonfmu passes it with any file:// prefix stripped)."""
    if not resources:
        raise FmuError("the FMU was instantiated without its resources directory")
    path = resources.removeprefix("file://")
    return os.path.normpath(path)
