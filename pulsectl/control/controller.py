"""The pulse controller: a pure decision step that toggles the unbalanced-motor drive.

:class:`PulseController` has no clock, no sleep and no bus: the caller passes the
time and what the sensors report, ``update(now_s, observation)``, and gets back a
:class:`DriveCommand` when the command changes (None otherwise). The same object
drives the plant in-process (``pulsectl simulate``) and over CAN.

Modes (``[control] mode``):

- ``schedule``: run for t_op, idle for t_idle, from Eqs. 33-34 at Ψ_max unless
  the scenario gives both. Phase ends are laid on an absolute grid (start +
  k·period), so the schedule does not drift however late the caller is.
- ``level``: stop when the level measurement reaches ``psi_high``, start when it
  falls to ``psi_low`` (hysteresis). A plant without a level probe runs level mode
  on its point level switches instead (``level_switches``): stop when the highest
  switch is covered, start when the lowest is free; the level is then never read.
- ``continuous``: always on; the baseline that shows why pulsing matters.

A drive that reports a fault stops the pulsing: the controller commands stop,
enters the phase ``stopped`` and gives the reason in :attr:`PulseController.reason`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from pulsectl.errors import ControllerError

#: Modes PulseController runs (every mode is an entry of :data:`pulsectl.control.modes.MODES`).
PULSE_MODES = ("schedule", "level", "continuous")
#: Phases the controller reports.
PHASES = ("operation", "idle", "stopped")
#: A phase end within this many seconds counts as reached (guards float round-off of the caller's clock).
TIME_TOL_S = 1e-9
#: Slack added to a bound the model gives on a sensor (a fill's or a drain's time, a switch's rise):
#: the sensors' period over CAN (0.1 s), the status frame's 20 ms and a real-time node's lateness,
#: with room to spare. (Whether the drive obeys is the loop's guard's: pulsectl.control.guard.)
DRIVE_SLACK_S = 2.0
#: Level mode on switches: more edges than this within SWITCH_EDGE_WINDOW_S is a flickering switch
#: (a healthy cycle on rig A with 3 s ramps takes well over 10 s: two edges).
MAX_SWITCH_EDGES = 8
SWITCH_EDGE_WINDOW_S = 20.0


class Observed(Protocol):
    """What the controller reads of an observation (:class:`plant_model.plant.Observation` has it)."""

    level_psi: float | None
    switches: tuple[bool, ...]
    drive_state: str
    drive_fault: int


@dataclass(frozen=True)
class DriveCommand:
    """A command to the drive: run at ``frequency_hz`` or stop; ``fault_reset`` clears a latched fault."""

    run: bool
    frequency_hz: float
    fault_reset: bool = False


class PulseController:
    """Toggle the drive between operation and idle.

    Parameters
    ----------
    mode : str
        One of :data:`PULSE_MODES`.
    frequency_hz : float
        The running frequency to command, in Hz.
    t_op_s, t_idle_s : float or None
        Schedule mode: operation and idle times, in s. ``t_op_s=None`` runs
        continuously (ṁ_I <= ṁ_II: the gap cannot overfill the volume);
        ``t_idle_s=math.inf`` idles for good after the first operation.
    psi_high, psi_low : float
        Level mode: stop at Ψ >= psi_high, start again at Ψ <= psi_low.
    level_switches : tuple of float, optional
        Level mode without a level probe: Ψ of the point level switches, in the order
        of the observation's ``switches``. The drive stops when the highest is covered
        and starts when the lowest is free; ``psi_high`` and ``psi_low`` are not used.

    Examples
    --------
    >>> c = PulseController("schedule", frequency_hz=25.0, t_op_s=20.0, t_idle_s=60.0)
    >>> c.update(0.0, None)
    DriveCommand(run=True, frequency_hz=25.0, fault_reset=False)
    >>> c.update(10.0, None) is None, c.next_deadline_s
    (True, 20.0)
    >>> c.update(20.0, None).run, c.phase, c.cycles
    (False, 'idle', 1)
    """

    #: It takes the sensors as they are when they change (the exact crossings it was built on).
    sampled_sensors = False

    def __init__(
        self,
        mode: str = "schedule",
        *,
        frequency_hz: float,
        t_op_s: float | None = None,
        t_idle_s: float | None = None,
        psi_high: float = 0.8,
        psi_low: float = 0.1,
        level_switches: tuple[float, ...] | None = None,
        max_operation_s: float | None = None,
        max_idle_s: float | None = None,
    ) -> None:
        if mode not in PULSE_MODES:
            raise ControllerError(f"mode must be one of {PULSE_MODES}, got {mode!r}")
        if mode == "schedule" and t_op_s is not None:
            if not (t_op_s > 0.0 and t_idle_s is not None and t_idle_s >= 0.0):
                raise ControllerError(
                    f"schedule needs t_op_s > 0 and t_idle_s >= 0, got {t_op_s!r}, {t_idle_s!r}"
                )
        if mode == "level" and not 0.0 <= psi_low < psi_high <= 1.0:
            raise ControllerError(
                f"level mode needs 0 <= psi_low < psi_high <= 1, got {psi_low!r}, {psi_high!r}"
            )
        self.mode = mode
        #: Level mode decides on the sensors (blind, the loop holds the drive); the others on time.
        self.needs_sensors = mode == "level"
        self.frequency_hz = float(frequency_hz)
        self.t_op_s = t_op_s
        self.t_idle_s = t_idle_s
        self.psi_high = psi_high
        self.psi_low = psi_low
        self.level_switches = None if level_switches is None else tuple(level_switches)
        if mode == "level" and self.level_switches is not None:
            if not self.level_switches:
                raise ControllerError("level mode on level switches needs at least one switch")
            order = sorted(range(len(self.level_switches)), key=self.level_switches.__getitem__)
            self._low_switch, self._high_switch = order[0], order[-1]
        self.phase = "stopped"
        self.cycles = 0
        self.reason = "not started"
        #: What the controller detected (an :class:`~pulsectl.control.contract.Alarm`'s value): in
        #: level mode on switches, a switch that does not rise or fall in time.
        self.alarm = "none"
        #: Level mode: the longest operation a healthy plant needs to cover the high switch; None: no limit.
        self.max_operation_s = max_operation_s
        #: Level mode: the longest a full volume takes to drain below the low switch (the outlet
        #: flowing while idle); None: no limit.
        self.max_idle_s = max_idle_s
        self._operation_since_s = 0.0
        self._idle_since_s = 0.0
        self._switch_edges: list[float] = []
        self._last_switches: tuple[bool, ...] | None = None
        self.command: DriveCommand = DriveCommand(False, self.frequency_hz)
        self._started = False
        self._phase_end_s = math.inf
        self._last_now_s = -math.inf

    @property
    def next_deadline_s(self) -> float | None:
        """When the controller next wants to be called, whatever it observes (None: only on news)."""
        times = [self._phase_end_s]
        if self._level_guarded() and self.phase == "operation":
            times.append(self._operation_since_s + self.max_operation_s)  # type: ignore[operator]
        if self._level_guarded() and self.phase == "idle" and self.max_idle_s is not None:
            times.append(self._idle_since_s + self.max_idle_s)
        end = min(times)
        return end if math.isfinite(end) else None

    def _level_guarded(self) -> bool:
        return self.mode == "level" and self.max_operation_s is not None and self.alarm == "none"

    def time_to_switch_s(self, now_s: float) -> float | None:
        """Seconds to the next scheduled switch, None where none is scheduled."""
        deadline = self.next_deadline_s
        return None if deadline is None else max(deadline - now_s, 0.0)

    def update(self, now_s: float, observation: Observed | None) -> DriveCommand | None:
        """Decide at ``now_s`` from ``observation``; the new command where it changed, else None."""
        if now_s < self._last_now_s:
            raise ControllerError(f"time must not run backwards: {now_s!r} after {self._last_now_s!r}")
        self._last_now_s = now_s
        before = self.command
        if self._guard(now_s, observation):
            pass
        elif observation is not None and observation.drive_fault:
            if self.phase != "stopped" or not self._started:
                self._stop(f"drive fault {observation.drive_fault}: pulsing stopped")
        elif not self._started:
            self._started = True
            self._operate(now_s, now_s)
        elif self.mode == "schedule":
            self._schedule_step(now_s)
        elif self.mode == "level" and observation is not None and self.level_switches is not None:
            self._switch_step(now_s, observation.switches)
        elif self.mode == "level" and observation is not None:
            level = observation.level_psi
            if self.phase == "operation" and level >= self.psi_high:
                self._idle(math.inf, f"level {level:.3f} >= psi_high {self.psi_high:g}")
            elif self.phase == "idle" and level <= self.psi_low:
                self._operate(now_s, math.inf, f"level {level:.3f} <= psi_low {self.psi_low:g}")
        return self.command if self.command != before else None

    def stop(self, reason: str) -> DriveCommand:
        """Stop pulsing for good (a silent or faulted drive, an operator's stop)."""
        self._stop(reason)
        return self.command

    def status(self) -> None:
        """Nothing beyond the common attributes goes into a run's summary."""
        return None

    def _guard(self, now_s: float, observation: Observed | None) -> bool:
        """Level mode on switches: a switch never covered in a fill's time, or never freed in a drain's.

        Either stops the pulsing for good and sets :attr:`alarm` (True: nothing else to decide).
        """
        if self.alarm != "none":
            return True
        if (
            self._level_guarded()
            and self.phase == "operation"
            and now_s >= self._operation_since_s + self.max_operation_s - TIME_TOL_S  # type: ignore[operator]
        ):
            self.alarm = "level_switch_implausible"
            self._stop(
                f"level switch implausible: not covered after {now_s - self._operation_since_s:.1f} s of "
                f"operation, more than the {self.max_operation_s:.1f} s a fill from empty may take; "
                "drive stopped"
            )
            return True
        if (
            self._level_guarded()
            and self.phase == "idle"
            and self.max_idle_s is not None
            and now_s >= self._idle_since_s + self.max_idle_s - TIME_TOL_S
        ):
            self.alarm = "level_switch_implausible"
            self._stop(
                f"level switch implausible: not free after {now_s - self._idle_since_s:.1f} s idle, more "
                f"than the {self.max_idle_s:.1f} s a full volume takes to drain; drive stopped"
            )
            return True
        return False

    # -- phases ---------------------------------------------------------------

    def _switch_step(self, now_s: float, switches: tuple[bool, ...]) -> None:
        """Level mode on the point level switches: the highest covered stops, the lowest free starts."""
        at = self.level_switches or ()
        high, low = self._high_switch, self._low_switch
        if self._last_switches is not None and switches != self._last_switches:
            self._switch_edges = [t for t in self._switch_edges if t > now_s - SWITCH_EDGE_WINDOW_S]
            self._switch_edges.append(now_s)
            if self.max_operation_s is not None and len(self._switch_edges) > MAX_SWITCH_EDGES:
                self.alarm = "level_switch_implausible"
                self._stop(
                    f"level switch implausible: {len(self._switch_edges)} changes in "
                    f"{SWITCH_EDGE_WINDOW_S:g} s (flicker); drive stopped"
                )
                return
        self._last_switches = tuple(switches)
        if self.phase == "operation" and switches[high]:
            self._idle(math.inf, f"level switch at Ψ {at[high]:g} covered")
        elif self.phase == "idle" and not switches[low]:
            self._operate(now_s, math.inf, f"level switch at Ψ {at[low]:g} free")

    def _schedule_step(self, now_s: float) -> None:
        # Catch up over every phase end already passed, on the absolute grid.
        while self.phase in ("operation", "idle") and now_s >= self._phase_end_s - TIME_TOL_S:
            end = self._phase_end_s
            if self.phase == "operation":
                self._idle(end + self.t_idle_s, "t_op elapsed")  # type: ignore[operator]
            else:
                self._operate(end, end, "t_idle elapsed")

    def _operate(self, now_s: float, start_s: float, reason: str = "start") -> None:
        self._operation_since_s = now_s
        self.phase = "operation"
        self.cycles += 1
        self.reason = reason
        self.command = DriveCommand(True, self.frequency_hz)
        if self.mode == "schedule" and self.t_op_s is not None:
            self._phase_end_s = start_s + self.t_op_s
        else:
            self._phase_end_s = math.inf

    def _idle(self, end_s: float, reason: str) -> None:
        self._idle_since_s = self._last_now_s
        self.phase = "idle"
        self.reason = reason
        self.command = DriveCommand(False, self.frequency_hz)
        self._phase_end_s = end_s

    def _stop(self, reason: str) -> None:
        self.phase = "stopped"
        self.reason = reason
        self.command = DriveCommand(False, self.frequency_hz)
        self._phase_end_s = math.inf
        self._started = True
