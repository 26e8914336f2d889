"""The event-driven plant stepped from one communication point to the next: the FMU's engine.

:class:`PlantStepper` holds a :class:`~plant_model.plant.HopperPlant` on its own SimPy
environment. :meth:`PlantStepper.step` applies the inputs at the step's start (as FMI has it:
an input changes at a communication point), runs the environment to the step's end (the
plant's events inside the step at their exact times, the state at the end in closed form, so
a step may be any size) and reads the outputs there. Its state is plain values
(:meth:`~PlantStepper.snapshot`, :meth:`~PlantStepper.restore`): a SimPy environment does not
pickle, so a restore builds a new plant from the scenario and puts the state into it.

No FMI library here: the slave (:mod:`pulsectl.fmu.slave`) is a thin layer on it, and the
benchmark and the tests run it in process as well.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import simpy

from plant_model.plant import HopperPlant
from pulsectl.errors import PulsectlError
from pulsectl.fmu.interface import FREQUENCY_SETPOINT, FmuInterface, interface_of
from pulsectl.scenario.adapters import plant_config
from pulsectl.scenario.load import apply_overrides, parse_scenario
from pulsectl.scenario.settings import Scenario

#: Relative tolerance on a step's start against the end of the step before (a master's sum of steps).
TIME_TOL = 1e-9


class FmuError(PulsectlError, ValueError):
    """The FMU was given what it cannot take: an input or parameter out of range, a step out of turn.

    The message is one line naming the variable, the rule and the value.
    """


@dataclass(frozen=True)
class DriveInputs:
    """The FMU's inputs at one communication point: what a controller sends the drive."""

    run: bool = False
    frequency_hz: float = 0.0
    fault_reset: bool = False


def check_frequency(value: float, name: str = FREQUENCY_SETPOINT) -> float:
    """``value`` as a frequency the drive can be commanded to, in Hz; FmuError naming ``name`` if not.

    >>> check_frequency(25.0)
    25.0
    >>> check_frequency(float("nan"))
    Traceback (most recent call last):
    ...
    pulsectl.fmu.stepper.FmuError: drive.frequency_setpoint must be a finite frequency >= 0 Hz, got nan
    """
    f = float(value)
    if not (math.isfinite(f) and f >= 0.0):
        raise FmuError(f"{name} must be a finite frequency >= 0 Hz, got {f!r}")
    return f


def scenario_with(scenario: Scenario, parameters: Mapping[str, float]) -> Scenario:
    """``scenario`` with the FMU's parameters that differ from their start values, by the loader's rules.

    A parameter left at its start value leaves its key as the file has it (a volume_below_gap the
    file does not give stays the frustum of the hopper's other keys). Raises FmuError (one line:
    the parameter, the rule, the value) for a value the loader refuses.
    """
    starts = {v.name: v for v in interface_of(scenario).parameters}
    overrides: dict[str, object] = {}
    for name, value in parameters.items():
        var = starts.get(name)
        if var is None:
            raise FmuError(f"no parameter {name!r}; the parameters are {', '.join(starts)}")
        x = float(value)
        if not math.isfinite(x):
            raise FmuError(f"parameter {name} must be a finite number, got {x!r}")
        if x != var.start:
            overrides[name] = x if var.file_unit is None else f"{x!r} {var.file_unit}"
    if not overrides:
        return scenario
    shown = ", ".join(f"{k} = {v}" for k, v in overrides.items())
    source = f"{scenario.source} with {shown}"
    try:
        return parse_scenario(apply_overrides(scenario.raw, overrides, source=source), source=source)
    except PulsectlError as exc:
        raise FmuError(str(exc)) from exc


