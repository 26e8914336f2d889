"""The guard around a controller: what a loop checks before and after it lets the controller decide.

A controller that cannot see what it decides on stops, and so does one whose drive does not do
what it is told. :class:`Guard` holds those rules once, for every loop (in-process, the DBC's
controller node, the CANopen master); the link tells it when it last saw the drive and the
sensors and what it sent, and the guard decides at each wake (:meth:`Guard.decide`):

- **drive silent**: no valid drive status within ``status_timeout_s`` (before the first one,
  ``startup_timeout_s`` from the start): stop for good;
- **sensors stale**: no valid sensor reading within ``sensor_timeout_s``: a controller that
  decides on the sensors (``needs_sensors``) is held stopped until they are fresh again; the others
  run on time and the staleness is only reported;
- **start-up reset**: a fault the drive reports while the link resets the faults of an earlier run
  (until ``reset_until_s`` plus a status timeout) is not taken for a new one;
- **command against actual**: told to stop (the wire asks no run) the drive must be at rest within
  :attr:`Guard.stop_bound_s` = ramp-down time + one status period + the margin, else
  :attr:`~pulsectl.control.contract.Alarm.DRIVE_NOT_STOPPING` and the guard keeps commanding stop;
  told to run it must be at speed (:data:`SPEED_SHARE` of the commanded frequency) within
  :attr:`Guard.start_bound_s` = ramp-up time + one status period + the margin + the link's start
  allowance (a start sequence sent again), else
  :attr:`~pulsectl.control.contract.Alarm.DRIVE_NOT_STARTING` and it stops (a drive that does not
  start, or ramps slower than set). Every fresh status after the bound is judged, not only the
  first: a drive that starts or stops on its own later is caught as well. Once the loop has stopped
  for good for another reason (a drive fault, an operator), that stop reason stands; a drive that
  runs on after it still raises the alarm. The margin,
  :data:`OBEY_MARGIN_S` plus :data:`OBEY_MARGIN_SHARE` of the ramp, covers the command's way to
  the drive (a command cycle and the drive's receive tick, some 25 ms) and a drive's ramp rate
  kept in whole rpm per second (CiA 402's 0x6048/0x6049: under 1 % of the ramp).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Protocol

from plant_model.plant import Observation
from pulsectl.control.contract import Alarm, Controller, StopReason
from pulsectl.control.controller import DriveCommand

log = logging.getLogger(__name__)

#: Fixed part of the command-against-actual margin, in s.
OBEY_MARGIN_S = 0.2
#: Share of the ramp time added to the margin (a drive's ramp rate in whole units).
OBEY_MARGIN_SHARE = 0.05
#: Share of the commanded frequency a drive told to run must reach within the start bound (a
#: frequency in whole rpm or 0.01 Hz is well inside it; a drive ramping at half its set rate is not).
SPEED_SHARE = 0.9


class Watched(Protocol):
    """What the guard reads of a link: when it last saw the drive and the sensors, and what they said."""

    #: What the drive sends that shows it is there (the drive-silent reason names it).
    silent_what: str
    #: What carries the sensors (the stale-sensor reasons name it).
    sensors_what: str

    def clock(self) -> float:
        """The link's time for freshness (the wall clock in real time, else the simulated time)."""
        ...

    def status_seen_s(self) -> float | None:
        """When the last valid drive status came, on :meth:`clock`; None before the first one."""
        ...

    def sensors_seen_s(self) -> float | None:
        """When the last valid sensor reading came, on :meth:`clock`; None before the first one."""
        ...

    def observation(self) -> Observation | None:
        """What the controller is given now; None before the drive was seen."""
        ...

    def fault_reason(self) -> str | None:
        """What the profile can tell of a drive fault beyond its code (the controller then stops with it)."""
        ...


@dataclasses.dataclass(frozen=True)
class GuardSettings:
    """The guard's timeouts and the drive's ramps, in s.

    ``status_period_s`` is how often the drive reports (its status message's cycle); ``start_allowance_s``
    is what the link may take to get a refused start going again (0 in-process).
    """

    status_timeout_s: float = math.inf
    startup_timeout_s: float = math.inf
    sensor_timeout_s: float = math.inf
    ramp_up_s: float = 0.0
    ramp_down_s: float = 0.0
    status_period_s: float = 0.0
    start_allowance_s: float = 0.0

    @property
    def stop_bound_s(self) -> float:
        r = self.ramp_down_s
        return r + self.status_period_s + OBEY_MARGIN_S + OBEY_MARGIN_SHARE * r

    @property
    def start_bound_s(self) -> float:
        r = self.ramp_up_s
        return r + self.status_period_s + OBEY_MARGIN_S + OBEY_MARGIN_SHARE * r + self.start_allowance_s


