"""The drive's answer to an RPDO of the wrong length (CiA 301: EMCY 0x8210 too short, 0x8220 too long).

The drive runs in simulated time (its tick drains the bus), on one in-process ``virtual`` channel
with two other ends: the master's (valid NMT and RPDO1 frames; it also reads what the drive sends,
the EMCY frames decoded by canopen's own ``EmcyConsumer``) and a third node's (plain python-can
frames on RPDO1's COB-ID, a byte short or a byte long). The oracles: CiA 301's EMCY table and its
"one EMCY per error, an error reset when it is gone", the length of RPDO1 in the EDS (controlword
and vl target velocity, 4 bytes), the power state machine of CiA 402 (nothing but a valid
controlword moves it) and the RPDO deadline of 0x1400:05.
"""

from __future__ import annotations

import struct
import uuid

import can
import canopen
import pytest
import simpy
from canopen.emcy import EmcyConsumer

from plant_model.plant import HopperPlant
from pulsectl.canbus.canopen import eds_path
from pulsectl.canbus.canopen.drive import TICK_S, Cia402Drive
from pulsectl.canbus.canopen.master import state_of
from pulsectl.scenario.adapters import plant_config

NODE_ID = 5
RPDO1, EMCY = 0x200 + NODE_ID, 0x80 + NODE_ID
#: 0x1001 of a communication error: generic (bit 0) and communication (bit 4) (CiA 301).
GENERIC_COMMUNICATION = 0x01 | 0x10
RPM = 1500  # 25 Hz × 60
#: CiA 301's EMCY codes of an RPDO not processed: too short, too long.
SHORT, LONG = 0x8210, 0x8220


def rpdo1_length() -> int:
    """RPDO1's length in bytes by the EDS's default mapping (0x1600), independent of the drive."""
    od = canopen.objectdictionary.import_od(eds_path(), NODE_ID)
    entries = [od[0x1600][s].default for s in range(1, od[0x1600][0].default + 1)]
    return sum(entry & 0xFF for entry in entries) // 8


def bad_frame(controlword: int, rpm: int, how: str) -> bytes:
    """RPDO1 carrying ``controlword`` and ``rpm``, one byte short or one byte long."""
    data = struct.pack("<Hh", controlword, rpm)
    assert len(data) == rpdo1_length()
    return data[:-1] if how == "short" else data + b"\x00"


class Rig:
    """The drive on a virtual channel with a master's end and a third node's end."""

    def __init__(self, scenario):
        channel = f"pulsectl-{uuid.uuid4().hex}"
        self.buses = [
            can.Bus(interface="virtual", channel=channel, preserve_timestamps=True, ignore_config=True)
            for _ in range(3)
        ]
        self.drive_bus, self.master, self.third = self.buses
        self.env = simpy.Environment()
        self.plant = HopperPlant(self.env, plant_config(scenario), record=False)
        self.drive = Cia402Drive(self.env, self.plant, self.drive_bus, NODE_ID, realtime=False)
        self.emcy = EmcyConsumer()  # canopen's own decoding of the drive's EMCY frames
        self.drive.start()

    def close(self):
        self.drive.close()
        for bus in self.buses:
            bus.shutdown()

    def run(self, for_s: float) -> None:
        """Run the drive for ``for_s``; hand the EMCY frames it sent to the consumer."""
        self.env.run(until=self.env.now + for_s)
        while (msg := self.master.recv(timeout=0)) is not None:
            if msg.arbitration_id == EMCY:
                self.emcy.on_emcy(msg.arbitration_id, msg.data, msg.timestamp)

    def send(self, bus, cob_id: int, data: bytes) -> None:
        bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def rpdo(self, controlword: int, rpm: int) -> None:
        """A valid RPDO1 from the master, taken at the drive's next tick."""
        self.send(self.master, RPDO1, struct.pack("<Hh", controlword, rpm))
        self.run(TICK_S)

    def start_node(self) -> None:
        self.send(self.master, 0x000, bytes([0x01, NODE_ID]))
        self.run(TICK_S)
        assert self.drive.nmt_state == "OPERATIONAL"

    def enable(self, rpm: int = RPM) -> None:
        self.start_node()
        for controlword in (0x06, 0x07, 0x0F):
            self.rpdo(controlword, rpm)
        self.run(TICK_S)
        assert self.power_state == "OPERATION ENABLED"

    @property
    def power_state(self) -> str:
        return state_of(self.drive._get(0x6041))

    def codes(self) -> list[int]:
        return [e.code for e in self.emcy.log]

    def history(self) -> list[int]:
        """The pre-defined error field 0x1003, newest first."""
        return [self.drive._get(0x1003, s) for s in range(1, self.drive._get(0x1003, 0) + 1)]


