"""The registry of control modes: a mode is one factory (or class) and one entry of :data:`MODES`.

As python-can's ``BACKENDS`` maps an interface name to its bus class, :data:`MODES` maps a
``[control] mode`` name to ``factory(mode, setup) -> Controller``; ``setup`` is what the scenario
layer hands every factory (:class:`ModeSetup`: the nominal scenario, its design, the schedule of
Eqs. 33-34 and the nominal plant model). The scenario's choices, the loops, the CAN nodes and the
summary read the registry and the :class:`~pulsectl.control.contract.Controller` surface; nothing
else branches on a mode's name. A mode of one's own:

>>> from pulsectl.control.controller import PulseController
>>> register_mode("always_on", lambda mode, setup: PulseController(
...     "continuous", frequency_hz=setup.scenario.drive.frequency_hz))
>>> "always_on" in MODES
True
>>> del MODES["always_on"]
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from pulsectl.control.adaptive import AdaptiveController, AdaptiveSettings, NominalModel
from pulsectl.control.contract import Controller
from pulsectl.control.controller import PulseController
from pulsectl.errors import ControllerError, ScenarioError


class ModeSetup(Protocol):
    """What a mode's factory gets (:class:`pulsectl.scenario.adapters.ModeInputs` makes it)."""

    #: The nominal scenario (never a ``[truth]``): its ``[control]``, ``[drive]``, ``[sensors]``.
    scenario: Any
    #: Its closed-form design.
    design: Any

    def schedule_times(self) -> tuple[float | None, float | None]:
        """(t_op, t_idle) of the schedule: the scenario's, or Eqs. 33-34 at psi_max."""
        ...

    def nominal_model(self) -> NominalModel:
        """What a model-based controller believes of the plant."""
        ...

    def max_fill_s(self) -> float | None:
        """The longest a fill of the volume from empty to full may take (None: it cannot fill)."""
        ...

    def max_drain_s(self) -> float | None:
        """The longest a full volume takes to drain while idle (None: the outlet stops when idle)."""
        ...


Factory = Callable[[str, ModeSetup], Controller]


def _pulse(mode: str, setup: ModeSetup) -> PulseController:
    scenario = setup.scenario
    c = scenario.control
    t_op, t_idle = setup.schedule_times()
    switches = None if scenario.sensors.level_probe else scenario.sensors.level_switches
    # Level mode on switches: an operation or an idle longer than a healthy plant allows means a
    # switch that lies (issue 19.4); the guard watches the drive for every mode.
    on_switches = mode == "level" and bool(switches)
    return PulseController(
        mode,
        frequency_hz=scenario.drive.frequency_hz,
        t_op_s=t_op,
        t_idle_s=t_idle,
        psi_high=c.psi_high if c.psi_high is not None else c.psi_max,
        psi_low=c.psi_low,
        level_switches=switches,
        max_operation_s=setup.max_fill_s() if on_switches else None,
        max_idle_s=setup.max_drain_s() if on_switches else None,
    )


def _adaptive(mode: str, setup: ModeSetup) -> AdaptiveController:
    """``[control] mode = "adaptive"`` on the nominal model; a one-line ScenarioError if it cannot run."""
    scenario = setup.scenario
    c = scenario.control
    settings = c.adaptive or AdaptiveSettings(psi_max=c.psi_max, psi_low=c.psi_low)
    try:
        return AdaptiveController(setup.nominal_model(), settings)
    except ControllerError as exc:
        raise ScenarioError(
            f'{scenario.source}: [control] mode = "adaptive" with [sensors] level_switches = '
            f"{list(scenario.sensors.level_switches)}: {exc}"
        ) from exc


#: ``[control] mode`` -> its factory. The scenario's choices are this dict's keys, read live.
MODES: dict[str, Factory] = {
    "schedule": _pulse,
    "level": _pulse,
    "continuous": _pulse,
    "adaptive": _adaptive,
}


def register_mode(name: str, factory: Factory) -> None:
    """Add a mode: ``[control] mode = name`` then runs ``factory(name, setup)`` in every loop and profile."""
    if not name.isidentifier():
        raise ControllerError(f"a mode's name must be a Python name (letters, digits, _), got {name!r}")
    MODES[name] = factory


def make(mode: str, setup: ModeSetup) -> Controller:
    """The controller of ``mode`` (a name of :data:`MODES`)."""
    try:
        factory = MODES[mode]
    except KeyError:
        raise ControllerError(f"mode must be one of {', '.join(MODES)}, got {mode!r}") from None
    return factory(mode, setup)
