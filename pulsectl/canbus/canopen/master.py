"""The pulse controller as a CANopen master of the CiA 402 drive (``pulsectl controller --profile cia402``).

:class:`Cia402Master` is a controller end of its own (a :class:`~pulsectl.canbus.nodes.GuardedNode`,
as the DBC profile's :class:`~pulsectl.canbus.nodes.ControllerNode` is one; neither subclasses the
other): the same controller decisions under the same guard (drive silent, stale sensors, faults,
the command against the drive's actual speed) and THE control loop, but its own wire: the drive is a
``canopen.RemoteNode`` of the shipped EDS (its object dictionary, PDO maps, NMT master with the
heartbeat consumer, EMCY consumer) on a :class:`~.network.NodeNetwork`. The frames are received
by the node's tick, as the DBC nodes receive theirs (:class:`~pulsectl.canbus.nodes.PollingSource`
in simulated time, :class:`~pulsectl.canbus.nodes.ThreadedSource` in real time), so the one code
runs in both. What canopen lacks is a client that never blocks (its SDO client waits for each
answer, which would stop simulated time): the expedited SDO transfers here are stepped by the tick.

Commissioning (the boot), in order:

1. wait for the drive's boot-up message or heartbeat (0x700 + node id); if it is not
   pre-operational, NMT "enter pre-operational";
2. SDO: check the device type 0x1000 (profile 402), then write modes of operation 0x6060 = 2 (vl),
   the ramps 0x6048/0x6049 and the max amount 0x6046:02 from ``[drive]``, the abort connection option
   0x6007 = 1 (fault), the RPDO deadline 0x1400:05 = ``[can] command_timeout``, the drive's producer
   heartbeat 0x1017 = half ``[can] status_timeout`` and its consumer heartbeat 0x1016:01 = this master's
   id with ``[can] command_timeout``;
3. NMT "start remote node"; from then on RPDO1 (controlword, vl target velocity) goes out every
   :data:`RPDO_CYCLE_S` and at once on a change;
4. walk the power state machine to operation enabled along canopen's own ``State402`` table (a fault
   is reset by a rising edge of controlword bit 7 here only, during the boot);
5. operation: controlword "enable operation" and vl target velocity = frequency × 60 rpm while the
   controller runs, 0 while it idles or holds (the drive ramps down by 0x6049).

The master produces its heartbeat every :data:`RPDO_CYCLE_S` from the start. It stops pulsing, with
the reason in its status (:attr:`reason`, ``stop_reason`` of its statistics), on an EMCY (any error
code, the drive's 0x8210/0x8220 for an RPDO of the wrong length among them; the first one since
the boot counts even if the drive's error reset comes in the same poll) that the drive's next
TPDO1 confirms (statusword fault, bit 3, or warning, bit 7), on the statusword's fault
bit, on the drive leaving operation enabled or NMT operational (once booted, a heartbeat with
another NMT state counts when the next one says the same), on an SDO refused during the boot,
and on a silent drive: no heartbeat within ``[can] status_timeout``, or, once started, no TPDO1
within it. A stopped master sends "shutdown" (the drive stops and stays disabled) and never resets
a fault nor enables the drive again by itself: only a master started anew runs the drive again, by
the boot above. The master does not receive its own RPDO1: a frame another node sends on that
COB-ID never becomes the data of the master's next one.

CANopen has no authentication: any node may send an EMCY or a heartbeat with the drive's COB-ID.
One such frame alone does not stop the master (denial of service by one frame): an EMCY the
drive's own statusword does not confirm is logged and dropped at the next TPDO1, and a heartbeat
that says the drive left operational is taken when the next heartbeat says so too. A drive that
really faults shows it in every TPDO1 from then on, and one that really left operational says so
in every heartbeat (and sends no TPDO1, which the silence rule catches besides).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import struct
from queue import Empty
from typing import Any, NamedTuple

import can
import canopen
import simpy
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)

from plant_model.plant import Observation
from pulsectl.canbus.canopen import RPM_PER_HZ, eds_path, refuse_dbc_faults
from pulsectl.canbus.canopen.drive import default_ramp
from pulsectl.canbus.canopen.network import NodeNetwork
from pulsectl.canbus.nodes import SENSOR_TIMEOUT_CYCLES, GuardedNode
from pulsectl.control.contract import Controller, StopReason
from pulsectl.control.guard import GuardSettings
from pulsectl.scenario.settings import Scenario

log = logging.getLogger(__name__)

#: The master's own node id (its heartbeat's COB-ID is 0x700 + this).
MASTER_NODE_ID = 1
#: Device type 0x1000, low 16 bits: the device profile (CiA 402, drives and motion control).
PROFILE_402 = 402
#: Modes of operation 0x6060: velocity mode "vl".
MODE_VL = 2
#: Abort connection option code 0x6007 the master sets: 1, fault (ramp to stop, latched).
ABORT_OPTION_FAULT = 1
#: Statusword bits that confirm an EMCY of the drive: fault (bit 3), warning (bit 7).
SW_FAULT, SW_WARNING = 1 << 3, 1 << 7
#: Generic error (CiA 301 EMCY code), the drive fault of a statusword fault without an EMCY seen.
GENERIC_ERROR = 0x1000
#: Receive tick while the boot waits for answers (SDO, state machine).
BOOT_POLL_S = 0.005
#: How long an SDO answer may take, and how often a request goes out before the drive counts as silent.
SDO_TIMEOUT_S = 0.5
SDO_TRIES = 2
#: NMT states of the heartbeat (CiA 301).
NMT_STATES = {0: "INITIALISING", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}
NMT_START, NMT_ENTER_PREOPERATIONAL = 0x01, 0x80
#: The heartbeat's state byte for operational (CiA 301), the state NMT start asks for.
NMT_OPERATIONAL = 0x05

_OD = canopen.objectdictionary.import_od(eds_path())
#: RPDO1 cycle of the master: the EDS's TPDO1 event timer (what the drive reports, it is told as often).
RPDO_CYCLE_S = _OD[0x1800][5].default / 1000.0
#: TPDO2 (the sensors) period of the EDS: the default sensor timeout is SENSOR_TIMEOUT_CYCLES of it.
SENSORS_CYCLE_S = _OD[0x1801][5].default / 1000.0
#: The master's codes of why it stopped (its statistics' ``stop_reason``), as CiA 301 EMCY error codes:
#: no error, generic, heartbeat or life guard error, and manufacturer-specific ones for the rest.
STOP_CODES = {
    StopReason.NONE: 0x0000,
    StopReason.DRIVE_FAULT: GENERIC_ERROR,
    StopReason.DRIVE_SILENT: 0x8130,
    StopReason.OPERATOR: 0xFF00,
    StopReason.SENSORS_STALE: 0xFF01,
    StopReason.DRIVE_DISOBEYS: 0xFF02,
}


class Rpdo1(NamedTuple):
    """What the master's RPDO1 carries: the controlword 0x6040 and the vl target velocity 0x6042."""

    controlword: int
    target_rpm: int