class Guard:
    """The rules around ``controller`` on a link (see the module's notes).

    Parameters
    ----------
    controller : Controller
    settings : GuardSettings
    start_s : float
        When the loop starts (the start-up timeout counts from it).
    reset_until_s : float
        The link resets the drive's faults until then (-inf: it does not).
    clock0 : float, optional
        The link's clock at the start (the sensors' silence counts from it); default ``start_s``.
    """

    def __init__(
        self,
        controller: Controller,
        settings: GuardSettings,
        *,
        start_s: float,
        reset_until_s: float,
        clock0: float | None = None,
    ) -> None:
        self.controller = controller
        self.settings = settings
        self.start_s = start_s
        self.reset_until_s = reset_until_s
        self.stop_reason = StopReason.NONE
        #: What the guard detected itself (the drive disobeying), else Alarm.NONE.
        self.guard_alarm = Alarm.NONE
        self.sensors_stale = False
        #: Times the sensors went stale (each start of a stale stretch).
        self.stale_log: list[float] = []
        #: The drive is held stopped for want of fresh sensors (the reason), else None.
        self.hold_reason: str | None = None
        self.cycle_starts_s: list[float] = []
        #: Called with the time of each cycle start, after it is recorded (a tuner's peak per cycle).
        self.on_cycle_start: Callable[[float], None] | None = None
        self.decisions: list[tuple[float, bool]] = []
        self._clock0 = start_s if clock0 is None else clock0
        # What the wire asks of the drive: since when it asks stop (None while it asks run), and
        # since when a run wanted went out (not reset by a start sequence sent again).
        self._stop_since: float | None = start_s
        self._run_since: float | None = None
        # Since when the drive's status has been fresh (a drive seen late is timed from then on).
        self._seen_from: float | None = start_s

    # -- what the loop asks ---------------------------------------------------------------

    @property
    def reason(self) -> str:
        """Why the drive does what it does: the hold's reason while it holds, else the controller's."""
        return self.hold_reason or self.controller.reason

    @property
    def alarm(self) -> str:
        """sensors_stale while held on stale sensors, the guard's own alarm, else the controller's."""
        if self.hold_reason is not None and self.stop_reason is StopReason.SENSORS_STALE:
            return Alarm.SENSORS_STALE
        if self.guard_alarm is not Alarm.NONE:
            return self.guard_alarm
        return self.controller.alarm

    @property
    def run_wanted(self) -> bool:
        """The controller's command runs and nothing holds it."""
        return self.controller.command.run and self.hold_reason is None

    @property
    def stopped_for_good(self) -> bool:
        return self.stop_reason not in (StopReason.NONE, StopReason.SENSORS_STALE)

    def sent(self, now: float, run: bool) -> None:
        """The link sent the drive a run request (``run``) or a stop, at ``now``."""
        if run:
            self._stop_since = None
            if self._run_since is None:
                self._run_since = now
        elif self._stop_since is None:
            self._stop_since = now

    def next_check_s(self, frequency_hz: float) -> float | None:
        """When the command-against-actual check falls due for a drive now at ``frequency_hz``; None:
        the drive does what it is told, or the guard has stopped already."""
        if self.guard_alarm is not Alarm.NONE:
            return None
        if frequency_hz > 0.0 and self._stop_since is not None:
            since, bound = self._stop_since, self.settings.stop_bound_s
        elif self._short_of_speed(frequency_hz):
            since, bound = self._run_since, self.settings.start_bound_s
        else:
            return None
        return max(since, self._seen_from or since) + bound

    def _short_of_speed(self, frequency_hz: float) -> bool:
        """Told to run (since :attr:`_run_since`), the drive is below SPEED_SHARE of the command."""
        return (
            self.run_wanted
            and self._run_since is not None
            and frequency_hz < SPEED_SHARE * self.controller.command.frequency_hz
        )

    def decide(self, now: float, link: Watched) -> DriveCommand | None:
        """The guard's rules and the controller's decision at ``now``; the new command, if any."""
        c = self.controller
        s = self.settings
        seen = link.status_seen_s()
        if seen is None:
            silent, limit, why = now - self.start_s, s.startup_timeout_s, "since start"
        else:
            silent, limit, why = link.clock() - seen, s.status_timeout_s, "within the status timeout"
        fresh = self._check_sensors(now, link)
        if c.phase != "stopped" or c.cycles == 0:
            if silent > limit and self.stop_reason in (StopReason.NONE, StopReason.SENSORS_STALE):
                self._end_hold()
                self.stop_reason = StopReason.DRIVE_SILENT
                command = c.stop(f"drive silent: no valid {link.silent_what} {why}")
                self.decisions.append((now, False))
                log.warning("controller: %s at %.3f s", c.reason, now)
                return command
        obs = link.observation()
        if obs is not None and obs.drive_fault and now < self.reset_until_s + s.status_timeout_s:
            # A fault latched before this start is being reset: give the drive time to report it cleared.
            obs = dataclasses.replace(obs, drive_fault=0, drive_state="off")
        if c.needs_sensors and not fresh and not (obs is not None and obs.drive_fault):
            self._hold(now, link)  # blind: it cannot see what it decides on
            return None
        resumed = self._end_hold()
        cycles = c.cycles
        command = c.update(now, obs)
        if c.cycles != cycles:
            self.cycle_starts_s.append(now)
            if self.on_cycle_start is not None:
                self.on_cycle_start(now)
        if command is not None:
            self.decisions.append((now, command.run))
        elif resumed and c.command.run:
            self.decisions.append((now, True))  # the hold ended: run again (after the start sequence)
        faulted = obs is not None and obs.drive_fault
        if c.phase == "stopped" and faulted and self.stop_reason is StopReason.NONE:
            self.stop_reason = StopReason.DRIVE_FAULT
            why = link.fault_reason()
            if why is not None:
                c.stop(f"{why}: pulsing stopped")
            log.warning("controller: %s at %.3f s", c.reason, now)
        if not self.run_wanted:
            self._run_since = None
        if seen is None or silent > limit:
            self._seen_from = None
        elif self._seen_from is None:
            self._seen_from = now
        if obs is not None and self._seen_from is not None:  # judged on a fresh status, never a stale one
            return self._obedience(now, obs) or command
        return command

    # -- the rules --------------------------------------------------------------------------

    def _obedience(self, now: float, obs: Observation) -> DriveCommand | None:
        """Command against actual: a drive that runs on after a stop or does not start is stopped."""
        due = self.next_check_s(obs.frequency_hz)
        if due is None or now < due:
            return None
        s = self.settings
        if obs.frequency_hz > 0.0 and self._stop_since is not None:
            self.guard_alarm = Alarm.DRIVE_NOT_STOPPING
            why = (
                f"drive not stopping: told to stop at {self._stop_since:.3f} s, still at "
                f"{obs.frequency_hz:.2f} Hz after {now - self._stop_since:.3f} s "
                f"(bound {s.stop_bound_s:.3f} s: ramp-down, a status period and the margin); commanding stop"
            )
        else:
            self.guard_alarm = Alarm.DRIVE_NOT_STARTING
            target = self.controller.command.frequency_hz
            speed = "no speed" if obs.frequency_hz <= 0.0 else f"{obs.frequency_hz:.2f} Hz of {target:g} Hz"
            why = (
                f"drive not starting: told to run at {self._run_since:.3f} s, {speed} after "
                f"{now - self._run_since:.3f} s (bound {s.start_bound_s:.3f} s: ramp-up, a status period, "
                "the margin and a start sequence again); stopped"
            )
        log.warning("controller: %s at %.3f s", why, now)
        if self.stopped_for_good:
            return None  # stopped already (a drive fault, an operator): that reason stands, stop goes on
        self._end_hold()
        self.stop_reason = StopReason.DRIVE_DISOBEYS
        command = self.controller.stop(why)
        self.decisions.append((now, False))
        return command

    def _check_sensors(self, now: float, link: Watched) -> bool:
        """Whether the sensors are fresh; logs and records each change to stale."""
        seen_at = link.sensors_seen_s()
        timeout = self.settings.sensor_timeout_s
        silent_s = link.clock() - (self._clock0 if seen_at is None else seen_at)
        fresh = seen_at is not None and silent_s <= timeout
        stale = silent_s > timeout
        if stale and not self.sensors_stale:
            self.stale_log.append(now)
            log.warning(
                "controller: sensors stale at %.3f s: no valid %s%s within %g s%s",
                now,
                link.sensors_what,
                " since start" if seen_at is None else "",
                timeout,
                "" if self.controller.needs_sensors else "; the schedule keeps running on time",
            )
        elif fresh and self.sensors_stale:
            log.info("controller: sensors fresh again at %.3f s", now)
        self.sensors_stale = stale
        return fresh

    def _hold(self, now: float, link: Watched) -> None:
        if self.sensors_stale and self.stop_reason is StopReason.NONE:
            self.stop_reason = StopReason.SENSORS_STALE
        timeout = self.settings.sensor_timeout_s
        why = (
            f"sensors stale: no valid {link.sensors_what} within {timeout:g} s; drive held stopped"
            if self.sensors_stale
            else f"waiting for the first valid {link.sensors_what}; drive held stopped"
        )
        if why == self.hold_reason:
            return
        if self.hold_reason is None and self.controller.command.run:
            self.decisions.append((now, False))
        self.hold_reason = why
        self._run_since = None
        log.warning("controller: %s at %.3f s", why, now)

    def _end_hold(self) -> bool:
        """End a hold (fresh data again); whether there was one."""
        if self.hold_reason is None:
            return False
        self.hold_reason = None
        if self.stop_reason is StopReason.SENSORS_STALE:
            self.stop_reason = StopReason.NONE
        return True
