"""What every controller is, and the names of why one stops and what it detected.

:class:`Controller` is the surface the loops read and call (:mod:`~pulsectl.control.loop`, the CAN
nodes, the real-time nodes, the simulation's summary); :class:`~pulsectl.control.controller.PulseController`
and :class:`~pulsectl.control.adaptive.AdaptiveController` have it, and a new mode
(:mod:`~pulsectl.control.modes`) needs nothing else. :class:`StopReason` and :class:`Alarm` are
names; each bus profile maps them to its own wire codes (the DBC's value tables by name, say).
"""

from __future__ import annotations

import enum
from typing import Any, Protocol, runtime_checkable

from plant_model.plant import Observation
from pulsectl.control.controller import DriveCommand


@runtime_checkable
class Controller(Protocol):
    """A pure decision step: ``update(now_s, observation) -> DriveCommand | None``, no clock, no bus."""

    #: The ``[control] mode`` it runs.
    mode: str
    #: ``operation``, ``idle`` or ``stopped``.
    phase: str
    #: Operation phases started.
    cycles: int
    #: Why it does what it does, for a person.
    reason: str
    #: What it detected (an :class:`Alarm`'s value), "none" where nothing.
    alarm: str
    #: The command in force.
    command: DriveCommand
    #: It decides on the sensors: blind (stale sensors), the loop holds the drive stopped.
    needs_sensors: bool
    #: It times switch edges and samples: in-process it is given the sensors as sampled.
    sampled_sensors: bool

    @property
    def next_deadline_s(self) -> float | None: ...

    def time_to_switch_s(self, now_s: float) -> float | None: ...

    def update(self, now_s: float, observation: Observation | None) -> DriveCommand | None: ...

    def stop(self, reason: str) -> DriveCommand: ...

    def status(self) -> dict[str, Any] | None:
        """What the run's summary carries of it under its mode's name; None: nothing more."""
        ...


class StopReason(enum.StrEnum):
    """Why the loop stopped the drive (CS_StopReason on the DBC's bus)."""

    NONE = "none"
    DRIVE_FAULT = "drive_fault"
    DRIVE_SILENT = "drive_silent"
    OPERATOR = "operator"
    SENSORS_STALE = "sensors_stale"
    #: The drive does not do what it is told: it runs on after a stop, or does not start.
    DRIVE_DISOBEYS = "drive_disobeys"


class Alarm(enum.StrEnum):
    """What the loop or the controller detected (CS_Alarm on the DBC's bus)."""

    NONE = "none"
    OUTLET_BRIDGED = "outlet_bridged"
    DISCHARGE_FALLING = "discharge_falling"
    GAP_NOT_OPENING = "gap_not_opening"
    SENSORS_STALE = "sensors_stale"
    #: Told to stop, the drive still runs after its ramp-down, a status period and the margin.
    DRIVE_NOT_STOPPING = "drive_not_stopping"
    #: Told to run, the drive shows no speed after its ramp-up, a status period and the margin.
    DRIVE_NOT_STARTING = "drive_not_starting"
    #: A level switch disagrees with the model: not risen or freed in time, risen at rest, flickering.
    LEVEL_SWITCH_IMPLAUSIBLE = "level_switch_implausible"
    #: The load cells disagree with the model: a step or drift no flow explains, frozen, flat while
    #: the volume discharges.
    LOAD_CELLS_IMPLAUSIBLE = "load_cells_implausible"