@functools.cache  # a pure function of 16 bits, asked several times in every cycle
def state_of(statusword: int) -> str:
    """The CiA 402 power state a statusword shows, as canopen's ``State402`` names it.

    >>> state_of(0x0237), state_of(0x0240), state_of(0x0008)
    ('OPERATION ENABLED', 'SWITCH ON DISABLED', 'FAULT')
    """
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def pdo_value(var: Any) -> Any:
    """What canopen's ``var.raw`` gives for a PDO variable (its OD entry decoding the map's bytes),
    without the debug text ``raw`` formats on every read, wanted or not (the master reads every cycle)."""
    return var.od.decode_raw(var.get_data())


def milliseconds(seconds: float) -> int:
    """A time for a CANopen object in whole ms, at least 1 (0 would switch the service off)."""
    return max(1, round(seconds * 1000.0))


@dataclasses.dataclass
class SdoAccess:
    """One expedited SDO transfer (CiA 301) of the boot: a download of ``value``, or an upload."""

    index: int
    subindex: int
    value: int | None = None  # None: upload
    tries: int = 0
    sent_s: float = -math.inf

    def describe(self) -> str:
        where = f"0x{self.index:04X}:{self.subindex:02X}"
        return f"SDO read of {where}" if self.value is None else f"SDO write {where} = {self.value}"

    def request(self, od: canopen.objectdictionary.ODVariable) -> bytes:
        if self.value is None:
            return SDO_STRUCT.pack(REQUEST_UPLOAD, self.index, self.subindex) + bytes(4)
        data = od.encode_raw(self.value)
        command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | ((4 - len(data)) << 2)
        return SDO_STRUCT.pack(command, self.index, self.subindex) + data.ljust(4, b"\0")

    def answer(self, response: bytes, od: canopen.objectdictionary.ODVariable) -> int | None:
        """The value read (uploads) or None; raises SdoAbortedError on an abort, ValueError on nonsense."""
        command, index, subindex = SDO_STRUCT.unpack_from(response)
        if (index, subindex) != (self.index, self.subindex):
            raise ValueError(f"an SDO answer for 0x{index:04X}:{subindex:02X}")
        if command == RESPONSE_ABORTED:
            raise SdoAbortedError(struct.unpack_from("<L", response, 4)[0])
        if self.value is not None:
            if command != RESPONSE_DOWNLOAD:
                raise ValueError(f"SDO answer 0x{command:02X} to a download")
            return None
        if command & 0xE0 != RESPONSE_UPLOAD or not command & EXPEDITED:
            raise ValueError(f"SDO answer 0x{command:02X} to an expedited upload")
        size = 4 - ((command >> 2) & 0x3) if command & SIZE_SPECIFIED else 4
        return od.decode_raw(response[4 : 4 + size])