@pytest.fixture
def rig(rig_a_160):
    bench = Rig(rig_a_160)
    yield bench
    bench.close()


@pytest.mark.parametrize(("how", "code"), [("short", SHORT), ("long", LONG)], ids=["short", "long"])
def test_a_malformed_rpdo_gives_one_emcy_and_the_drive_runs_on(rig, how, code):
    """Running at 1500 rpm; the third node's frame would stop the drive (controlword 0x00, 0 rpm) if
    read: one EMCY of CiA 301's code, 0x1001 and 0x1003 hold it, the frame is rejected and counted,
    and the power state and the plant's command are those of the last valid RPDO."""
    rig.enable()
    assert rig.plant.run_requested and rig.plant.frequency_hz == RPM / 60
    before = rig.drive.stats()["rejected"].get("wrong_length", 0)
    rig.send(rig.third, RPDO1, bad_frame(0x00, 0, how))
    rig.run(5 * TICK_S)
    assert rig.codes() == [code]
    (entry,) = rig.emcy.log
    assert entry.register == GENERIC_COMMUNICATION and entry.get_desc() == "Monitoring"
    assert rig.emcy.active == [entry]  # not reset: no valid RPDO1 since
    assert rig.drive._get(0x1001) == GENERIC_COMMUNICATION
    assert rig.history() == [code]
    assert rig.drive._get(0x603F) == 0  # an error of the bus, not a fault of the drive
    assert rig.drive.stats()["rejected"]["wrong_length"] == before + 1
    assert rig.power_state == "OPERATION ENABLED" and rig.drive._get(0x6040) == 0x0F
    assert rig.plant.run_requested and rig.plant.frequency_hz == RPM / 60


def test_a_stretch_of_bad_frames_is_one_emcy_and_a_valid_rpdo_resets_it(rig):
    """10 bad frames (short and long, several in one tick and over several ticks) are one error; the
    next valid RPDO1 ends it with the error reset EMCY (0x0000, 0x1001 back to 0); the next bad
    frame is a new error."""
    rig.enable()
    for i in range(10):
        rig.send(rig.third, RPDO1, bad_frame(0x0F, RPM, "short" if i % 3 else "long"))
        if i % 4 == 3:
            rig.run(TICK_S)
    rig.run(3 * TICK_S)
    assert rig.codes() == [LONG]  # the first frame of the stretch was the long one
    assert rig.drive.stats()["rejected"]["wrong_length"] == 10
    assert rig.history() == [LONG]
    rig.rpdo(0x0F, RPM)
    rig.run(TICK_S)
    assert rig.codes() == [LONG, 0x0000]
    assert rig.emcy.log[-1].register == 0 and rig.emcy.active == []  # canopen reads it as a reset
    assert rig.drive._get(0x1001) == 0
    assert rig.history() == [LONG]  # the history keeps it until the master clears 0x1003
    rig.rpdo(0x0F, RPM)  # more valid frames: nothing more to reset
    rig.send(rig.third, RPDO1, bad_frame(0x0F, RPM, "short"))
    rig.run(2 * TICK_S)
    assert rig.codes() == [LONG, 0x0000, SHORT]
    assert rig.history() == [SHORT, LONG]
    assert rig.power_state == "OPERATION ENABLED" and rig.plant.run_requested


@pytest.mark.parametrize("how", ["short", "long"])
def test_the_drive_never_starts_on_malformed_frames(rig, how):
    """Switched on and at rest: bad frames carrying "enable operation" and 1500 rpm enable nothing."""
    rig.start_node()
    for controlword in (0x06, 0x07):
        rig.rpdo(controlword, 0)
    assert rig.power_state == "SWITCHED ON" and not rig.plant.run_requested
    for _ in range(10):
        rig.send(rig.third, RPDO1, bad_frame(0x0F, RPM, how))
        rig.run(TICK_S)
    assert rig.codes() == [SHORT if how == "short" else LONG]
    assert rig.power_state == "SWITCHED ON" and rig.drive._get(0x6040) == 0x07
    assert rig.drive._get(0x6042) == 0
    assert not rig.plant.run_requested and rig.plant.frequency_hz == 0.0


