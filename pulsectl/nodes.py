"""The plant and the controller as CAN nodes, on an injected python-can bus.

:class:`PlantNode` plays the vibrator drive and the hopper sensors: it receives
``DriveCommand``, sends ``DriveStatus`` and ``HopperSensors``. :class:`ControllerNode`
runs :class:`pulsectl.controller.PulseController` on what it receives and sends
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
ramps to stop and latches a fault (``DS_FaultCode``) until a valid command with
``DC_FaultReset = 1``. It never starts on an invalid frame.
"""

from __future__ import annotations

import dataclasses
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
from pulsectl.can_codec import Decoded, MessageCodec
from pulsectl.controller import MODES, PHASES, PulseController
from pulsectl.errors import PulsectlError
from pulsectl.faults import FaultInjector

log = logging.getLogger(__name__)

#: DS_FaultCode values (the DBC's VAL_ table).
FAULT_COMMAND_TIMEOUT, FAULT_COMMAND_CRC, FAULT_COMMAND_COUNTER, FAULT_COMMAND_INVALID = 1, 2, 3, 4
_FAULT_OF_REJECTION = {
    "bad_crc": FAULT_COMMAND_CRC,
    "counter_repeated": FAULT_COMMAND_COUNTER,
    "counter_jump": FAULT_COMMAND_COUNTER,
    "wrong_length": FAULT_COMMAND_INVALID,
    "out_of_range": FAULT_COMMAND_INVALID,
}
#: CS_StopReason values.
STOP_NONE, STOP_DRIVE_FAULT, STOP_DRIVE_SILENT, STOP_OPERATOR = 0, 1, 2, 3
#: "No switch scheduled" on the wire (the largest CS_TimeToSwitch).
NO_SWITCH_S = 6553.5


class BusError(PulsectlError, OSError):
    """The bus went away or refused a frame."""


