"""The simulated vibrator drive as a CiA 402 frequency converter (``pulsectl plant --profile cia402``).

The node is a ``canopen.LocalNode`` with the shipped EDS, on a python-can bus handed to it (this module
opens no bus). What python-canopen gives is used as it is: the object dictionary, the SDO server, the
NMT slave with its boot-up message and producer heartbeat (0x1017), the EMCY producer and the PDO
packing. What it lacks is here:

- NMT rules: SDO in pre-operational and operational, none in stopped; PDOs (both ways) only in
  operational; reset node / reset communication boot again (boot-up message, pre-operational);
  leaving operational while operation is enabled (NMT stop, enter pre-operational, reset
  communication, from any node) takes the reaction of 0x6007, whatever the new state: RPDOs,
  the master's commands, are no longer processed there, so the drive must not run on its last one
  (0x603F = 0x8100, with an EMCY where the new state sends one: not in stopped);
- the CiA 402 power state machine (:mod:`.state_machine`) fed by every controlword received (RPDO1 or
  SDO), so that no fault reset edge is lost between two ticks;
- the consumer heartbeat (0x1016) and the RPDO deadline (0x1400:05, event timer), monitored from the
  first frame received; a loss while operation is enabled, or NMT stopped then (as CiA 402 lists
  for 0x6007), takes the reaction of 0x6007 (0 none,
  1 fault: ramp to stop, latched; 2 disable voltage; 3 quick stop), with the error code in 0x603F,
  0x1001, 0x1003 and an EMCY frame: 0x8130 for a lost heartbeat, and for a master that falls silent
  as a whole whichever of its deadlines passes first; 0x8250 for RPDOs lost while its heartbeat
  still comes (:meth:`Cia402Drive._master_going`); a fault reset clears it only once the lost
  frames come again. A deadline passes only where the drive knows the frame did not come: it has
  read the bus past the deadline (a frame that arrived later, by the bus's stamps), or it reads
  nothing (so it is not behind), or it has read none for :data:`RECEIVE_BACKLOG_S` beyond the
  deadline. A flood of frames the drive does not use may hold its reading back in real time; it
  then does not take a heartbeat still waiting behind them for one that was lost
  (:meth:`Cia402Drive._overdue`). But it reads the master's commands as late as that: reading them
  more than :data:`RECEIVE_BACKLOG_S` after they came (by python-can's stamps), it takes the
  reaction of 0x6007 with 0x8110 (CAN overrun), a safe stop for a true cause;
- range checks of the written values (the EDS's LowLimit/HighLimit among them), answered with the
  SDO abort code of CiA 301, and the abort of SDO requests canopen's server cannot answer. The
  limits protect what a real converter protects: the motor's maximum speed (0x6046 at most 3600
  rpm, so a larger target velocity is held to it), a minimum deceleration 0x6049 (every stop ends
  in bounded time), a quick-stop deceleration 0x604A with a minimum that applies, where it is the
  faster, to a quick stop, a fault reaction and every reaction of 0x6007, and 0x6007 itself 1-3
  (0, no action, would leave the motor running when the master is lost);
- frames of the wrong length for their COB-ID (NMT, SDO request, consumed heartbeat, RPDO) or
  format are rejected and counted, never read (:meth:`Cia402Drive._judge`), in real time too;
- an RPDO of the wrong length in operational is also reported as CiA 301 says
  (:meth:`Cia402Drive._pdo_length_error`): one EMCY at the first of a stretch of bad frames of that
  COB-ID, 0x8210 "PDO not processed due to length error" for one too short, 0x8220 "PDO length
  exceeded" for one too long, with the generic and communication bits in 0x1001 and the code in
  0x1003 (not in 0x603F: the drive does not fault). The power state is not touched: the drive runs
  on its last valid command, and the RPDO deadline counts valid RPDOs only. The next valid RPDO of
  that COB-ID clears the error: an "error reset" EMCY (0x0000) with the error register of the
  errors still held, as a fault reset of a communication loss does;
- the vl velocity: 0x6042 limited by 0x6046 commands the plant's drive (rpm / 60 = Hz; statusword
  bit 11 while limited), 0x6048/0x6049 set the plant's ramps; 0x6043/0x6044 report the plant's
  frequency × 60;
- statusword bit 7 (warning) while an RPDO length error holds, and until one TPDO has carried it,
  so that a master can tell the drive's EMCY from one another node forged.

The objects the drive uses on every tick (:data:`HOT`) are plain attributes, kept in step with the
object dictionary by canopen's LocalNode read and write callbacks: an SDO (or a TPDO) reads the
attribute, an SDO (or an RPDO) write sets it once the range checks pass. The plant is observed
only when a TPDO is due (its sensors when TPDO2 is), as a drive samples what it sends.

The plant (:class:`plant_model.plant.HopperPlant`) lives in SimPy and is touched only from the
SimPy process of :meth:`Cia402Drive.tick`; the bus thread only steps the state machine and the
object dictionary, under a lock.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import canopen
import simpy.rt
from canopen.sdo import SdoAbortedError

from plant_model.plant import HopperPlant, Observation
from pulsectl.canbus.canopen import RPM_PER_HZ, eds_path, refuse_dbc_faults
from pulsectl.canbus.canopen.network import NodeNetwork
from pulsectl.canbus.canopen.state_machine import (
    INTERNAL_LIMIT,
    REMOTE,
    TARGET_REACHED,
    PowerStateMachine,
    State,
)
from pulsectl.canbus.nodes import Lateness, PollingSource
from pulsectl.canbus.realtime import run_node
from pulsectl.scenario.adapters import plant_config
from pulsectl.scenario.settings import Scenario

log = logging.getLogger(__name__)

#: EMCY / 0x603F codes (CiA 301): life guard or heartbeat error; RPDO timeout.
HEARTBEAT_ERROR = 0x8130
#: 0x603F when the node leaves NMT operational while operation is enabled (CiA 301: 0x8100,
#: communication, generic): NMT stop, enter pre-operational or reset communication.
NMT_LEFT_ERROR = 0x8100
NMT_STOPPED_ERROR = NMT_LEFT_ERROR
RPDO_TIMEOUT = 0x8250
#: 0x603F / EMCY (CiA 301: CAN overrun, objects lost) when the drive reads its frames too late to act on.
CAN_OVERRUN = 0x8110
#: EMCY codes (CiA 301) of an RPDO of the wrong length: too short; too long.
PDO_LENGTH_ERROR = 0x8210
PDO_LENGTH_EXCEEDED = 0x8220
#: 0x2101 (hopper level, Ψ × 10000) of a hopper without a level probe, as the EDS's comment gives it.
LEVEL_NOT_AVAILABLE = 0xFFFF
#: 0x1001 bits: generic error, communication error.
ERR_GENERIC, ERR_COMMUNICATION = 0x01, 0x10
#: SDO abort codes (CiA 301).
ABORT_COMMAND_SPECIFIER = 0x05040001
ABORT_GENERAL = 0x08000000
ABORT_NO_OBJECT = 0x06020000
ABORT_VALUE_RANGE = 0x06090030
ABORT_NO_SUBINDEX = 0x06090011
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_VALUE_TOO_LOW = 0x06090032
ABORT_MAX_BELOW_MIN = 0x06090036
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_DEVICE_STATE = 0x08000022
#: Values the drive accepts for its modes (the others: ABORT_VALUE_RANGE); the option codes have the
#: LowLimit/HighLimit of the EDS (below: ABORT_VALUE_TOO_LOW, above: ABORT_VALUE_TOO_HIGH).
ACCEPTED = {0x6060: {2}}
TICK_S = 0.01
#: How late the drive may read its frames (a flood in front of the master's), in s: beyond it, it
#: would act on commands that old, so it takes the reaction of 0x6007 (0x8110, CAN overrun); and no
#: heartbeat read for this long beyond the consumer time is a loss even without a later frame read.
RECEIVE_BACKLOG_S = 1.0
#: Statusword bit 7 (CiA 402): warning.
WARNING = 1 << 7
#: The objects the drive keeps as attributes (index, subindex) -> attribute name; the object
#: dictionary reads and writes them through the node's callbacks.
HOT = {
    (0x1016, 1): "_consumer_heartbeat",
    (0x1400, 5): "_rpdo_timer_ms",
    (0x2100, 0): "_mass_kg",
    (0x2101, 0): "_level",
    (0x2102, 0): "_switches",
    (0x6007, 0): "_abort_option",
    (0x603F, 0): "_error_code",
    (0x6041, 0): "_statusword",
    (0x6042, 0): "_target_rpm",
    (0x6043, 0): "_velocity_rpm",
    (0x6044, 0): "_velocity_rpm",
    (0x6046, 1): "_min_rpm",
    (0x6046, 2): "_max_rpm",
    (0x6048, 1): "_accel_rpm",
    (0x6048, 2): "_accel_s",
    (0x6049, 1): "_decel_rpm",
    (0x6049, 2): "_decel_s",
    (0x604A, 1): "_quick_rpm",
    (0x604A, 2): "_quick_s",
}
#: The states in which the motor is stopped by the drive itself (the quick-stop ramp applies).
STOPPING = (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE, State.FAULT)
#: The attributes of the hopper's sensors (TPDO2's objects): read from the plant when sent.
SENSORS = {"_mass_kg", "_level", "_switches"}


def default_ramp(frequency_hz: float, ramp_s: float) -> tuple[int, int]:
    """0x6048/0x6049 (delta speed in rpm, delta time in s) for a ramp of ``ramp_s`` from 0 to ``frequency_hz``

    (the defaults the node takes from ``[drive]``).

    Delta time 0 means at once (a ramp of 0 s); otherwise the rate per second, in whole rpm.

    >>> default_ramp(25.0, 3.0), default_ramp(25.0, 0.0)
    ((500, 1), (1500, 0))
    """
    if ramp_s == 0.0:
        return max(round(frequency_hz * RPM_PER_HZ), 1), 0
    return max(round(frequency_hz * RPM_PER_HZ / ramp_s), 1), 1


def ramp_time_s(frequency_hz: float, delta_rpm: int, delta_s: int) -> float:
    """The plant's ramp time from 0 to ``frequency_hz`` at delta_rpm per delta_s."""
    if delta_s == 0:
        return 0.0
    return frequency_hz * RPM_PER_HZ * delta_s / delta_rpm


