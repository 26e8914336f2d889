"""The plant and the controller as CAN nodes, on an injected python-can bus.

:class:`PlantNode` plays the vibrator drive and the hopper sensors: it receives
``DriveCommand``, sends ``DriveStatus`` and ``HopperSensors`` (and ``HopperWeight`` where the
hopper is weighed, ``[sensors] hopper_load_cells``). A plant without a level probe sends
``HS_Level = not_available``; the controller node reads that as no level (None). :class:`ControllerNode`
runs a :class:`pulsectl.control.contract.Controller` on what it receives and sends
``DriveCommand`` and ``ControllerStatus``. Both are SimPy processes that run the
same plant and controller code as ``pulsectl simulate``; neither opens a bus.

Simulated time (``virtual`` bus, :class:`PollingSource`): each node drains
``bus.recv(timeout=0)`` once per tick and stamps what it sends with ``env.now``.
Real time (:class:`simpy.rt.RealtimeEnvironment`, :class:`ThreadedSource`):
python-can's receive thread (a :class:`can.Notifier`) puts frames into a
thread-safe queue that the node's tick drains; a tick that comes late by more
than ``late_threshold_s`` is counted and logged.

Safe state of the drive: once a first valid command has armed it, a drive that
gets no valid ``DriveCommand`` within ``command_timeout_s``, or gets an invalid
one (bad CRC, frozen or jumping counter, wrong length, a value out of range),
ramps to stop and latches a fault (``DS_FaultCode``). It never starts on an
invalid frame, nor on a frame of another format (29-bit, CAN FD, remote: those
are counted as ``wrong_format`` and ignored).

Starting is a deliberate sequence, in the spirit of CiA 402's fault-reset edge
and its power-up state machine: a latched fault is reset only by a valid
command with ``DC_FaultReset = 1`` and ``DC_RunRequest = 0``; after the reset,
and after power-up, the drive starts only on a rising edge of
``DC_RunRequest`` that follows an unbroken run of valid commands with
``DC_RunRequest = 0`` lasting at least ``command_timeout_s``
(:attr:`PlantNode.ready_since_s`). A run request that comes earlier is refused
and counted, and the run of ``DC_RunRequest = 0`` must begin anew. The
controller node sends exactly that sequence (:meth:`ControllerNode.wire_command`).
Replayed frames of a faulty node with ``DC_RunRequest = 1`` therefore cannot
start the drive; a replay of a whole valid sequence can (that needs
authentication, out of scope: see the README).

The controller's end is a :class:`GuardedNode`: THE control loop of :mod:`pulsectl.control.loop`
under its :class:`~pulsectl.control.guard.Guard` (blind, it holds the drive; a silent or
disobeying drive stops it), with the node as the link; :class:`ControllerNode` is the DBC's.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import can
import simpy

from plant_model.plant import DRIVE_STATES, HopperPlant, Observation
from pulsectl.canbus.codec import Decoded, MessageCodec, Received
from pulsectl.canbus.faults import FaultInjector
from pulsectl.canbus.simbus import SimulatedBus, SimulatedFrame
from pulsectl.control.contract import Alarm, Controller, StopReason
from pulsectl.control.controller import PHASES
from pulsectl.control.guard import Guard, GuardSettings
from pulsectl.control.link import SENSOR_OFFSET_S
from pulsectl.control.loop import control_process
from pulsectl.errors import PulsectlError

log = logging.getLogger(__name__)

_DBC = MessageCodec()
#: DS_FaultCode values, by name from the DBC's value table.
FAULT_COMMAND_TIMEOUT, FAULT_COMMAND_CRC, FAULT_COMMAND_COUNTER, FAULT_COMMAND_INVALID = (
    _DBC.value_of("DriveStatus", "DS_FaultCode", name)
    for name in ("command_timeout", "command_crc", "command_counter", "command_invalid")
)
_FAULT_OF_REJECTION = {
    "bad_crc": FAULT_COMMAND_CRC,
    "counter_repeated": FAULT_COMMAND_COUNTER,
    "counter_jump": FAULT_COMMAND_COUNTER,
    "counter_resync": FAULT_COMMAND_COUNTER,
    "wrong_length": FAULT_COMMAND_INVALID,
    "out_of_range": FAULT_COMMAND_INVALID,
}
#: CS_Mode of a mode the DBC's value table does not name (a mode of one's own).
OTHER_MODE = "other"
#: HopperSensors cycles without a valid frame before the sensors count as stale (default of sensor_timeout_s).
SENSOR_TIMEOUT_CYCLES = 3
#: "No switch scheduled" on the wire (the largest CS_TimeToSwitch the DBC allows).
NO_SWITCH_S = _DBC.signal("ControllerStatus", "CS_TimeToSwitch").maximum
#: The name the DBC's value table of HS_Level gives the value of a hopper without a level probe.
NOT_AVAILABLE = "not_available"
#: Level switches HopperSensors carries (one bit each of HS_LevelSwitches).
LEVEL_SWITCH_BITS = _DBC.signal("HopperSensors", "HS_LevelSwitches").length


def wire_digits(message: str, signal: str) -> int:
    """Decimals of the DBC's scale of a signal (0.01 -> 2): what a value is rounded to on the wire."""
    return max(0, round(-math.log10(_DBC.signal(message, signal).scale)))