class PollingSource:
    """Frames of a bus read by ``recv(timeout=0)`` (simulated time: never blocks SimPy)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def drain(self) -> list[tuple[float | None, can.Message]]:
        """Frames waiting now, each with None for its arrival (it arrived at the drain's time)."""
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
        self.late_ticks = 0
        self.max_lateness_s = 0.0
        self.late_threshold_s = late_threshold_s
        self._last_counter: dict[str, int] = {}
        self._wall0 = time.monotonic()
        self._sim0 = float(env.now)
        self._last_late_log = -math.inf

    # -- sending ----------------------------------------------------------------

    def send(self, name: str, **signals: float) -> None:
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
        msg = can.Message(
            arbitration_id=frame_id,
            data=data,
            is_extended_id=False,
            timestamp=time.time() if self.realtime else float(self.env.now),
            check=True,
        )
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
        for arrival, msg in self.source.drain():
            if self.realtime and self.on_frame is not None:
                self.on_frame(msg)
            decoded = self.codec.receive(
                msg.arbitration_id,
                bytes(msg.data),
                timestamp=self.clock() if arrival is None else arrival,
                is_remote=msg.is_remote_frame,
                is_error=msg.is_error_frame,
            )
            if decoded is not None:
                self.on_decoded(decoded)
            else:
                self.on_rejected(msg)

    def on_decoded(self, frame: Decoded) -> None:  # pragma: no cover - overridden
        pass

    def on_rejected(self, msg: can.Message) -> None:
        pass

    # -- time ---------------------------------------------------------------------

    def check_lateness(self) -> None:
        if not self.realtime:
            return
        # RealtimeEnvironment maps env time to the wall clock from env.sync() on.
        real_start = getattr(self.env, "real_start", self._wall0)
        env_start = getattr(self.env, "env_start", self._sim0)
        factor = getattr(self.env, "factor", 1.0)
        lag = time.monotonic() - (real_start + (self.env.now - env_start) * factor)
        self.max_lateness_s = max(self.max_lateness_s, lag)
        if lag > self.late_threshold_s:
            self.late_ticks += 1
            if time.monotonic() - self._last_late_log > 10.0:
                self._last_late_log = time.monotonic()
                log.warning(
                    "%s is falling behind real time: %.1f ms late (%d late ticks)",
                    self.name,
                    lag * 1e3,
                    self.late_ticks,
                )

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
        Longest silence between valid drive commands before the safe state.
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
        offset_s: float = 0.001,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, bus, **kwargs)
        self.plant = plant
        self.command_timeout_s = command_timeout_s
        self.poll_s = poll_s
        self.last_command_s: float | None = None
        self.applied: tuple[bool, float] | None = None
        self.fault_log: list[tuple[float, int]] = []
        self.switch_levels = plant.config.sensors.level_switches
        self._command_id = self.codec.message("DriveCommand").frame_id
        env.process(self._receive(offset_s))
        for name in ("DriveStatus", "HopperSensors"):
            env.process(self._periodic(name, offset_s))

    def _receive(self, offset_s: float):
        yield self.env.timeout(offset_s)
        while True:
            self.check_lateness()
            self.receive_all()
            if (
                self.last_command_s is not None
                and not self.plant.fault
                and self.clock() - self.last_command_s > self.command_timeout_s
            ):
                self._trip(FAULT_COMMAND_TIMEOUT, "no valid DriveCommand within the command timeout")
            yield self.env.timeout(self.poll_s)

    def _periodic(self, name: str, offset_s: float):
        yield self.env.timeout(offset_s)
        cycle = self.codec.cycle_time_s(name)
        while True:
            obs = self.plant.observe()
            if name == "DriveStatus":
                self.send(
                    name,
                    DS_State=DRIVE_STATES.index(obs.drive_state),
                    DS_ActualFrequency=min(round(obs.frequency_hz, 2), 100.0),
                    DS_FaultCode=obs.drive_fault,
                )
            else:
                bits = sum(1 << i for i, on in enumerate(obs.switches[:4]) if on)
                self.send(
                    name,
                    HS_LevelSwitches=bits,
                    HS_LoadCellMass=min(round(obs.mass_kg, 2), 167772.15),
                    HS_Level=round(obs.level_psi, 4),
                )
            yield self.env.timeout(self.faults.cycle_s(name, self.env.now, cycle))

    def on_decoded(self, frame: Decoded) -> None:
        if frame.name != "DriveCommand":
            return
        s = frame.signals
        self.last_command_s = frame.timestamp
        if s["DC_FaultReset"] and self.plant.fault:
            self.plant.reset()
            self.applied = None
            log.info("plant: drive fault reset at %.3f s", self.env.now)
        if self.plant.fault:
            return
        wanted = (bool(s["DC_RunRequest"]), s["DC_TargetFrequency"])
        if wanted != self.applied:
            self.applied = wanted
            self.plant.command(*wanted)

    def on_rejected(self, msg: can.Message) -> None:
        if msg.arbitration_id != self._command_id or self.plant.fault:
            return
        reason = self.codec.last_rejection
        if reason in _FAULT_OF_REJECTION:
            self._trip(_FAULT_OF_REJECTION[reason], f"invalid DriveCommand ({reason})")

    def _trip(self, code: int, why: str) -> None:
        self.plant.trip(code)
        self.applied = None
        self.fault_log.append((self.env.now, code))
        log.warning("plant: drive to safe state at %.3f s, fault %d: %s", self.env.now, code, why)