class Cia402Drive:
    """The vibrator drive of ``plant`` as CANopen node ``node_id`` on ``bus``.

    Parameters
    ----------
    env : simpy.Environment
        The environment of the plant; :meth:`start` adds the node's tick process to it.
    plant : HopperPlant
    bus : can.BusABC
        An open python-can bus; the node does not close it.
    node_id : int
        1-127.
    clock : callable, optional
        Seconds of the monitoring (heartbeat and RPDO deadlines); default ``time.monotonic`` in
        real time, ``env.now`` in simulated time.
    on_frame : callable, optional
        Called with each frame sent, and in real time also each frame received (a log).
    realtime : bool
        True: python-can's receive thread dispatches the frames (canopen's notifier) and the
        heartbeat is python-can's periodic task. False (simulated time): the node's tick drains
        the bus (``recv(timeout=0)``) and the heartbeat is a SimPy process; nothing waits on the
        wall clock.
    """

    name = "cia402-drive"

    def __init__(
        self,
        env: simpy.Environment,
        plant: HopperPlant,
        bus: can.BusABC,
        node_id: int,
        *,
        clock: Callable[[], float] | None = None,
        on_frame: Callable[[can.Message], None] | None = None,
        realtime: bool = True,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id must be 1-127, got {node_id!r}")
        own_clock = clock is not None
        if clock is None:
            clock = time.monotonic if realtime else (lambda: float(env.now))
        self.env, self.plant, self.node_id, self.clock = env, plant, node_id, clock
        self.realtime = realtime
        self._lock = threading.RLock()
        # The stamps of the frames received: python-can's wall clock in real time, unless the caller
        # gives its own clock (a test that stamps frames on it); simulated time, the drain's time.
        wall = time.time if realtime and not own_clock else clock
        self.network = NodeNetwork(
            bus, env=None if realtime else env, on_frame=on_frame, accept=self._judge, clock=clock, wall=wall
        )
        self.source = None if realtime else PollingSource(bus)
        self.node = canopen.LocalNode(node_id, canopen.objectdictionary.import_od(eds_path(), node_id))
        self.network.add_node(self.node)
        # SDO only outside STOPPED: put a guard in front of canopen's SDO server.
        self.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self.network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.network.subscribe(0, self._on_nmt)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self.rejected: dict[str, int] = {}
        self.fault_log: list[tuple[float, int]] = []
        self.lateness = Lateness(env, self.name, 2 * TICK_S)
        self._listener = _FrameLog(self.network.log_frame) if on_frame is not None and realtime else None
        if self._listener is not None:
            self.network.listeners.append(self._listener)
        self._heartbeat_cob: int | None = None
        self._entries: dict[tuple[int, int], Any] = {}  # the EDS's entries looked up so far
        self._rpdo_lengths: dict[int, int] = {}  # COB-ID -> bytes, of the enabled RPDOs
        self._tpdos: list[tuple[Any, float, list[list[Any]], bool]] = []  # map, period, fields, sensors
        self._was_operational = False
        self._left_operational = False  # left NMT operational since the last tick
        self._closed = False
        self._scenario_ramps = (plant.config.drive.ramp_up_s, plant.config.drive.ramp_down_s)
        self._reset_application()

    # -- boot -------------------------------------------------------------------------

    def _reset_application(self) -> None:
        """Power-on values: the EDS defaults, then the scenario's ramps and maximum."""
        with self._lock:
            self.node.data_store.clear()
            for (index, sub), name in HOT.items():
                setattr(self, name, self._od_default(index, sub))
            self._ramp_key: tuple | None = None  # the ramp objects the plant's ramps were set from
            self._writes = 0  # writes to the object dictionary (SDO or RPDO) so far
            self._rpdo_last: dict[int, tuple[bytes, int]] = {}  # COB-ID -> (data, writes) last taken
            self._ramps = self._scenario_ramps
            self._reacting = False  # a reaction of 0x6007 stops the motor: the quick-stop ramp applies
            self._warning_unsent = False  # statusword bit 7 not yet carried by a TPDO
            self.machine = PowerStateMachine(quick_stop_option=self._od_default(0x605A))
            self._controlwords: list[int] = []
            self._controlword = 0
            self._comm_fault = 0  # the latched error code of a communication loss, 0 if none
            self._last_heartbeat: float | None = None
            self._last_rpdo: float | None = None
            self._heartbeat_arrival = self._rpdo_arrival = 0.0  # the bus's stamps of those frames
            # A loss taken stays until its frames come again: no fault reset clears it before.
            self._heartbeat_missing = self._rpdo_missing = False
            self._stop_reacted = False  # the 0x6007 reaction to NMT stopped is taken once per stop
            self._stopped = True
            self._pdo_length_errors: dict[int, int] = {}  # COB-ID -> EMCY code, while the error holds
            drive = self.plant.config.drive
            for index, ramp in zip((0x6048, 0x6049), self._scenario_ramps, strict=True):
                speed, dt = default_ramp(drive.frequency_hz, ramp)  # from [drive], within the limits
                self._store(index, 1, max(speed, self._entry(index, 1).min or 1))
                self._store(index, 2, dt)
            needed = math.ceil(drive.frequency_hz * RPM_PER_HZ)
            if needed > self._od_default(0x6046, 2):
                self._store(0x6046, 2, min(needed, self._entry(0x6046, 2).max))
            self._target_reached = True
            self._internal_limit = False  # statusword bit 11: 0x6046 limits the target velocity
            self.machine.step(0)  # transition 1: the self-test is done
            self._publish_statusword()

    def start(self) -> None:
        """Connect, boot (boot-up message, pre-operational, producer heartbeat) and start ticking."""
        if self.realtime:
            self.network.connect()
        self._boot()
        self.env.process(self._ticks())

    def _boot(self) -> None:
        self.node.nmt.send_command(0x81)  # initialising: the boot-up message
        self.node.nmt.send_command(0x80)  # pre-operational: starts the heartbeat of 0x1017
        self._was_operational = False
        self._subscribe_pdos()
        self._heartbeat_cob = None
        self._subscribe_heartbeat()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.node.nmt.stop_heartbeat()
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
        self.network.bus = None  # the bus belongs to the caller

    # -- receiving (bus thread) -----------------------------------------------------------------

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    def _judge(self, msg: can.Message) -> str | None:
        """None for a frame of the length CiA 301 and the EDS give it, else why it is rejected.

        NMT 2 bytes, an SDO request 8, the consumed heartbeat 1, an RPDO its mapping's length:
        a frame a byte short or long is not read at all (no controlword of a short RPDO acts); an
        RPDO's is also reported by EMCY (:meth:`_pdo_length_error`).
        """
        cob, length = msg.arbitration_id, len(msg.data)
        if cob == 0x000:
            want = 2
        elif cob == self.node.sdo.rx_cobid:
            want = 8
        elif cob == self._heartbeat_cob:
            want = 1
        else:
            want = self._rpdo_lengths.get(cob)
            if want is not None and length != want:
                self._pdo_length_error(cob, PDO_LENGTH_ERROR if length < want else PDO_LENGTH_EXCEEDED)
        return None if want is None or length == want else "wrong_length"

    def _pdo_length_error(self, cob_id: int, code: int) -> None:
        """An RPDO of ``cob_id`` of the wrong length: the EMCY ``code`` at the first of a stretch.

        Only in operational, where PDOs are processed (CiA 301; a stopped node sends no EMCY, and
        in pre-operational an RPDO is not processed whatever its length). The frame itself is
        rejected by :meth:`_judge`; the power state and the RPDO deadline do not change.
        """
        if self.nmt_state != "OPERATIONAL":
            return
        with self._lock:
            if cob_id in self._pdo_length_errors:
                return  # one EMCY per stretch of bad frames
            self._pdo_length_errors[cob_id] = code
            self._warning_unsent = True
            log.warning(
                "drive node %d: RPDO 0x%03X of the wrong length (EMCY 0x%04X)", self.node_id, cob_id, code
            )
            register = self._error_register()
            self._store(0x1001, 0, register)
            self._record_error(code)
            self.node.emcy.send(code, register)

    def _pdo_length_ok(self, cob_id: int) -> None:
        """A valid RPDO of ``cob_id`` processed: its length error, if one holds, is gone (EMCY 0x0000)."""
        if self._pdo_length_errors.pop(cob_id, None) is None:
            return
        register = self._error_register()
        self._store(0x1001, 0, register)
        self.node.emcy.reset(register)

    def _error_register(self) -> int:
        """0x1001 for the errors held: a communication loss in 0x603F, RPDO length errors."""
        held = self._error_code or self._pdo_length_errors
        return ERR_GENERIC | ERR_COMMUNICATION if held else 0

    def _record_error(self, code: int) -> None:
        """``code`` on top of the pre-defined error field 0x1003 (the newest at 1, at most 8)."""
        history = [self._get(0x1003, s) for s in range(1, self._get(0x1003, 0) + 1)]
        history = [code, *history][:8]
        self._store(0x1003, 0, len(history))
        for s, value in enumerate(history, start=1):
            self._store(0x1003, s, value)

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.nmt_state == "STOPPED":
            self._reject("sdo_stopped")
            return
        command = data[0] & 0xE0
        with self._lock:
            if command == 0xE0:  # no such command specifier (CiA 301)
                self._sdo_abort(data, ABORT_COMMAND_SPECIFIER)
                return
            try:
                self.node.sdo.on_request(can_id, data, timestamp)
            except Exception as exc:  # canopen aborts with the index of a transfer begun; there is none
                log.warning("drive node %d: SDO request %s: %s", self.node_id, bytes(data).hex(), exc)
                segment = command in (0x00, 0x60)  # a download or upload segment without its initiate
                self._sdo_abort(data, ABORT_COMMAND_SPECIFIER if segment else ABORT_GENERAL)

    def _sdo_abort(self, request: bytearray, code: int) -> None:
        """An SDO abort transfer to ``request``, with the index and subindex the request gives."""
        index, subindex = struct.unpack_from("<HB", request, 1)
        self.node.sdo.send_response(struct.pack("<BHBL", 0x80, index, subindex, code))
        self._reject("sdo_invalid")

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        was_operational = self._was_operational
        if command == 0x81:  # reset node: application and communication
            self._reset_application()
            self._boot()
        elif command == 0x82:  # reset communication
            self._boot()
        elif command == 0x01:
            self._subscribe_pdos()  # the mapping may have changed in pre-operational
        operational = self.nmt_state == "OPERATIONAL"
        if was_operational and not operational:
            self._left_operational = True  # the tick takes the reaction of 0x6007
        self._was_operational = operational

    def _check_subindex(self, index: int, subindex: int) -> None:
        """canopen makes up any subindex of an ARRAY; this one has those of its EDS only."""
        self._entry(index, subindex)

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        """The value of a hot object (its attribute); None for the others (canopen's store)."""
        name = HOT.get((index, subindex))
        if name is not None:
            return getattr(self, name)
        self._check_subindex(index, subindex)
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """Check a written value (SDO or RPDO); raise SdoAbortedError with the CiA 301 code."""
        self._writes += 1
        self._check_subindex(index, subindex)
        value = od.decode_raw(data)
        if od.min is not None and value < od.min:
            raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
        if od.max is not None and value > od.max:
            raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
        if index in ACCEPTED and value not in ACCEPTED[index]:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if index == 0x6046 and subindex in (1, 2):
            low, high = (value, self._get(0x6046, 2)) if subindex == 1 else (self._get(0x6046, 1), value)
            if high < low:
                raise SdoAbortedError(ABORT_MAX_BELOW_MIN)
        if index in (0x6048, 0x6049) and subindex == 1 and value == 0:
            raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
        if 0x1400 <= index <= 0x1BFF and self.nmt_state == "OPERATIONAL":
            raise SdoAbortedError(ABORT_DEVICE_STATE)
        if (0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF) and subindex > 0 and value:
            self._check_mappable(value, rpdo=index < 0x1800)
        if index == 0x1003 and subindex == 0 and value != 0:
            raise SdoAbortedError(ABORT_VALUE_RANGE)  # only 0 may be written: it clears the history
        if (0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF) and subindex == 0:
            if value > 8:
                raise SdoAbortedError(ABORT_PDO_TOO_LONG)
            bits = sum(self._get(index, s) & 0xFF for s in range(1, value + 1))
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_TOO_LONG)
        name = HOT.get((index, subindex))
        if name is not None:
            setattr(self, name, value)
        if index == 0x6040:
            self._controlwords.append(value)
        elif index == 0x605A:
            self.machine.quick_stop_option = value
        elif index == 0x1016 and subindex == 1:
            self._subscribe_heartbeat(value)  # called before canopen stores the value: pass it on

    def _check_mappable(self, entry: int, *, rpdo: bool) -> None:
        index, sub, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            var = self._entry(index, sub)
        except SdoAbortedError:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None
        if not var.pdo_mappable or len(var) != length or (rpdo and not var.writable):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    def _subscribe_heartbeat(self, value: int | None = None) -> None:
        entry = self._get(0x1016, 1) if value is None else value
        cob = 0x700 + ((entry >> 16) & 0x7F) if entry & 0xFFFF else None
        with self._lock:
            if self._heartbeat_cob is not None:
                self.network.unsubscribe(self._heartbeat_cob, self._on_heartbeat)
            self._heartbeat_cob, self._last_heartbeat = cob, None
            self._heartbeat_missing = False  # a new configuration: monitoring begins anew
            if cob is not None:
                self.network.subscribe(cob, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._last_heartbeat = self.clock()
            self._heartbeat_arrival = timestamp
            self._heartbeat_missing = False

    def _subscribe_pdos(self) -> None:
        """(Re)read the PDO configuration from the object dictionary as it is now."""
        with self._lock:
            for maps in (self.node.rpdo, self.node.tpdo):
                for pdo_map in maps.map.values():
                    if pdo_map.on_message in self.network.subscribers.get(pdo_map.cob_id, ()):
                        self.network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
            self.node.tpdo.read(from_od=False)
            for pdo_map in self.node.tpdo.map.values():  # what the node sends, it does not receive
                if pdo_map.enabled:
                    self.network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
            self.node.rpdo.read(from_od=False)  # subscribes the enabled RPDOs
            self._rpdo_last.clear()  # a mapping read anew: no RPDO's data stands for its objects
            for pdo_map in self.node.rpdo.map.values():
                pdo_map.callbacks = [self._on_rpdo]
            self._rpdo_lengths = {m.cob_id: m.length // 8 for m in self.node.rpdo.map.values() if m.enabled}
            self._tpdos = []
            for m in self.node.tpdo.map.values():
                if not m.enabled or not m.event_timer:
                    continue
                if not hasattr(m, "_pulsectl_due"):
                    m._pulsectl_due = 0.0  # the first one goes out at once
                # Each mapped object: [its PDO variable, its attribute (None: not hot), last value packed].
                fields = [[var, HOT.get((var.index, var.subindex)), None] for var in m.map]
                sensors = any(name in SENSORS for _, name, _ in fields)
                self._tpdos.append((m, m.event_timer / 1000.0, fields, sensors))

    def _on_rpdo(self, pdo_map: Any) -> None:
        if self.nmt_state != "OPERATIONAL":
            self._reject("pdo_not_operational")
            return
        with self._lock:
            self._last_rpdo = self.clock()
            self._rpdo_arrival = pdo_map.timestamp
            self._rpdo_missing = False
            self._pdo_length_ok(pdo_map.cob_id)
            data = bytes(pdo_map.data)
            if self._rpdo_last.get(pdo_map.cob_id) == (data, self._writes):
                # The same data as the last one, all taken, and no object written since: writing it
                # again changes nothing (a repeated controlword is no edge; the tick steps with it).
                return
            accepted = True
            for var in pdo_map.map:
                try:
                    self.node.set_data(var.index, var.subindex, var.get_data())
                except SdoAbortedError:
                    self._reject("rpdo_value")
                    accepted = False
            self._take_controlwords()
            if accepted:
                self._rpdo_last[pdo_map.cob_id] = (data, self._writes)
            else:
                self._rpdo_last.pop(pdo_map.cob_id, None)

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    # -- the object dictionary ------------------------------------------------------------

    def _entry(self, index: int, sub: int = 0) -> canopen.objectdictionary.ODVariable:
        """The entry of the EDS at ``index``:``sub``, else the SDO abort of CiA 301 (no object, no subindex).

        By the object dictionary's public tables: an ARRAY has the subindices of its EDS only (canopen's
        own lookup would make up any other from the first).
        """
        entry = self._entries.get((index, sub))
        if entry is not None:
            return entry
        od = self.node.object_dictionary
        if index not in od:
            raise SdoAbortedError(ABORT_NO_OBJECT)
        obj = od[index]
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            entry = obj
        elif sub not in obj.subindices:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)
        else:
            entry = obj.subindices[sub]
        self._entries[(index, sub)] = entry
        return entry

    def _od_default(self, index: int, sub: int = 0) -> int:
        return self._entry(index, sub).default

    def _get(self, index: int, sub: int = 0) -> int:
        name = HOT.get((index, sub))
        if name is not None:
            return getattr(self, name)
        return self._entry(index, sub).decode_raw(self.node.get_data(index, sub))

    def _store(self, index: int, sub: int, value: int) -> None:
        name = HOT.get((index, sub))
        if name is not None:
            setattr(self, name, value)
            return
        self.node.data_store.setdefault(index, {})[sub] = self._entry(index, sub).encode_raw(value)

    # -- the drive (SimPy) ------------------------------------------------------------------

    def _take_controlwords(self) -> None:
        """Step the state machine with every controlword received since the last call."""
        words, self._controlwords = self._controlwords, []
        for word in words:
            rising_reset = word & 0x80 and not self._controlword & 0x80
            self._controlword = word
            if rising_reset and self._error_code and self._comm_ok():
                self._clear_fault()  # the error of a reaction 1 (fault), 2 or 3 of 0x6007
            self.machine.step(word, fault=bool(self._comm_fault), stopped=self._stopped)
        self._publish_statusword()

    def _comm_ok(self) -> bool:
        """No loss of the master's heartbeat or RPDOs now, nor one taken whose frames have not come again."""
        if self._heartbeat_missing or self._rpdo_missing:
            return False
        return self._heartbeat_lost() is None and self._rpdo_lost() is None

    def _heartbeat_lost(self) -> bool | None:
        period_ms = self._consumer_heartbeat & 0xFFFF
        if not period_ms or self._last_heartbeat is None:
            return None  # off, or not started: monitoring begins with the first heartbeat
        return True if self._overdue(self._last_heartbeat, self._heartbeat_arrival, period_ms) else None

    def _overdue(self, read_s: float, arrival_s: float, period_ms: int) -> bool:
        """The deadline ``period_ms`` after a frame read at ``read_s`` (the drive's clock), that arrived
        at ``arrival_s`` (the bus's stamp), has passed, and the drive knows no other came in time.

        Read within the period: no. Else yes where the drive has read a frame that arrived more than
        the period after it (the bus went on, and no such frame came before that one), or where it
        has read nothing for a period (it is not behind: nothing waits to be read), or where it has
        read no such frame for :data:`RECEIVE_BACKLOG_S` beyond the deadline (stamps it cannot
        use). A flood in front of the master's frames, read late but in order, trips none of these
        while they come in time; how late it reads is :meth:`_overrun`'s.
        """
        period_s = period_ms / 1000.0
        now = self.clock()
        late = now - read_s
        if late <= period_s:
            return False
        network = self.network
        return (
            network.newest_arrival_s - arrival_s > period_s
            or now - network.last_read_s > period_s
            or late > period_s + RECEIVE_BACKLOG_S
        )

    def _overrun(self) -> bool:
        """The drive, watching its master, reads its frames more than RECEIVE_BACKLOG_S after they came."""
        network = self.network
        if network.lag_s <= RECEIVE_BACKLOG_S:  # the common case, first: no clock read at every tick
            return False
        watching = self._consumer_heartbeat & 0xFFFF or self._rpdo_timer_ms
        return bool(watching) and network.last_read_s >= self.clock() - TICK_S

    def _master_going(self) -> bool:
        """At an RPDO deadline: the master's heartbeat, consumed, is older than half its consumer time.

        A master that falls silent as a whole stops its RPDOs and its heartbeat together; which of
        the two deadlines passes first is chance (the phase of its last frames). Its heartbeat is
        then already half late, where a master that still runs but sends no RPDO has sent one
        within its producer period: so the error is 0x8130 whichever deadline passes first, and
        0x8250 only for a master whose heartbeat still comes.
        """
        period_ms = self._consumer_heartbeat & 0xFFFF
        if not period_ms or self._last_heartbeat is None:
            return False
        return self.clock() - self._last_heartbeat > period_ms / 2000.0

    def _rpdo_lost(self) -> bool | None:
        timer_ms = self._rpdo_timer_ms
        if not timer_ms or self._last_rpdo is None or self.nmt_state != "OPERATIONAL":
            return None
        return True if self._overdue(self._last_rpdo, self._rpdo_arrival, timer_ms) else None

    def _communication_lost(self, code: int) -> None:
        """The reaction of 0x6007 to a lost heartbeat or RPDO, or NMT operational left, while operation is
        enabled: 1 fault, 2 disable voltage, 3 quick stop (0, no action, is outside its value range)."""
        option = self._abort_option
        log.warning("drive node %d: communication lost (0x%04X), reaction %d", self.node_id, code, option)
        self._reacting = True
        self._store(0x603F, 0, code)
        self._store(0x1001, 0, ERR_GENERIC | ERR_COMMUNICATION)
        self._record_error(code)
        self.fault_log.append((float(self.env.now), code))
        if self.nmt_state != "STOPPED":  # a stopped node sends nothing but its heartbeat
            self.node.emcy.send(code, ERR_GENERIC | ERR_COMMUNICATION)
        if option == 1:
            self._comm_fault = code
            self.machine.step(self._controlword, fault=True, stopped=self._stopped)
        else:  # the command of option 2 or 3 stands for the master's until it sends another
            self._controlword = 0x00 if option == 2 else 0x02
            self.machine.step(self._controlword, stopped=self._stopped)

    def _clear_fault(self) -> None:
        self._comm_fault = 0
        self._store(0x603F, 0, 0)
        register = self._error_register()  # an RPDO length error may still hold
        self._store(0x1001, 0, register)
        self.node.emcy.reset(register)

    def tick(self) -> None:
        """One period of the drive: monitoring, the state machine, the plant, the TPDOs.

        The plant is advanced to now where the tick needs it (a TPDO is due, the motor is being
        stopped by the drive itself, or the node is not operational, where an SDO may read
        anything); its sensors are read where a TPDO carrying them is due, or outside operational.
        """
        now = float(self.env.now)
        operational = self.nmt_state == "OPERATIONAL"
        due = [t for t in self._tpdos if now + 1e-9 >= t[0]._pulsectl_due] if operational else []
        obs = None
        if not operational or any(t[3] for t in due):
            obs = self.plant.observe()  # advances the plant to now: its frequency is that of now
        elif due or self._reacting or self.machine.state in STOPPING:
            self.plant.drive_status()  # advances the plant to now, without the sensors' readings
        with self._lock:
            self._take_controlwords()
            if self.machine.state is State.OPERATION_ENABLED:
                if self._heartbeat_lost():
                    self._last_heartbeat = None  # one reaction per loss; a new heartbeat arms it again
                    self._heartbeat_missing = True
                    self._communication_lost(HEARTBEAT_ERROR)
                elif self._rpdo_lost():
                    self._last_rpdo = None
                    self._rpdo_missing = True
                    self._communication_lost(HEARTBEAT_ERROR if self._master_going() else RPDO_TIMEOUT)
                elif self._left_operational:
                    self._communication_lost(NMT_LEFT_ERROR)
                elif self._overrun():
                    self._communication_lost(CAN_OVERRUN)
            self._left_operational = False
            self._stopped = self.plant.frequency_hz == 0.0
            self.machine.step(self._controlword, fault=bool(self._comm_fault), stopped=self._stopped)
            enabled = self.machine.drive_enabled
            target_rpm = self._limited_target()
            self._internal_limit = target_rpm != abs(self._target_rpm)
        self._command_plant(enabled, target_rpm)
        with self._lock:
            self._stopped = self.plant.frequency_hz == 0.0
            self._target_reached = self.plant.rate_hz_s == 0.0
            if self._reacting and self._stopped and self._target_reached:
                self._reacting = False  # the reaction's stop is done
            self._publish_statusword()
            self._velocity_rpm = round(self.plant.frequency_hz * RPM_PER_HZ)
            if obs is not None:
                self._publish_plant(obs)
        if due:
            self._send_tpdos(due, now)

    def _limited_target(self) -> float:
        """|0x6042| limited to [0x6046:01, 0x6046:02] (0 stays 0), in rpm."""
        target = abs(self._target_rpm)
        if target == 0:
            return 0.0
        return float(min(max(target, self._min_rpm), self._max_rpm))

    def _command_plant(self, enabled: bool, target_rpm: float) -> None:
        self._apply_ramps()
        if self._comm_fault and not self.plant.fault:
            self.plant.trip(self._comm_fault)
        elif not self._comm_fault and self.plant.fault:
            self.plant.reset()
        run = enabled and target_rpm > 0.0
        f_hz = target_rpm / RPM_PER_HZ if run else self.plant.commanded_hz
        if (run, f_hz) != (self.plant.run_requested, self.plant.commanded_hz):
            self.plant.command(run, f_hz)

    def _apply_ramps(self) -> None:
        """The plant's ramps from 0x6048/0x6049; the scenario's own, exactly, until a master changes them.

        A stop the drive takes by itself (quick stop, fault reaction, a reaction of 0x6007) ramps
        down by the quick-stop deceleration 0x604A where that is the faster.
        """
        quick = bool(self._reacting or self._comm_fault or self.machine.state in STOPPING)
        key = (
            self._accel_rpm,
            self._accel_s,
            self._decel_rpm,
            self._decel_s,
            self._quick_rpm,
            self._quick_s,
            quick,
        )
        drive = self.plant.config.drive
        if key != self._ramp_key:
            self._ramp_key = key
            ramps = []
            for value, scenario_s in (
                ((self._accel_rpm, self._accel_s), self._scenario_ramps[0]),
                ((self._decel_rpm, self._decel_s), self._scenario_ramps[1]),
            ):
                if value == default_ramp(drive.frequency_hz, scenario_s):
                    ramps.append(scenario_s)
                else:
                    ramps.append(ramp_time_s(drive.frequency_hz, *value))
            if quick:
                ramps[1] = min(ramps[1], ramp_time_s(drive.frequency_hz, self._quick_rpm, self._quick_s))
            self._ramps = (ramps[0], ramps[1])
        up, down = self._ramps
        if (up, down) != (drive.ramp_up_s, drive.ramp_down_s):
            new = dataclasses.replace(drive, ramp_up_s=up, ramp_down_s=down)
            self.plant.config = dataclasses.replace(self.plant.config, drive=new)
            self.plant.command(self.plant.run_requested, self.plant.commanded_hz)  # re-plan the ramp

    def _publish_statusword(self) -> None:
        """0x6041 from the state machine (any thread): bit 7 warning (an RPDO length error held, or one
        no TPDO has carried yet), bit 9 remote, bit 10 the drive is not ramping, bit 11 internal limit
        active (vl: 0x6046 holds the target velocity to its min or max amount)."""
        statusword = self.machine.statusword | REMOTE | (TARGET_REACHED if self._target_reached else 0)
        statusword |= INTERNAL_LIMIT if self._internal_limit else 0
        statusword |= WARNING if self._pdo_length_errors or self._warning_unsent else 0
        self._statusword = statusword

    def _publish_plant(self, obs: Observation) -> None:
        """The velocities and the sensors ``obs`` of the plant at this tick (the SimPy process only)."""
        self._velocity_rpm = round(self.plant.frequency_hz * RPM_PER_HZ)
        self._mass_kg = obs.mass_kg
        self._level = LEVEL_NOT_AVAILABLE if obs.level_psi is None else round(obs.level_psi * 10000)
        self._switches = sum(1 << i for i, on in enumerate(obs.switches[:8]) if on)

    def _send_tpdos(self, due: list[tuple[Any, float, list[list[Any]], bool]], now: float) -> None:
        """Send the TPDOs ``due`` now, each packed by canopen from the objects it maps.

        A hot object whose value is the one last packed into the map's data is not packed again: the
        map keeps its bytes between transmissions (only the drive writes them).
        """
        with self._lock:
            for pdo_map, period_s, fields, _sensors in due:
                due_s = pdo_map._pulsectl_due
                # On the grid; a node that fell behind (or just started) lays it anew, without a burst.
                pdo_map._pulsectl_due = due_s + period_s if due_s + period_s > now + 1e-9 else now + period_s
                for field in fields:
                    var, name, last = field
                    if name is None:
                        var.set_data(self.node.get_data(var.index, var.subindex))
                        continue
                    value = getattr(self, name)
                    if value != last or last is None:
                        var.set_data(var.od.encode_raw(value))
                        field[2] = value
                    if name == "_statusword" and value & WARNING:
                        self._warning_unsent = False  # carried: a master sees it
                pdo_map.transmit()

    def receive(self) -> None:
        """Simulated time: hand the frames waiting on the bus to canopen, as its notifier would."""
        if self.source is None:
            return
        frames = self.source.drain()
        if frames:
            self.network.deliver(frames, self.clock())

    def _ticks(self):
        env = self.env
        while True:
            self.receive()
            self.tick()
            yield env.timeout(TICK_S)
            if self.realtime:
                self.lateness.check()

    def stats(self) -> dict[str, Any]:
        return {
            "sent": dict(self.network.sent),
            "accepted": dict(self.network.received),
            "rejected": dict(self.rejected) | dict(self.network.rejected),
            "late_ticks": self.lateness.late_ticks,
            # The most a tick came after its time on the wall clock, in s (None in simulated time).
            "max_lateness_s": self.lateness.max_s if self.realtime else None,
            "nmt_state": self.nmt_state,
            "power_state": self.machine.state.name.lower(),
            "error_code": self._error_code,
        }


class _FrameLog(can.Listener):
    """Hands every frame received, accepted or not, to the log (the network counts what it accepts)."""

    def __init__(self, on_frame: Callable[[can.Message], None]) -> None:
        self.on_frame = on_frame

    def on_message_received(self, msg: can.Message) -> None:
        self.on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        log.error("frame log: %s", exc)


def run_cia402_plant_node(
    scenario: Scenario,
    bus: can.BusABC,
    *,
    node_id: int,
    duration_s: float | None = None,
    on_frame: Callable[[can.Message], None] | None = None,
    report_every_s: float = 5.0,
) -> dict[str, Any]:
    """Run the simulated drive and hopper in real time as CANopen node ``node_id``; its statistics."""
    refuse_dbc_faults(scenario)
    env = simpy.rt.RealtimeEnvironment(factor=1.0, strict=False)
    plant = HopperPlant(env, plant_config(scenario), record=False)
    drive = Cia402Drive(env, plant, bus, node_id, on_frame=on_frame)

    def report() -> None:
        log.info(
            "drive t=%.1f s nmt=%s state=%s f=%.2f Hz psi=%.3f",
            env.now,
            drive.nmt_state,
            drive.machine.state.name.lower(),
            plant.frequency_hz,
            plant.psi,
        )

    drive.start()
    return run_node(env, drive, duration_s, report, report_every_s) | {
        "node_id": node_id,
        "psi": plant.psi,
        "max_psi": plant.max_psi,
        # Peak Ψ of each of the drive's runs (from a run request after a stop to the next).
        "cycle_peak_psi": plant.run_peaks_psi(),
        "frequency_hz": plant.frequency_hz,
        "drive_state": plant.drive_state,
        "drive_fault": plant.fault,
        "discharged_kg": plant.discharged_kg,
        "drive_faults": [{"t_s": t, "code": c} for t, c in drive.fault_log],
    }