class DbcLimitError(PulsectlError, ValueError):
    """A scenario asks for more than the DBC's message set can carry."""


class BusError(PulsectlError, OSError):
    """The bus went away or refused a frame."""


class PollingSource:
    """Frames of a bus read by ``recv(timeout=0)`` (simulated time: never blocks SimPy)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self._take_all = bus.take_all if isinstance(bus, SimulatedBus) else None

    def drain(self) -> list[tuple[float | None, can.Message]]:
        """Frames waiting now, each with None for its arrival (it arrived at the drain's time)."""
        if self._take_all is not None:  # the simulated-time bus hands them over at once
            try:
                return [(None, msg) for msg in self._take_all()]
            except can.CanError as exc:
                raise BusError(f"cannot receive from {self.bus.channel_info}: {exc}") from exc
        out = []
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                raise BusError(f"cannot receive from {self.bus.channel_info}: {exc}") from exc
            if msg is None:
                return out
            out.append((None, msg))

    def close(self) -> None:
        pass


class ThreadedSource(can.Listener):
    """Frames from python-can's receive thread, through a thread-safe queue (real time)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self._queue: queue.SimpleQueue[tuple[float, can.Message]] = queue.SimpleQueue()
        self._error: Exception | None = None
        self.notifier = can.Notifier(bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        # Stamped on arrival: freshness is judged on the wall clock, not on when the tick drains it.
        self._queue.put((time.monotonic(), msg))

    def on_error(self, exc: Exception) -> None:
        # Keep the thread's error for the SimPy side to raise; a raising listener kills the thread.
        self._error = exc

    def drain(self) -> list[tuple[float, can.Message]]:
        if self._error is not None:
            raise BusError(f"the bus went away: {' '.join(str(self._error).split())}") from self._error
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self.notifier.stop(timeout=1.0)


class Lateness:
    """How late a real-time node's ticks come against the wall clock, and the log when it falls behind.

    :meth:`check` after each wake: the lag of ``env.now`` behind the wall clock (a
    ``RealtimeEnvironment`` maps its time from ``sync()`` on; another env from this object's
    making). A lag over ``threshold_s`` counts as a late tick and is logged, at most every 10 s.
    """

    def __init__(self, env: simpy.Environment, name: str, threshold_s: float) -> None:
        self.env = env
        self.name = name
        self.threshold_s = threshold_s
        self.late_ticks = 0
        #: The most a tick came after its time on the wall clock, in s.
        self.max_s = 0.0
        self._wall0 = time.monotonic()
        self._sim0 = float(env.now)
        self._last_log = -math.inf

    def check(self) -> None:
        env = self.env
        real_start = getattr(env, "real_start", self._wall0)
        env_start = getattr(env, "env_start", self._sim0)
        lag = time.monotonic() - (real_start + (env.now - env_start) * getattr(env, "factor", 1.0))
        self.max_s = max(self.max_s, lag)
        if lag > self.threshold_s:
            self.late_ticks += 1
            if time.monotonic() - self._last_log > 10.0:
                self._last_log = time.monotonic()
                log.warning(
                    "%s is falling behind real time: %.1f ms late (%d late ticks)",
                    self.name,
                    lag * 1e3,
                    self.late_ticks,
                )


class CanNode:
    """What both nodes share: protected sending with fault injection, checked receiving, lateness.

    Parameters
    ----------
    env : simpy.Environment
    bus : can.BusABC
        Injected; the node never opens or shuts it down.
    realtime : bool
        Stamp frames with wall-clock time, read them through :class:`ThreadedSource`,
        and count late ticks.
    faults : FaultInjector, optional
    on_frame : callable, optional
        Called with every frame sent or received (a :class:`can.Logger`, say).
    """

    name = "node"

    def __init__(
        self,
        env: simpy.Environment,
        bus: can.BusABC,
        *,
        realtime: bool = False,
        faults: FaultInjector | None = None,
        on_frame: Callable[[can.Message], None] | None = None,
        late_threshold_s: float = 0.005,
    ) -> None:
        self.env = env
        self.bus = bus
        self.realtime = realtime
        self.codec = MessageCodec()
        self.faults = faults or FaultInjector()
        self.on_frame = on_frame
        self.source = ThreadedSource(bus) if realtime else PollingSource(bus)
        self.sent: Counter[str] = Counter()
        self.lateness = Lateness(env, self.name, late_threshold_s)
        self._last_counter: dict[str, int] = {}
        self._formats: dict[str, Any] = {}

    # -- sending ----------------------------------------------------------------

    def send(self, name: str, **signals: float) -> None:
        if not self.faults.faults:  # the common case: nothing to inject
            self._transmit(name, *self.codec.encode_values(name, signals))
            return
        now = self.env.now
        if self.faults.drop(name, now):
            return
        counter = self._last_counter.get(name) if self.faults.freeze_counter(name, now) else None
        frame_id, data = self.codec.encode(name, counter=counter, **signals)
        self._last_counter[name] = data[1] & 0x0F
        data = self.faults.mangle(name, now, data)
        delay = self.faults.delay_s(name, now)
        if delay > 0.0:
            self.env.process(self._send_later(delay, name, frame_id, data))
        else:
            self._transmit(name, frame_id, data)

    def _send_later(self, delay: float, name: str, frame_id: int, data: bytes):
        yield self.env.timeout(delay)
        self._transmit(name, frame_id, data)

    def _transmit(self, name: str, frame_id: int, data: bytes) -> None:
        fmt = self._formats.get(name) or self._formats.setdefault(name, self.codec.frame_format(name))
        if self.realtime or self.on_frame is not None:
            msg = can.Message(
                arbitration_id=frame_id,
                data=data,
                is_extended_id=fmt.is_extended_id,
                is_fd=fmt.is_fd,
                timestamp=time.time() if self.realtime else float(self.env.now),
                check=self.realtime,  # in simulated time the frames come from the DBC's codec alone
            )
        else:  # simulated time, nothing records the frame: the light one
            msg = SimulatedFrame(float(self.env.now), frame_id, fmt.is_extended_id, fmt.is_fd, data)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise BusError(f"{self.name}: cannot send {name} on {self.bus.channel_info}: {exc}") from exc
        self.sent[name] += 1
        if self.on_frame is not None:
            self.on_frame(msg)

    # -- receiving --------------------------------------------------------------

    def clock(self) -> float:
        """The node's time for freshness: the wall clock in real time, ``env.now`` in simulation."""
        return time.monotonic() if self.realtime else float(self.env.now)

    def receive_all(self) -> None:
        frames = self.source.drain()
        if not frames:
            return
        now = self.clock()  # the drain's time, for frames without an arrival stamp of their own
        receive = self.codec.receive_frame
        for arrival, msg in frames:
            if self.realtime and self.on_frame is not None:
                self.on_frame(msg)
            verdict = receive(
                msg.arbitration_id,
                msg.data,
                now if arrival is None else arrival,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.is_extended_id,
                msg.is_fd,
            )
            if verdict.reason is None:  # accepted
                self.on_decoded(verdict)
            else:
                self.on_rejected(msg, verdict)

    def on_decoded(self, frame: Decoded) -> None:  # pragma: no cover - overridden
        pass

    def on_rejected(self, msg: can.Message, verdict: Received) -> None:
        pass

    # -- time ---------------------------------------------------------------------

    def check_lateness(self) -> None:
        if self.realtime:
            self.lateness.check()

    @property
    def late_ticks(self) -> int:
        return self.lateness.late_ticks

    @property
    def max_lateness_s(self) -> float:
        return self.lateness.max_s

    def close(self) -> None:
        self.source.close()

    def stats(self) -> dict[str, Any]:
        return {
            "sent": dict(self.sent),
            **self.codec.counts(),
            "faults_applied": dict(self.faults.applied),
            "late_ticks": self.late_ticks,
            "max_lateness_s": self.max_lateness_s if self.realtime else None,
        }


class PlantNode(CanNode):
    """The simulated vibrator drive and hopper sensors on the bus.

    Parameters
    ----------
    plant : HopperPlant
    command_timeout_s : float
        Longest silence between valid drive commands before the safe state; also
        how long valid commands with ``DC_RunRequest = 0`` must last before a
        run request may start the drive.
    poll_s : float
        Receive tick; commands take effect at the first tick after they arrive.
    """

    name = "plant"

    def __init__(
        self,
        env: simpy.Environment,
        plant: HopperPlant,
        bus: can.BusABC,
        *,
        command_timeout_s: float = 0.06,
        poll_s: float = 0.005,
        offset_s: float = SENSOR_OFFSET_S,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, bus, **kwargs)
        self.plant = plant
        self.command_timeout_s = command_timeout_s
        self.poll_s = poll_s
        self.last_command_s: float | None = None
        self.applied: tuple[bool, float] | None = None
        #: Receive time of the first of the present unbroken run of valid commands with
        #: DC_RunRequest = 0 (None: no such run; the drive is not ready to start).
        self.ready_since_s: float | None = None
        #: Run requests and resets the drive did not honour, by why.
        self.refused: Counter[str] = Counter()
        #: Times the drive started from standstill on a run request (the rising edges honoured).
        self.start_log: list[float] = []
        self.fault_log: list[tuple[float, int]] = []
        self._wake: simpy.Event | None = None
        self._guard: simpy.Event | None = None
        self._idle_from = 0.0
        switches = plant.config.sensors.level_switches
        if len(switches) > LEVEL_SWITCH_BITS:
            raise DbcLimitError(
                f"[sensors] level_switches: HopperSensors carries at most {LEVEL_SWITCH_BITS} level switches "
                f"(HS_LevelSwitches in the DBC), got {len(switches)}: {list(switches)}"
            )
        self._state_code = {
            state: self.codec.value_of("DriveStatus", "DS_State", state) for state in DRIVE_STATES
        }
        self._frequency_digits = wire_digits("DriveStatus", "DS_ActualFrequency")
        self._frequency_max = self.codec.signal("DriveStatus", "DS_ActualFrequency").maximum
        self._mass_digits = wire_digits("HopperSensors", "HS_LoadCellMass")
        self._mass_max = self.codec.signal("HopperSensors", "HS_LoadCellMass").maximum
        self._level_digits = wire_digits("HopperSensors", "HS_Level")
        self._no_level = self.codec.named_value("HopperSensors", "HS_Level", NOT_AVAILABLE)
        self._hopper_digits = wire_digits("HopperWeight", "HW_Mass")
        self._hopper_max = self.codec.signal("HopperWeight", "HW_Mass").maximum
        self._command_id = self.codec.message("DriveCommand").frame_id
        env.process(self._receive(offset_s))
        sent = ("DriveStatus", "HopperSensors")
        if plant.config.sensors.hopper_load_cells:
            sent += ("HopperWeight",)
        for name in sent:
            env.process(self._periodic(name, offset_s))

    @property
    def running(self) -> bool:
        """The drive follows run requests (it took a rising edge and has not stopped or tripped since)."""
        return bool(self.applied and self.applied[0])

    def _receive(self, offset_s: float):
        yield self.env.timeout(offset_s)
        realtime = self.realtime
        # A bus that says when a frame is queued (the simulated-time bus): idle ticks are skipped.
        skip = not realtime and getattr(self.bus, "on_queued", False) is None
        if skip:
            self.bus.on_queued = self._frame_queued
        while True:
            if realtime:
                self.check_lateness()
            self.receive_all()
            if (
                self.last_command_s is not None
                and not self.plant.fault
                and self.clock() - self.last_command_s > self.command_timeout_s
            ):
                self._trip(FAULT_COMMAND_TIMEOUT, "no valid DriveCommand within the command timeout")
            yield self._idle() if skip else self.env.timeout(self.poll_s)

    # -- skipping idle ticks (simulated time) ------------------------------------
    #
    # The ticks stay where they were (offset_s + k * poll_s, summed as SimPy sums
    # them); only those that would find no frame and trip nothing are not run. The
    # node sleeps until the first tick at or after a frame's arrival, or until the
    # tick before the command timeout could trip (from there it ticks as before).

    def _idle(self) -> simpy.Event:
        env, poll = self.env, self.poll_s
        self._idle_from = env.now + poll  # the next tick
        self._wake = wake = env.event()
        if self.last_command_s is not None and not self.plant.fault and self._guard is None:
            tick, before = self._idle_from, None
            while tick - self.last_command_s <= self.command_timeout_s:  # the tick that would trip
                before, tick = tick, tick + poll
            if before is None:  # it trips at the next tick: tick to it
                self._schedule_wake(self._idle_from)
                return wake
            self._guard = env.timeout(before - env.now)
            self._guard.callbacks.append(self._guard_fired)
        return wake

    def _guard_fired(self, event: simpy.Event) -> None:
        self._guard = None
        if not self._wake.triggered:
            self._schedule_wake(self.env.now)

    def _frame_queued(self) -> None:
        if self._wake is None or self._wake.triggered:
            return
        tick, now, poll = self._idle_from, self.env.now, self.poll_s
        while tick < now:
            tick += poll
        self._schedule_wake(tick)

    def _schedule_wake(self, at_s: float) -> None:
        """Resume the receive loop at ``at_s`` (a tick time), exactly where the float allows."""
        env, now = self.env, self.env.now
        delay = at_s - now
        for _ in range(4):  # now + (at - now) is at itself but where rounding says otherwise
            if now + delay == at_s or delay <= 0.0:
                break
            delay = math.nextafter(delay, math.inf if now + delay < at_s else -math.inf)
        wake = self._wake
        wake._ok, wake._value = True, None  # triggered, as Timeout does, and scheduled at the tick
        env.schedule(wake, delay=max(delay, 0.0))

    def _periodic(self, name: str, offset_s: float):
        yield self.env.timeout(offset_s)
        cycle = self.codec.cycle_time_s(name)
        while True:
            if name == "DriveStatus":  # the drive's own report: no sensor is read for it
                state, frequency_hz, fault = self.plant.drive_status()
                self.send(
                    name,
                    DS_State=self._state_code[state],
                    DS_ActualFrequency=min(round(frequency_hz, self._frequency_digits), self._frequency_max),
                    DS_FaultCode=fault,
                )
            elif name == "HopperWeight":  # the hopper's own load cells, read alone
                mass = self.plant.weigh_hopper() or 0.0
                self.send(name, HW_Mass=min(round(mass, self._hopper_digits), self._hopper_max))
            else:
                obs = self.plant.observe()
                bits = sum(1 << i for i, on in enumerate(obs.switches) if on)
                level = obs.level_psi
                self.send(
                    name,
                    HS_LevelSwitches=bits,
                    HS_LoadCellMass=min(round(obs.mass_kg, self._mass_digits), self._mass_max),
                    HS_Level=self._no_level if level is None else round(level, self._level_digits),
                )
            yield self.env.timeout(self.faults.cycle_s(name, self.env.now, cycle))

    def on_decoded(self, frame: Decoded) -> None:
        if frame.name != "DriveCommand":
            return
        s = frame.signals
        t = frame.timestamp
        self.last_command_s = t
        run, reset, frequency_hz = bool(s["DC_RunRequest"]), bool(s["DC_FaultReset"]), s["DC_TargetFrequency"]
        if self.plant.fault:
            if reset and not run:
                self.plant.reset()
                self.applied = None
                self.ready_since_s = t
                log.info("plant: drive fault reset at %.3f s", self.env.now)
            elif reset:
                self._refuse("reset_with_run_request", "a fault reset needs DC_RunRequest = 0")
            return
        if not run:
            if self.ready_since_s is None:
                self.ready_since_s = t
            self._apply(False, frequency_hz)
        elif self.running:
            self._apply(True, frequency_hz)
        elif self.ready_since_s is not None and t - self.ready_since_s >= self.command_timeout_s - 1e-9:
            self.start_log.append(self.env.now)
            self._apply(True, frequency_hz)
        else:
            self.ready_since_s = None
            self._refuse(
                "run_before_ready",
                f"it needs valid commands with DC_RunRequest = 0 for {self.command_timeout_s:g} s first",
            )

    def _apply(self, run: bool, frequency_hz: float) -> None:
        wanted = (run, frequency_hz)
        if wanted != self.applied:
            self.applied = wanted
            if run or self.plant.run_requested:  # a stop to a drive at rest is no edge
                self.plant.command(*wanted)

    def _refuse(self, why: str, rule: str) -> None:
        if not self.refused[why]:
            log.warning("plant: run request refused at %.3f s: %s", self.env.now, rule)
        self.refused[why] += 1

    def on_rejected(self, msg: can.Message, verdict: Received) -> None:
        if msg.arbitration_id != self._command_id:
            return
        reason = verdict.reason
        if reason not in _FAULT_OF_REJECTION:
            return  # another format (wrong_format): not this DriveCommand
        self.ready_since_s = None
        if not self.plant.fault:
            self._trip(_FAULT_OF_REJECTION[reason], f"invalid DriveCommand ({reason})")

    def _trip(self, code: int, why: str) -> None:
        self.plant.trip(code)
        self.applied = None
        self.ready_since_s = None
        self.fault_log.append((self.env.now, code))
        log.warning("plant: drive to safe state at %.3f s, fault %d: %s", self.env.now, code, why)

    def stats(self) -> dict[str, Any]:
        return super().stats() | {"refused": dict(self.refused), "drive_starts": len(self.start_log)}


class GuardedNode(CanNode):
    """What every profile's controller end shares, and nothing of a profile's wire: the controller
    under its :class:`~pulsectl.control.guard.Guard`, run by THE control loop
    (:func:`~pulsectl.control.loop.control_process`), with the node as its link.

    A profile's end (the DBC's :class:`ControllerNode`, the CANopen master) gives what it receives
    (:meth:`status_seen_s`, :meth:`sensors_seen_s`, :meth:`observation`), what it sends
    (:meth:`transmit`) and how long it sleeps (:meth:`wait`); it maps the guard's
    :class:`~pulsectl.control.contract.StopReason` and :class:`~pulsectl.control.contract.Alarm`
    names to its own codes.
    """

    name = "controller"
    #: What the drive sends that shows it is there (the drive-silent reason names it).
    silent_what = "drive status"
    #: What carries the sensors (the stale-sensor reasons name it).
    sensors_what = "sensor reading"

    def __init__(
        self,
        env: simpy.Environment,
        controller: Controller,
        bus: can.BusABC,
        settings: GuardSettings,
        *,
        reset_until_s: float,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, bus, **kwargs)
        self.controller = controller
        self.start_s = float(env.now)
        self.guard = Guard(
            controller, settings, start_s=self.start_s, reset_until_s=reset_until_s, clock0=self.clock()
        )
        self.status_timeout_s = settings.status_timeout_s
        self.startup_timeout_s = settings.startup_timeout_s
        self.sensor_timeout_s = settings.sensor_timeout_s
        self.status_time_s: float | None = None
        self.sensors_time_s: float | None = None

    def run(self) -> None:
        """Start the control loop (a profile's constructor calls it last)."""
        self.env.process(control_process(self.env, self.guard, self))

    # -- the guard's view (control.guard.Watched) -----------------------------------------

    def status_seen_s(self) -> float | None:
        return self.status_time_s

    def sensors_seen_s(self) -> float | None:
        return self.sensors_time_s

    def fault_reason(self) -> str | None:
        return None

    def started(self):
        return
        yield

    def receive(self) -> None:
        self.check_lateness()
        self.receive_all()

    # -- the guard's state, as the node reports it ----------------------------------------

    @property
    def reset_until_s(self) -> float:
        return self.guard.reset_until_s

    @reset_until_s.setter
    def reset_until_s(self, value: float) -> None:
        self.guard.reset_until_s = value

    @property
    def reason(self) -> str:
        """Why the controller does what it does: the hold's reason while it holds, else the controller's."""
        return self.guard.reason

    @property
    def alarm(self) -> str:
        """The guard's alarm (sensors stale, a disobeying drive), else the controller's."""
        return self.guard.alarm

    @property
    def hold_reason(self) -> str | None:
        return self.guard.hold_reason

    @property
    def sensors_stale(self) -> bool:
        return self.guard.sensors_stale

    @property
    def stale_log(self) -> list[float]:
        return self.guard.stale_log

    @property
    def decisions(self) -> list[tuple[float, bool]]:
        return self.guard.decisions

    @property
    def cycle_starts_s(self) -> list[float]:
        return self.guard.cycle_starts_s

    def stop_for_good(self, reason: StopReason, why: str) -> None:
        """Stop pulsing for ``reason`` (what the link found itself: an SDO refused, no answer)."""
        self.guard.stop_reason = reason
        self.controller.stop(why)
        self.guard.decisions.append((self.env.now, False))
        log.warning("controller: %s", why)

    def stats(self) -> dict[str, Any]:
        return super().stats() | {
            "sensors_stale": self.sensors_stale,
            "sensors_stale_at_s": list(self.stale_log),
            "alarm": str(self.alarm),
        }


class ControllerNode(GuardedNode):
    """The pulse controller on the DBC's bus: reads drive status and sensors, commands the drive.

    Parameters
    ----------
    controller : Controller
    status_timeout_s : float
        Longest silence of valid ``DriveStatus`` frames before the drive counts as
        silent and the controller stops pulsing; armed by the first valid one.
    startup_timeout_s : float
        How long the drive may take to send its first valid ``DriveStatus`` (the
        nodes may be started in either order).
    reset_faults_on_start_s : float
        Send ``DC_FaultReset = 1`` (with ``DC_RunRequest = 0``) during this first
        stretch (a latched fault of an earlier run is cleared on start-up).
    command_timeout_s : float
        The drive's command timeout: before each run request the node sends
        ``DC_RunRequest = 0`` for this long plus two command cycles (the drive's
        start sequence; the margin covers the jitter of the frames' arrival).
    sensor_timeout_s : float, optional
        Longest silence of valid ``HopperSensors`` frames before the sensors count
        as stale; default :data:`SENSOR_TIMEOUT_CYCLES` cycles of the DBC's
        ``HopperSensors``. Counted from the start until the first one arrives.
    ramp_up_s, ramp_down_s : float
        The drive's ramps (``[drive]``): the guard's command-against-actual bounds.
    """

    silent_what = "DriveStatus"
    sensors_what = "HopperSensors"

    def __init__(
        self,
        env: simpy.Environment,
        controller: Controller,
        bus: can.BusABC,
        *,
        status_timeout_s: float = 0.1,
        startup_timeout_s: float = 10.0,
        reset_faults_on_start_s: float = 0.1,
        command_timeout_s: float = 0.06,
        sensor_timeout_s: float | None = None,
        ramp_up_s: float = 0.0,
        ramp_down_s: float = 0.0,
        **kwargs: Any,
    ) -> None:
        if sensor_timeout_s is None:
            sensor_timeout_s = SENSOR_TIMEOUT_CYCLES * _DBC.cycle_time_s("HopperSensors")
        cycle = _DBC.cycle_time_s("DriveCommand")
        #: How long DC_RunRequest = 0 goes out before each run request (the drive's start sequence).
        self.start_hold_s = command_timeout_s + 2 * cycle
        settings = GuardSettings(
            status_timeout_s=status_timeout_s,
            startup_timeout_s=startup_timeout_s,
            sensor_timeout_s=sensor_timeout_s,
            ramp_up_s=ramp_up_s,
            ramp_down_s=ramp_down_s,
            status_period_s=_DBC.cycle_time_s("DriveStatus"),
            # A refused run request is sent again after two status timeouts and a start hold.
            start_allowance_s=2 * status_timeout_s + self.start_hold_s + cycle,
        )
        super().__init__(
            env, controller, bus, settings, reset_until_s=env.now + reset_faults_on_start_s, **kwargs
        )
        self.status: dict[str, float] | None = None
        self.sensors: dict[str, float] | None = None
        #: The last valid HopperWeight's mass and receive time (a weighed hopper), None before one.
        self.hopper_mass_kg: float | None = None
        self.hopper_mass_time_s: float | None = None
        #: The earliest time the node sends its first run request.
        self.first_run_s = self.reset_until_s + self.start_hold_s
        #: Start sequences sent again because the drive did not follow a run request.
        self.restarts = 0
        # DC_RunRequest = 0 (and no reset) has gone out since: the start sequence counts from the reset's end.
        self._low_since_s = self.reset_until_s
        self._high_since_s: float | None = None
        self._high_since_clock = math.inf
        self._cycle_s = cycle
        self._next_tick = float(env.now)
        self._sent_wire: tuple[int, int, float] | None = None
        # The wire's facts, from the DBC: value tables by name, ranges and resolutions.
        codec = self.codec
        self._state_name = codec.choices("DriveStatus")["DS_State"]
        self._stop_code = {r: codec.value_of("ControllerStatus", "CS_StopReason", r) for r in StopReason}
        self._state_off = codec.value_of("DriveStatus", "DS_State", "off")
        self._state_fault = codec.value_of("DriveStatus", "DS_State", "fault")
        self._no_level = codec.named_value("HopperSensors", "HS_Level", NOT_AVAILABLE)
        self._modes = codec.choices("ControllerStatus")["CS_Mode"]
        self._other_mode = codec.value_of("ControllerStatus", "CS_Mode", OTHER_MODE)
        self._phase_code = {p: codec.value_of("ControllerStatus", "CS_Phase", p) for p in PHASES}
        self._alarms = {name: code for code, name in codec.choices("ControllerStatus")["CS_Alarm"].items()}
        self._tts_digits = wire_digits("ControllerStatus", "CS_TimeToSwitch")
        self._tts_step = codec.signal("ControllerStatus", "CS_TimeToSwitch").scale
        self._cycles_max = int(codec.signal("ControllerStatus", "CS_CycleCount").maximum)
        self.run()
        env.process(self._status_loop())

    @property
    def stop_reason(self) -> int:
        """CS_StopReason: the guard's stop reason as the DBC's value table codes it."""
        return self._stop_code[self.guard.stop_reason]

    def mode_code(self, mode: str) -> int:
        """CS_Mode of ``mode``: its value in the DBC's table, or ``other`` where the DBC names it not."""
        for code, name in self._modes.items():
            if name == mode:
                return code
        return self._other_mode

    def on_decoded(self, frame: Decoded) -> None:
        if frame.name == "DriveStatus":
            self.status, self.status_time_s = frame.signals, frame.timestamp
        elif frame.name == "HopperSensors":
            self.sensors, self.sensors_time_s = frame.signals, frame.timestamp
        elif frame.name == "HopperWeight":
            self.hopper_mass_kg, self.hopper_mass_time_s = frame.signals["HW_Mass"], frame.timestamp

    def observation(self) -> Observation | None:
        if self.status is None:
            return None
        st, se = self.status, self.sensors or {}
        state = int(st["DS_State"])
        bits = int(se.get("HS_LevelSwitches", 0))
        level = se.get("HS_Level", math.nan)
        # When the sensors were read: the last HopperSensors' age on the node's clock, in env time.
        age = 0.0 if self.sensors_time_s is None else max(self.clock() - self.sensors_time_s, 0.0)
        return Observation(
            time_s=self.env.now - age,
            mass_kg=se.get("HS_LoadCellMass", math.nan),
            level_psi=None if level == self._no_level else level,
            switches=tuple(bool(bits >> i & 1) for i in range(LEVEL_SWITCH_BITS)),
            drive_state=self._state_name.get(state, "fault"),
            frequency_hz=st["DS_ActualFrequency"],
            drive_fault=int(st["DS_FaultCode"]) or (1 if state == self._state_fault else 0),
            hopper_mass_kg=None if self.hopper_mass_time_s is None else self._fresh_hopper_mass(),
        )

    def _fresh_hopper_mass(self) -> float | None:
        """The weighed hopper's mass, None where no valid HopperWeight came within the sensor timeout."""
        t = self.hopper_mass_time_s
        if t is None or self.clock() - t > self.sensor_timeout_s:
            return None
        return self.hopper_mass_kg

    def wire_command(self) -> tuple[int, int, float]:
        """(DC_RunRequest, DC_FaultReset, DC_TargetFrequency) to send now: the drive's start sequence.

        The fault reset goes out (with DC_RunRequest = 0) during the start-up stretch;
        a run request only after DC_RunRequest = 0 without a reset has gone out for
        :attr:`start_hold_s` (:attr:`first_run_s` on: start-up stretch plus that).
        """
        now = self.env.now
        cmd = self.controller.command
        reset = now < self.reset_until_s
        run = cmd.run and self.hold_reason is None and not reset
        if run and self._high_since_s is None and now - self._low_since_s < self.start_hold_s - 1e-9:
            run = False
        return int(run), int(reset), cmd.frequency_hz

    def _drive_ignores_run(self) -> bool:
        """The drive reports off, with no fault, well after a run request went out: it refused the edge.

        "Well after": two status timeouts, so that a drive that is merely late to act or to
        report (a loaded real-time node) is not taken for one that refused.
        """
        st = self.status
        return (
            self._high_since_s is not None
            and st is not None
            and self.status_time_s is not None
            and self.status_time_s - self._high_since_clock > 2 * self.status_timeout_s
            and int(st["DS_State"]) == self._state_off
            and not int(st["DS_FaultCode"])
            and self.controller.command.frequency_hz > 0.0
        )

    def _send_command(self) -> None:
        if self._drive_ignores_run():
            # A drive that came up after our start sequence (or lost it) waits for a new one.
            self.restarts += 1
            self._high_since_s, self._low_since_s = None, self.env.now
            log.info("controller: the drive did not follow the run request; start sequence again")
        run, reset, frequency_hz = self.wire_command()
        if run and self._high_since_s is None:
            # On env time for the wire sequence, on the node's clock to compare with receive times.
            self._high_since_s, self._high_since_clock = self.env.now, self.clock()
        elif not run and self._high_since_s is not None:
            self._high_since_s, self._low_since_s = None, self.env.now
        self._sent_wire = (run, reset, frequency_hz)
        self.send("DriveCommand", DC_RunRequest=run, DC_FaultReset=reset, DC_TargetFrequency=frequency_hz)
        self.guard.sent(self.env.now, bool(run))

    def transmit(self, now: float, command: Any) -> None:
        """DriveCommand every cycle, and at once on a decision between cycles."""
        if now >= self._next_tick - 1e-12:
            self._send_command()
            self._next_tick += self.faults.cycle_s("DriveCommand", now, self._cycle_s)
            if self._next_tick <= now:  # fell behind by more than a cycle: lay the grid anew
                self._next_tick = now + self._cycle_s
        elif self.wire_command() != self._sent_wire:
            self._send_command()  # a decision between cycles goes out at once

    def wait(self, now: float) -> simpy.Event:
        next_tick = self._next_tick
        wait = self.env.timeout(max(next_tick - now, 0.0))
        deadline = self.controller.next_deadline_s
        # A deadline not after now was just decided on (or the node holds the controller): no spin.
        if deadline is not None and now < deadline < next_tick:
            wait = self.env.any_of([wait, self.env.timeout(max(deadline - now, 0.0))])
        return wait

    def _status_loop(self):
        cycle = self.codec.cycle_time_s("ControllerStatus")
        while True:
            c = self.controller
            tts = None if self.hold_reason else c.time_to_switch_s(self.env.now)
            self.send(
                "ControllerStatus",
                CS_Mode=self.mode_code(c.mode),
                CS_Phase=self._phase_code["stopped" if self.hold_reason else c.phase],
                CS_TimeToSwitch=NO_SWITCH_S
                if tts is None
                else min(round(tts, self._tts_digits), NO_SWITCH_S - self._tts_step),
                CS_CycleCount=min(c.cycles, self._cycles_max),
                CS_StopReason=self.stop_reason,
                CS_SensorsStale=int(self.sensors_stale),
                CS_Alarm=self._alarms.get(self.alarm, self._alarms[Alarm.NONE]),
            )
            yield self.env.timeout(self.faults.cycle_s("ControllerStatus", self.env.now, cycle))

    def stats(self) -> dict[str, Any]:
        return super().stats() | {
            "stop_reason": self.stop_reason,
            "stop_reason_name": str(self.guard.stop_reason),
            "start_sequence_s": self.first_run_s - self.start_s,
            "start_sequences_again": self.restarts,
        }