class ControllerNode(CanNode):
    """The pulse controller on the bus: reads drive status and sensors, commands the drive.

    Parameters
    ----------
    controller : PulseController
    status_timeout_s : float
        Longest silence of valid ``DriveStatus`` frames before the drive counts as
        silent and the controller stops pulsing; armed by the first valid one.
    startup_timeout_s : float
        How long the drive may take to send its first valid ``DriveStatus`` (the
        nodes may be started in either order).
    reset_faults_on_start_s : float
        Send ``DC_FaultReset = 1`` during this first stretch (a latched fault of
        an earlier run is cleared on start-up).
    """

    name = "controller"

    def __init__(
        self,
        env: simpy.Environment,
        controller: PulseController,
        bus: can.BusABC,
        *,
        status_timeout_s: float = 0.1,
        startup_timeout_s: float = 10.0,
        reset_faults_on_start_s: float = 0.1,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, bus, **kwargs)
        self.controller = controller
        self.status_timeout_s = status_timeout_s
        self.startup_timeout_s = startup_timeout_s
        self.reset_until_s = env.now + reset_faults_on_start_s
        self.start_s = float(env.now)
        self.status: dict[str, float] | None = None
        self.status_time_s: float | None = None
        self.sensors: dict[str, float] | None = None
        self.stop_reason = STOP_NONE
        self.cycle_starts_s: list[float] = []
        self.decisions: list[tuple[float, bool]] = []
        self._wake = env.event()
        env.process(self._command_loop())
        env.process(self._status_loop())

    def on_decoded(self, frame: Decoded) -> None:
        if frame.name == "DriveStatus":
            self.status, self.status_time_s = frame.signals, frame.timestamp
        elif frame.name == "HopperSensors":
            self.sensors = frame.signals

    def observation(self) -> Observation | None:
        if self.status is None:
            return None
        st, se = self.status, self.sensors or {}
        state = int(st["DS_State"])
        bits = int(se.get("HS_LevelSwitches", 0))
        return Observation(
            time_s=self.env.now,
            mass_kg=se.get("HS_LoadCellMass", math.nan),
            level_psi=se.get("HS_Level", math.nan),
            switches=tuple(bool(bits >> i & 1) for i in range(4)),
            drive_state=DRIVE_STATES[state] if state < len(DRIVE_STATES) else "fault",
            frequency_hz=st["DS_ActualFrequency"],
            drive_fault=int(st["DS_FaultCode"]) or (1 if state == DRIVE_STATES.index("fault") else 0),
        )

    def _decide(self) -> None:
        now = self.env.now
        c = self.controller
        # Armed by the first valid DriveStatus; before it, the drive has startup_timeout_s to appear.
        if self.status_time_s is None:
            silent, limit, why = now - self.start_s, self.startup_timeout_s, "since start"
        else:
            silent, limit, why = (
                self.clock() - self.status_time_s,
                self.status_timeout_s,
                "within the status timeout",
            )
        if c.phase != "stopped" or c.cycles == 0:
            if silent > limit and self.stop_reason == STOP_NONE:
                self.stop_reason = STOP_DRIVE_SILENT
                c.stop(f"drive silent: no valid DriveStatus {why}")
                self.decisions.append((now, False))
                log.warning("controller: %s at %.3f s", c.reason, now)
                return
        cycles = c.cycles
        obs = self.observation()
        if obs is not None and obs.drive_fault and now < self.reset_until_s + self.status_timeout_s:
            # A fault latched before this start is being reset: give the drive time to report it cleared.
            obs = dataclasses.replace(obs, drive_fault=0, drive_state="off")
        command = c.update(now, obs)
        if c.cycles != cycles:
            self.cycle_starts_s.append(now)
        if command is not None:
            self.decisions.append((now, command.run))
            if c.phase == "stopped" and obs is not None and obs.drive_fault and self.stop_reason == STOP_NONE:
                self.stop_reason = STOP_DRIVE_FAULT
                log.warning("controller: %s at %.3f s", c.reason, now)

    def _send_command(self) -> None:
        cmd = self.controller.command
        self.send(
            "DriveCommand",
            DC_RunRequest=int(cmd.run),
            DC_FaultReset=int(self.env.now < self.reset_until_s),
            DC_TargetFrequency=cmd.frequency_hz,
        )

    def _command_loop(self):
        cycle = self.codec.cycle_time_s("DriveCommand")
        next_tick = self.env.now
        while True:
            self.check_lateness()
            self.receive_all()
            before = self.controller.command
            self._decide()
            now = self.env.now
            if now >= next_tick - 1e-12:
                self._send_command()
                next_tick += self.faults.cycle_s("DriveCommand", now, cycle)
                if next_tick <= now:  # fell behind by more than a cycle: lay the grid anew
                    next_tick = now + cycle
            elif self.controller.command != before:
                self._send_command()  # a decision between cycles goes out at once
            waits = [self.env.timeout(max(next_tick - now, 0.0))]
            deadline = self.controller.next_deadline_s
            if deadline is not None and deadline < next_tick:
                waits.append(self.env.timeout(max(deadline - now, 0.0)))
            yield self.env.any_of(waits)

    def _status_loop(self):
        cycle = self.codec.cycle_time_s("ControllerStatus")
        while True:
            c = self.controller
            tts = c.time_to_switch_s(self.env.now)
            self.send(
                "ControllerStatus",
                CS_Mode=MODES.index(c.mode),
                CS_Phase=PHASES.index(c.phase),
                CS_TimeToSwitch=NO_SWITCH_S if tts is None else min(round(tts, 1), NO_SWITCH_S - 0.1),
                CS_CycleCount=min(c.cycles, 65535),
                CS_StopReason=self.stop_reason,
            )
            yield self.env.timeout(self.faults.cycle_s("ControllerStatus", self.env.now, cycle))