class Cia402Master(GuardedNode):
    """The pulse controller as CANopen master of CiA 402 drive ``drive_node_id`` on ``bus``.

    Parameters
    ----------
    env : simpy.Environment
    controller : Controller
    bus : can.BusABC
        Injected; the node never opens or shuts it down.
    drive_node_id : int
        1-127, the drive's node id.
    frequency_hz, ramp_up_s, ramp_down_s : float
        ``[drive]``: the vl ramps 0x6048/0x6049 it writes, and the max amount 0x6046:02.
    master_node_id : int
        Its own node id (its heartbeat).
    status_timeout_s, startup_timeout_s, command_timeout_s, sensor_timeout_s : float
        ``[can]``: see the module's notes; ``sensor_timeout_s`` defaults to
        :data:`~pulsectl.canbus.nodes.SENSOR_TIMEOUT_CYCLES` periods of TPDO2.
    realtime : bool
    on_frame : callable, optional
        Called with every frame sent, and in real time also every frame received.
    """

    silent_what = "heartbeat or TPDO1 of the drive"
    sensors_what = "TPDO2 (the hopper's sensors)"

    def __init__(
        self,
        env: simpy.Environment,
        controller: Controller,
        bus: can.BusABC,
        *,
        drive_node_id: int,
        frequency_hz: float,
        ramp_up_s: float,
        ramp_down_s: float,
        master_node_id: int = MASTER_NODE_ID,
        status_timeout_s: float = 0.1,
        startup_timeout_s: float = 10.0,
        command_timeout_s: float = 0.06,
        sensor_timeout_s: float | None = None,
        realtime: bool = False,
        on_frame: Any = None,
        late_threshold_s: float = 0.005,
    ) -> None:
        for what, node_id in (("drive", drive_node_id), ("master", master_node_id)):
            if not 1 <= node_id <= 127:
                raise ValueError(f"{what} node id must be 1-127, got {node_id!r}")
        if drive_node_id == master_node_id:
            raise ValueError(f"the drive and the master need two node ids, got {drive_node_id} for both")
        settings = GuardSettings(
            status_timeout_s=status_timeout_s,
            startup_timeout_s=startup_timeout_s,
            sensor_timeout_s=SENSOR_TIMEOUT_CYCLES * SENSORS_CYCLE_S
            if sensor_timeout_s is None
            else sensor_timeout_s,
            ramp_up_s=ramp_up_s,
            ramp_down_s=ramp_down_s,
            status_period_s=RPDO_CYCLE_S,  # TPDO1's event timer
        )
        # The boot resets what faults the drive had: the reset masking lasts until the boot is done.
        super().__init__(
            env,
            controller,
            bus,
            settings,
            reset_until_s=math.inf,
            realtime=realtime,
            on_frame=None,  # the frames go out through the network, which logs them
            late_threshold_s=late_threshold_s,
        )
        self.status: dict[str, int] | None = None
        self.on_frame = on_frame  # received frames, in real time (CanNode.receive_all's log)
        self.drive_node_id, self.master_node_id = drive_node_id, master_node_id
        self.network = NodeNetwork(bus, env=None if realtime else env, on_frame=on_frame)
        self.drive = canopen.RemoteNode(
            drive_node_id, canopen.objectdictionary.import_od(eds_path(), drive_node_id)
        )
        self.network.add_node(self.drive)
        self.network.unsubscribe(0, self.drive.nmt.on_command)  # a master takes no NMT commands
        for maps in (self.drive.tpdo, self.drive.rpdo):
            maps.read(from_od=True)  # subscribes every map, the RPDOs too
        for pdo_map in self.drive.rpdo.map.values():
            # What the master sends, it does not receive: another node's frame on that COB-ID would
            # become the data of its next RPDO (a frame of the wrong length, sent on and on).
            if pdo_map.on_message in self.network.subscribers.get(pdo_map.cob_id, ()):
                self.network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
        self.drive.tpdo.subscribe()
        self._tpdo = {m.cob_id: m for m in self.drive.tpdo.map.values() if m.enabled}
        self._status_pdo = self.drive.tpdo[1]
        self._sensor_pdo = self.drive.tpdo[2]
        self._rpdo = self.drive.rpdo[1]
        # The mapped variables read and written every cycle, looked up once (the maps are read once).
        self._statusword_var, self._rpm_var = self._status_pdo[0x6041], self._status_pdo[0x6044]
        self._mass_var, self._level_var = self._sensor_pdo[0x2100], self._sensor_pdo[0x2101]
        self._switches_var = self._sensor_pdo[0x2102]
        self._controlword_var, self._target_var = self._rpdo[0x6040], self._rpdo[0x6042]
        self._rpdo_packed: Rpdo1 | None = None  # what RPDO1's data holds now
        self._lengths = {
            0x700 + drive_node_id: (1,),
            0x080 + drive_node_id: (8,),
            0x580 + drive_node_id: (8,),
            **{cob: (m.length // 8,) for cob, m in self._tpdo.items()},
        }
        self.emcy_log: list[tuple[float, int, int]] = []
        #: The first error EMCY since the boot: it stops pulsing even if an error reset follows at once.
        self.emcy_error: canopen.emcy.EmcyError | None = None
        self.drive.emcy.add_callback(self._on_emcy)
        #: An error EMCY not yet confirmed by a TPDO1 read after it.
        self._emcy_unconfirmed: canopen.emcy.EmcyError | None = None
        self._status_pdo.add_callback(self._on_status_pdo)
        #: The NMT state of the drive's last heartbeat (0 its boot-up), None before the first one;
        #: once booted, a change counts when two heartbeats in a row say it.
        self.drive_nmt_received: int | None = None
        self._nmt_heard: int | None = None  # a new state one heartbeat said, awaiting the next
        self.drive.nmt.add_heartbeat_callback(self._on_drive_heartbeat)
        # The boot, as a list of steps.
        self.first_run_s = math.inf
        self.phase_of_boot = "waiting for the drive"
        self._sdo_queue = self._configuration(frequency_hz, ramp_up_s, ramp_down_s, command_timeout_s)
        self._sdo: SdoAccess | None = None
        self._started_s: float | None = None  # NMT start sent
        self._booted = False
        self._sdo_refused: str | None = None
        self._controlword = 0
        self._target_rpm = 0
        self._sent_rpdo: Rpdo1 | None = None
        self._next_rpdo_s = 0.0
        self.run()
        env.process(self._status_loop())

    # -- the configuration ---------------------------------------------------------------

    def _configuration(
        self, frequency_hz: float, ramp_up_s: float, ramp_down_s: float, command_timeout_s: float
    ) -> list[SdoAccess]:
        up, down = default_ramp(frequency_hz, ramp_up_s), default_ramp(frequency_hz, ramp_down_s)
        return [
            SdoAccess(0x1000, 0),
            SdoAccess(0x6060, 0, MODE_VL),
            SdoAccess(0x6048, 1, up[0]),
            SdoAccess(0x6048, 2, up[1]),
            SdoAccess(0x6049, 1, down[0]),
            SdoAccess(0x6049, 2, down[1]),
            SdoAccess(0x6046, 2, max(math.ceil(frequency_hz * RPM_PER_HZ), 1)),
            SdoAccess(0x6007, 0, ABORT_OPTION_FAULT),
            SdoAccess(0x1400, 5, milliseconds(command_timeout_s)),
            SdoAccess(0x1017, 0, milliseconds(self.status_timeout_s / 2.0)),
            SdoAccess(0x1016, 1, (self.master_node_id << 16) | milliseconds(command_timeout_s)),
        ]

    def _od(self, index: int, subindex: int) -> Any:
        obj = self.drive.object_dictionary[index]
        return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]

    # -- receiving -----------------------------------------------------------------------

    def _judge(self, msg: can.Message) -> str | None:
        lengths = self._lengths.get(msg.arbitration_id)
        if lengths is not None and len(msg.data) not in lengths:
            return "wrong_length"
        return None

    def receive_all(self) -> None:
        frames = self.source.drain()
        if not frames:
            return
        if self.realtime and self.on_frame is not None:
            for _, msg in frames:
                self.on_frame(msg)
        self.network.deliver(frames, self.clock(), self._judge)
        heartbeat = self.drive.nmt.timestamp
        if self._started_s is None or heartbeat is None:
            self.status_time_s = heartbeat
        else:  # once started, the drive must also keep sending TPDO1
            seen = self._status_pdo.timestamp
            self.status_time_s = min(heartbeat, self._started_clock if seen is None else seen)
        if self._status_pdo.timestamp is not None:
            self.status = {"statusword": pdo_value(self._statusword_var), "rpm": pdo_value(self._rpm_var)}
        if self._sensor_pdo.timestamp is not None:
            self.sensors_time_s = self._sensor_pdo.timestamp

    def _on_emcy(self, entry: canopen.emcy.EmcyError) -> None:
        """Log every EMCY; keep the first error one (canopen's ``active`` forgets it at an error reset,
        which may come in the same poll: whether the master stops must not hang on that)."""
        self.emcy_log.append((float(self.env.now), entry.code, entry.register))
        if entry.code & 0xFF00:
            if self.emcy_error is None and self._emcy_unconfirmed is None:
                self._emcy_unconfirmed = entry  # the next TPDO1 tells whether the drive sent it
            log.warning(
                "controller: EMCY 0x%04X from drive node %d: %s", entry.code, self.drive_node_id, entry
            )

    def _on_status_pdo(self, pdo_map: Any) -> None:
        """Each TPDO1, in order with the EMCY frames: it confirms the EMCY read before it, or drops it."""
        entry = self._emcy_unconfirmed
        if entry is None:
            return
        self._emcy_unconfirmed = None
        if pdo_value(pdo_map[0x6041]) & (SW_FAULT | SW_WARNING):
            if self.emcy_error is None:
                self.emcy_error = entry
        else:
            log.warning(
                "controller: EMCY 0x%04X not confirmed by drive node %d's statusword: ignored",
                entry.code,
                self.drive_node_id,
            )

    def _on_drive_heartbeat(self, state: int) -> None:
        """canopen's heartbeat callback: the state the drive sent (not what the master last commanded).

        Once booted, another state than the one held counts when the next heartbeat says it too;
        but operational, the state the master's NMT start asked for, counts from the first
        heartbeat that says it. (The last heartbeat before the start said pre-operational, and two
        in a row after it take up to the status timeout, as long as the fault mask after the start:
        one forged "pre-operational" between them kept the boot's state past the mask and stopped
        the master. A forged "operational" delays a real change by one heartbeat at most, and a
        drive out of operational sends no TPDO1, which the silence rule catches.)
        """
        held = self.drive_nmt_received
        commanded = state == NMT_OPERATIONAL and self._started_s is not None
        if not self._booted or held is None or state == held or state == self._nmt_heard or commanded:
            self.drive_nmt_received, self._nmt_heard = state, None
        else:
            self._nmt_heard = state

    @property
    def drive_nmt_state(self) -> str | None:
        state = self.drive_nmt_received
        return None if state is None else NMT_STATES.get(state & 0x7F, f"0x{state:02X}")

    @property
    def power_state(self) -> str | None:
        return None if self.status is None else state_of(self.status["statusword"])

    def trouble(self) -> tuple[int, str] | None:
        """What stops pulsing that the drive shows: (code for Observation.drive_fault, why), else None."""
        e = self.emcy_error
        if e is not None:
            return (
                e.code,
                f"EMCY 0x{e.code:04X} from drive node {self.drive_node_id} ({e.get_desc() or 'error'})",
            )
        if self._sdo_refused is not None:
            return GENERIC_ERROR, self._sdo_refused
        state = self.power_state
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            return GENERIC_ERROR, f"drive node {self.drive_node_id} statusword: {state.lower()}"
        if self._booted and state != "OPERATION ENABLED":
            return (
                GENERIC_ERROR,
                f"drive node {self.drive_node_id} left operation enabled ({(state or '?').lower()})",
            )
        nmt = self.drive_nmt_state
        if self._booted and nmt not in ("OPERATIONAL", None):
            return GENERIC_ERROR, f"drive node {self.drive_node_id} left NMT operational ({nmt.lower()})"
        return None

    def observation(self) -> Observation | None:
        if self.status is None:
            return None
        rpm = float(self.status["rpm"])
        trouble = self.trouble()
        pdo = self._sensor_pdo
        sensors = pdo.timestamp is not None
        bits = pdo_value(self._switches_var) if sensors else 0
        target = self._target_rpm
        if trouble is not None and trouble[0] and self.power_state in ("FAULT", "FAULT REACTION ACTIVE"):
            state = "fault"
        elif rpm == 0.0:
            state = "off"
        elif self.power_state == "OPERATION ENABLED" and rpm < target:
            state = "accelerating"
        elif self.power_state == "OPERATION ENABLED" and rpm == target:
            state = "running"
        else:
            state = "decelerating"
        return Observation(
            time_s=self.env.now,
            mass_kg=float(pdo_value(self._mass_var)) if sensors else math.nan,
            level_psi=pdo_value(self._level_var) / 10000.0 if sensors else math.nan,
            switches=tuple(bool(bits >> i & 1) for i in range(8)),
            drive_state=state,
            frequency_hz=rpm / RPM_PER_HZ,
            drive_fault=0 if trouble is None else trouble[0],
        )

    def fault_reason(self) -> str | None:
        """What the drive shows of its fault (an EMCY, the statusword, NMT, a refused SDO)."""
        trouble = self.trouble()
        return None if trouble is None else trouble[1]

    @property
    def stop_reason(self) -> int:
        """Why the master stopped, as its :data:`STOP_CODES` code it."""
        return STOP_CODES[self.guard.stop_reason]

    # -- the boot --------------------------------------------------------------------------

    def _boot_step(self, now: float) -> None:
        nmt = self.drive_nmt_state
        if self._sdo_refused is not None or nmt is None:
            return
        if self._started_s is None and self._sdo is None and not self._sdo_queue:
            self.drive.nmt.send_command(NMT_START)
            self._started_s, self._started_clock = now, self.clock()
            self.phase_of_boot = "walking the power state machine"
            log.info("controller: drive node %d configured; NMT start", self.drive_node_id)
            return
        if self._started_s is not None:
            self._enable_step(now)
            return
        if nmt != "PRE-OPERATIONAL":
            if self.phase_of_boot != "entering pre-operational":
                self.drive.nmt.send_command(NMT_ENTER_PREOPERATIONAL)
                self.phase_of_boot = "entering pre-operational"
            return
        self.phase_of_boot = "configuring by SDO"
        self._sdo_step(now)

    def _sdo_step(self, now: float) -> None:
        access = self._sdo or self._sdo_queue.pop(0)
        self._sdo = access
        od = self._od(access.index, access.subindex)
        try:
            response = self.drive.sdo.responses.get_nowait()
        except Empty:
            response = None
        if response is not None and access.tries:
            try:
                value = access.answer(response, od)
            except SdoAbortedError as exc:
                self._refused(access, f"abort 0x{exc.code:08X}: {exc}")
                return
            except ValueError as exc:
                self._refused(access, str(exc))
                return
            if access.index == 0x1000 and value is not None and value & 0xFFFF != PROFILE_402:
                self._refused(access, f"device type 0x{value:08X} is not a CiA 402 drive")
                return
            log.debug("controller: %s done", access.describe())
            self._sdo = None
            if self._sdo_queue:
                self._sdo_step(now)
            return
        if access.tries and self.clock() - access.sent_s < SDO_TIMEOUT_S:
            return
        if access.tries >= SDO_TRIES:
            # No answer: the drive is as good as silent.
            self._sdo_refused = f"no answer of drive node {self.drive_node_id} to {access.describe()}"
            self.stop_for_good(StopReason.DRIVE_SILENT, f"drive silent: {self._sdo_refused}")
            return
        access.tries += 1
        access.sent_s = self.clock()
        self.network.send_message(0x600 + self.drive_node_id, access.request(od))

    def _refused(self, access: SdoAccess, why: str) -> None:
        self._sdo_refused = f"drive node {self.drive_node_id} refused the {access.describe()} ({why})"
        self.reset_until_s = -math.inf  # no fault of the drive is being reset: this one counts
        self.stop_for_good(StopReason.DRIVE_FAULT, f"{self._sdo_refused}: pulsing stopped")

    def _enable_step(self, now: float) -> None:
        """Toward operation enabled, one controlword per statusword, by canopen's State402 table."""
        state = self.power_state if self._status_pdo.timestamp is not None else None
        if state is None or state in ("NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE", "UNKNOWN"):
            self._controlword = State402.CW_DISABLE_VOLTAGE
        elif state == "FAULT":
            # A rising edge of bit 7: 0x00, then 0x80.
            reset = State402.CW_SWITCH_ON_DISABLED
            self._controlword = reset if self._sent_rpdo and self._sent_rpdo.controlword == 0 else 0
        elif state == "OPERATION ENABLED":
            self._booted = True
            self.first_run_s = self.reset_until_s = now
            self.drive.emcy.active.clear()  # what was there before is reset
            self.emcy_error = self._emcy_unconfirmed = None
            self.phase_of_boot = "done"
            self._controlword = State402.CW_OPERATION_ENABLED
            log.info("controller: drive node %d in operation enabled at %.3f s", self.drive_node_id, now)
        else:
            following = State402.next_state_indirect(state)
            self._controlword = State402.TRANSITIONTABLE[(state, following)]

    # -- the loop --------------------------------------------------------------------------

    @property
    def stopped_for_good(self) -> bool:
        return self.guard.stopped_for_good or self._sdo_refused is not None

    def rpdo_command(self) -> Rpdo1:
        """What RPDO1 carries now."""
        if not self._booted:
            return Rpdo1(self._controlword, 0)
        if self.stopped_for_good:
            return Rpdo1(State402.CW_SHUTDOWN, 0)
        cmd = self.controller.command
        run = cmd.run and self.hold_reason is None
        rpm = round(cmd.frequency_hz * RPM_PER_HZ) if run else 0
        return Rpdo1(State402.CW_OPERATION_ENABLED, rpm)

    def _send_rpdo(self, command: Rpdo1) -> None:
        if command != self._rpdo_packed:  # else the map's data holds these values already
            # canopen's ``var.raw = value`` is these two calls (and a debug line formatted whether or not
            # it is logged); a map re-packed only on a change, as the drive's TPDOs are.
            values = ((self._controlword_var, command.controlword), (self._target_var, command.target_rpm))
            for var, value in values:
                var.set_data(var.od.encode_raw(value))
            self._rpdo_packed = command
        self._rpdo.transmit()
        self._sent_rpdo = command
        self._target_rpm = command.target_rpm
        run = command.controlword == State402.CW_OPERATION_ENABLED and command.target_rpm > 0
        self.guard.sent(self.env.now, run)

    def transmit(self, now: float, command: Any) -> None:
        """The boot's next step; once started, RPDO1 every cycle and at once on a change."""
        if not self._booted:
            self._boot_step(now)
        if self._started_s is not None:
            rpdo = self.rpdo_command()
            if now >= self._next_rpdo_s - 1e-12:
                self._send_rpdo(rpdo)
                self._next_rpdo_s += RPDO_CYCLE_S
                if self._next_rpdo_s <= now:
                    self._next_rpdo_s = now + RPDO_CYCLE_S
            elif rpdo != self._sent_rpdo:
                self._send_rpdo(rpdo)  # a decision between cycles goes out at once
        else:
            self._next_rpdo_s = now

    def wait(self, now: float) -> simpy.Event:
        env = self.env
        step = RPDO_CYCLE_S if self._booted else BOOT_POLL_S
        wake = (self._next_rpdo_s if self._booted else now + step) - now
        wait = env.timeout(max(wake, 0.0))
        deadline = self.controller.next_deadline_s
        if deadline is not None and deadline < now + wake:
            wait = env.any_of([wait, env.timeout(max(deadline - now, 0.0))])
        return wait

    def _status_loop(self):
        """The master's producer heartbeat (NMT state operational), every RPDO cycle."""
        while True:
            self.network.send_message(0x700 + self.master_node_id, bytes([0x05]))
            yield self.env.timeout(RPDO_CYCLE_S)

    def stats(self) -> dict[str, Any]:
        base = super().stats()
        return base | {
            "sent": dict(self.network.sent),
            "accepted": dict(self.network.received),
            "rejected": dict(self.network.rejected),
            "node_id": self.master_node_id,
            "drive_node_id": self.drive_node_id,
            "drive_nmt_state": self.drive_nmt_state,
            "drive_power_state": None if self.power_state is None else self.power_state.lower(),
            "boot": self.phase_of_boot,
            "stop_reason": self.stop_reason,
            "stop_reason_name": str(self.guard.stop_reason),
            "start_sequence_s": self.first_run_s - self.start_s if self._booted else None,
            "emcy": [{"t_s": t, "code": c, "register": r} for t, c, r in self.emcy_log],
        }


def make_master(scenario: Scenario, drive_node_id: int, **kwargs: Any):
    """A factory ``(env, controller, bus) -> Cia402Master`` with the scenario's ``[drive]`` and ``[can]``."""
    refuse_dbc_faults(scenario)
    cfg, drive = scenario.can, scenario.drive

    def make(env: simpy.Environment, controller: Controller, bus: can.BusABC, **more: Any) -> Cia402Master:
        return Cia402Master(
            env,
            controller,
            bus,
            drive_node_id=drive_node_id,
            frequency_hz=drive.frequency_hz,
            ramp_up_s=drive.ramp_up_s,
            ramp_down_s=drive.ramp_down_s,
            status_timeout_s=cfg.status_timeout_s,
            startup_timeout_s=cfg.startup_timeout_s,
            command_timeout_s=cfg.command_timeout_s,
            sensor_timeout_s=cfg.sensor_timeout_s,
            **kwargs,
            **more,
        )

    return make