def test_bad_frames_do_not_feed_the_rpdo_deadline(rig):
    """0x1400:05 = 60 ms: the master's RPDO1 stops, bad ones keep coming every tick; the deadline
    passes 60 ms after the last valid one (RPDO timeout 0x8250, reaction fault of 0x6007 = 1) as
    if no frame came at all. The 0x8210 error stays (no valid RPDO1 came again)."""
    deadline_s = 0.060
    rig.drive.node.sdo.download(0x1400, 5, struct.pack("<H", round(deadline_s * 1000)))  # pre-operational
    rig.drive.node.sdo.download(0x6007, 0, struct.pack("<h", 1))
    rig.enable()
    last_valid_s = rig.drive._last_rpdo  # the drive's time of the last valid RPDO1 it took
    while rig.env.now < last_valid_s + 3 * deadline_s:
        rig.send(rig.third, RPDO1, bad_frame(0x0F, RPM, "short"))
        rig.run(TICK_S)
    assert rig.codes() == [SHORT, 0x8250]
    ((t_s, code),) = rig.drive.fault_log
    assert code == 0x8250
    assert last_valid_s + deadline_s < t_s <= last_valid_s + deadline_s + TICK_S + 1e-9
    assert rig.power_state == "FAULT" and rig.plant.frequency_hz == 0.0
    assert rig.history() == [0x8250, SHORT]
    assert rig.drive._get(0x1001) == GENERIC_COMMUNICATION


def test_a_fault_reset_leaves_a_pdo_length_error_in_the_error_register(rig):
    """A lost master faults the drive (0x8130); a bad RPDO then adds 0x8210. The fault reset (by SDO:
    no valid RPDO1 may end the 0x8210 error first) clears 0x603F, and the error reset EMCY carries
    0x1001 with the communication error that still holds."""
    rig.drive.node.sdo.download(0x1016, 1, struct.pack("<I", (1 << 16) | 100))
    rig.send(rig.master, 0x701, bytes([0x05]))  # the master's heartbeat, once
    rig.enable()
    rig.run(0.2)  # no more heartbeat: the reaction of 0x6007 (default 1, fault)
    assert rig.power_state == "FAULT" and rig.codes() == [0x8130]
    rig.send(rig.third, RPDO1, bad_frame(0x00, 0, "long"))
    rig.run(2 * TICK_S)
    assert rig.codes() == [0x8130, LONG] and rig.emcy.log[-1].register == GENERIC_COMMUNICATION
    rig.send(rig.master, 0x701, bytes([0x05]))  # the heartbeat back, then a fault reset edge by SDO
    rig.run(TICK_S)
    for controlword in (0x00, 0x80):
        rig.drive.node.sdo.download(0x6040, 0, struct.pack("<H", controlword))
        rig.run(TICK_S)
    assert rig.power_state == "SWITCH ON DISABLED" and rig.drive._get(0x603F) == 0
    assert rig.codes() == [0x8130, LONG, 0x0000]
    assert rig.emcy.log[-1].register == GENERIC_COMMUNICATION  # the length error still holds
    assert rig.drive._get(0x1001) == GENERIC_COMMUNICATION
    rig.rpdo(0x00, 0)
    rig.run(TICK_S)
    assert rig.codes() == [0x8130, LONG, 0x0000, 0x0000] and rig.emcy.log[-1].register == 0
    assert rig.drive._get(0x1001) == 0


def test_a_malformed_rpdo_outside_operational_is_counted_without_an_emcy(rig):
    """Pre-operational processes no PDO, whatever its length; a stopped node sends no EMCY."""
    assert rig.drive.nmt_state == "PRE-OPERATIONAL"
    rig.send(rig.third, RPDO1, bad_frame(0x0F, RPM, "short"))
    rig.run(2 * TICK_S)
    rig.send(rig.master, 0x000, bytes([0x02, NODE_ID]))  # stop remote node
    rig.run(TICK_S)
    rig.send(rig.third, RPDO1, bad_frame(0x0F, RPM, "long"))
    rig.run(2 * TICK_S)
    assert rig.drive.nmt_state == "STOPPED"
    assert rig.codes() == [] and rig.history() == [] and rig.drive._get(0x1001) == 0
    assert rig.drive.stats()["rejected"]["wrong_length"] == 2