class PlantStepper:
    """A scenario's plant stepped between communication points.

    Parameters
    ----------
    scenario : Scenario
        The plant runs on its ``[truth]`` where it has one, as ``pulsectl simulate``'s does.
    parameters : mapping, optional
        FMU parameters by name (:data:`pulsectl.fmu.interface.PARAMETERS`), SI values.
    start_time_s : float
        The first communication point.

    Examples
    --------
    >>> from pulsectl.scenario import load_scenario
    >>> stepper = PlantStepper(load_scenario("scenarios/rig_a_gap160.toml"))
    >>> stepper.step(0.0, 10.0, DriveInputs(run=True, frequency_hz=25.0))
    >>> stepper.values["drive.state"], round(stepper.values["psi"], 3)  # Ψ_max = 0.8 after t_op = 19.6 s
    (2, 0.409)
    """

    def __init__(
        self, scenario: Scenario, *, parameters: Mapping[str, float] | None = None, start_time_s: float = 0.0
    ) -> None:
        self.interface: FmuInterface = interface_of(scenario)
        self.scenario = scenario_with(scenario, parameters or {})
        self.config = plant_config(self.scenario)
        self.time_s = float(start_time_s)
        self._new_plant(self.time_s)
        self._reset_input = False
        self._run_armed = True  # False from a fault reset to the next drive.run = false
        #: The outputs at the present communication point, by name.
        self.values: dict[str, Any] = self.read()

    def _new_plant(self, t_s: float) -> None:
        self.env = simpy.Environment(initial_time=t_s)
        self.plant = HopperPlant(self.env, self.config, record=False)

    def step(self, current_s: float, step_s: float, inputs: DriveInputs) -> None:
        """Apply ``inputs`` at ``current_s``, advance the plant by ``step_s`` and read the outputs.

        Raises FmuError for a step that does not start where the last one ended, a step size
        that is not a finite number >= 0, or an input out of range (then nothing changes).
        """
        if not (math.isfinite(step_s) and step_s >= 0.0):
            raise FmuError(f"the communication step size must be a finite number >= 0 s, got {step_s!r}")
        if abs(current_s - self.time_s) > TIME_TOL * max(1.0, abs(self.time_s)):
            raise FmuError(f"a step from t = {current_s!r} s, but the FMU is at t = {self.time_s!r} s")
        self.apply(inputs)
        end = current_s + step_s
        if end > self.env.now:
            self.env.run(until=end)
        self.time_s = end
        self.values = self.read()

    def apply(self, inputs: DriveInputs) -> None:
        """Command the drive as ``inputs`` say, now.

        A rising fault_reset clears a latched fault; after it the drive starts only on a rising edge
        of ``run`` (a run request held through the reset does not restart it), as the DBC's drive.
        """
        frequency_hz = check_frequency(inputs.frequency_hz)
        plant = self.plant
        if inputs.fault_reset and not self._reset_input:
            plant.reset()
            self._run_armed = False
        self._reset_input = bool(inputs.fault_reset)
        if not inputs.run:
            self._run_armed = True
        run = bool(inputs.run) and self._run_armed
        if (run, frequency_hz) != (plant.run_requested, plant.commanded_hz):
            plant.command(run, frequency_hz)

    def read(self) -> dict[str, Any]:
        """The outputs now (sensors read once, their noise drawn once, at each communication point)."""
        plant = self.plant
        obs = plant.observe()
        return {v.name: v.read(plant, obs) for v in self.interface.outputs if v.read is not None}

    # -- state ---------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """The state as plain values (JSON-able): :meth:`restore` takes it back."""
        return {
            "time_s": self.time_s,
            "reset_input": self._reset_input,
            "run_armed": self._run_armed,
            "values": dict(self.values),
            "plant": self.plant.snapshot(),
        }

    def restore(self, state: Mapping[str, Any]) -> None:
        """Go back (or forward) to a :meth:`snapshot`: a new plant from the scenario, the state put in."""
        plant_state = state["plant"]
        self._new_plant(float(plant_state["t_s"]))
        self.plant.restore(plant_state)
        self.time_s = float(state["time_s"])
        self._reset_input = bool(state["reset_input"])
        self._run_armed = bool(state["run_armed"])
        self.values = dict(state["values"])
