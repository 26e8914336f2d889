"""The simulated CiA 402 drive commissioned by a PLC-like master written directly with ``canopen``.

The master is python-canopen's own ``BaseNode402`` (a ``RemoteNode``) on the other end of an
in-process ``virtual`` bus, reading the shipped EDS, as a PLC would: it waits for the boot-up,
configures the drive by SDO in pre-operational, starts the node, walks the power state machine with
RPDO controlwords, commands a vl target velocity and watches the TPDOs, its own heartbeat
consumed by the drive. Nothing of pulsectl is used on the master's side but the EDS path.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import can
import canopen
import pytest
import simpy.rt
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError
from numpy.testing import assert_allclose

from plant_model.plant import HopperPlant
from pulsectl.canbus.canopen import eds_path
from pulsectl.canbus.canopen.drive import Cia402Drive
from pulsectl.scenario.adapters import plant_config

NODE_ID = 5
MASTER_ID = 1
HEARTBEAT_MS = 50
#: The master's heartbeat as the drive consumes it (CiA 301: node id << 16 | time in ms).
CONSUMER_TIME_MS = 200
#: vl ramps the master writes (0x6048/0x6049): 1500 rpm per 1 s, i.e. 25 Hz/s of vibration.
RAMP_RPM, RAMP_S = 1500, 1
TARGET_RPM = 1500  # 25 Hz × 60


class DriveThread:
    """The drive node and its plant in a real-time SimPy run on a thread of its own."""

    def __init__(self, scenario, bus):
        self.env = simpy.rt.RealtimeEnvironment(factor=1.0, strict=False)
        self.plant = HopperPlant(self.env, plant_config(scenario), record=False)
        self.drive = Cia402Drive(self.env, self.plant, bus, NODE_ID)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.error: BaseException | None = None

    def _run(self):
        def until_stopped():
            while not self._stop.is_set():
                yield self.env.timeout(0.01)

        try:
            self.drive.start()
            self.env.sync()
            self.env.run(until=self.env.process(until_stopped()))
        except BaseException as exc:  # the test sees it in stop()
            self.error = exc
        finally:
            self.drive.close()

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=10)
        assert not self._thread.is_alive(), "the drive thread does not stop"
        if self.error is not None:
            raise self.error


def wait_for(predicate, timeout_s, what):
    """Poll ``predicate`` until true; a generous "does not hang" bound, not a timing assertion."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def commissioned_setup(rig_a_160, virtual_pair):
    drive_bus, master_bus = virtual_pair
    scenario = dataclasses.replace(
        rig_a_160, drive=dataclasses.replace(rig_a_160.drive, ramp_up_s=3.0, ramp_down_s=3.0)
    )
    network = canopen.Network(master_bus)
    network.NOTIFIER_CYCLE = 0.1  # a prompt stop at the end of the test
    master = BaseNode402(NODE_ID, eds_path())
    network.add_node(master)
    network.connect()
    sim = DriveThread(scenario, drive_bus)
    try:
        yield sim, network, master
    finally:
        try:
            network.disconnect()  # stops the notifier; the bus is the fixture's
        finally:
            sim.stop()


def test_plc_master_commissions_the_drive(commissioned_setup):
    sim, network, master = commissioned_setup
    bootups = []
    network.subscribe(0x700 + NODE_ID, lambda cob, data, ts: bootups.append(bytes(data)))
    sim.start()
    # Boot-up message, then the producer heartbeat in pre-operational (0x7F).
    wait_for(lambda: bytes([0]) in bootups, 5, "the boot-up message")
    master.nmt.wait_for_heartbeat(timeout=2)
    assert master.nmt.state == "PRE-OPERATIONAL"
    assert master.sdo[0x1000].raw == 0x00010192

    # SDO configuration in pre-operational: mode, ramps, the consumer heartbeat.
    master.sdo[0x6060].raw = 2
    for index in (0x6048, 0x6049):
        master.sdo[index][1].raw = RAMP_RPM
        master.sdo[index][2].raw = RAMP_S
    master.sdo[0x1016][1].raw = (MASTER_ID << 16) | CONSUMER_TIME_MS
    heartbeat = network.send_periodic(0x700 + MASTER_ID, [0x05], HEARTBEAT_MS / 1000.0)
    try:
        # Bad accesses answered with the CiA 301 abort codes.
        for index, sub, value, code in [
            (0x6060, 0, 1, 0x06090030),  # profile position: not a mode this drive supports
            (0x6041, 0, 0, 0x06010002),  # statusword is read-only
            (0x6007, 0, 7, 0x06090031),  # above the EDS's HighLimit (3)
            (0x1600, 1, 0x60410010, 0x06040041),  # an RPDO cannot map the statusword
        ]:
            with pytest.raises(SdoAbortedError) as info:
                target = master.sdo[index] if sub == 0 else master.sdo[index][sub]
                target.raw = value
            assert info.value.code == code, hex(index)
        with pytest.raises(SdoAbortedError) as info:
            master.sdo.upload(0x7000, 0)
        assert info.value.code == 0x06020000

        master.setup_402_state_machine()  # reads the PDO configuration over SDO
        # PDOs are ignored outside operational: a controlword RPDO in pre-operational does nothing.
        master.rpdo[1]["Controlword"].raw = 0x06
        master.rpdo[1].transmit()
        time.sleep(0.1)
        assert master.sdo[0x6041].raw & 0x4F == 0x40  # still switch on disabled
        assert master.tpdo[1].wait_for_reception(timeout=0.2) is None  # no TPDO in pre-operational

        master.nmt.state = "OPERATIONAL"
        master.tpdo[1].wait_for_reception(timeout=2)
        master.state = "OPERATION ENABLED"  # canopen walks 2, 3, 4 and checks each statusword
        assert master.statusword & 0x6F == 0x27

        # The vl target velocity: reached along the ramp.
        master.rpdo_pointers[0x6042].raw = TARGET_RPM
        master.rpdo[1].transmit()
        seen = []
        master.tpdo[1].add_callback(lambda m: seen.append(m["vl velocity actual value"].raw))
        wait_for(lambda: seen and seen[-1] == TARGET_RPM, 10, "the target velocity")
        assert any(0 < v < TARGET_RPM for v in seen), "the velocity jumped instead of ramping"
        assert seen == sorted(seen)
        # The ramp the plant runs: 1500 rpm/s = 25 Hz/s, i.e. 0 to 25 Hz in 1 s.
        assert_allclose(sim.plant.config.drive.ramp_up_s, 25.0 / (RAMP_RPM / 60 / RAMP_S), rtol=1e-12)
        assert_allclose(sim.plant.frequency_hz, TARGET_RPM / 60.0, rtol=1e-12)
        assert master.sdo[0x6041].raw & 0x0400, "target reached (bit 10) once the ramp is done"

        # The master's heartbeat stops: fault (reaction 1 of 0x6007), 0x8130 and an EMCY frame.
        master.emcy.reset()
        heartbeat.stop()
        heartbeat = None
        emcy = master.emcy.wait(0x8130, timeout=3)
        assert emcy is not None and emcy.code == 0x8130
        assert emcy.register & 0x11 == 0x11  # generic and communication error
        wait_for(lambda: master.statusword & 0x4F == 0x08, 5, "the fault state")
        assert master.sdo[0x603F].raw == 0x8130
        assert master.sdo[0x1003][1].raw == 0x8130
        assert sim.plant.frequency_hz == 0.0  # it ramped to stop before the fault state

        # The heartbeat back and a fault reset (rising edge of bit 7): switch on disabled, no error.
        heartbeat = network.send_periodic(0x700 + MASTER_ID, [0x05], HEARTBEAT_MS / 1000.0)
        time.sleep(2 * HEARTBEAT_MS / 1000.0)
        master.controlword = 0x00
        master.controlword = 0x80
        wait_for(lambda: master.statusword & 0x4F == 0x40, 5, "switch on disabled after the reset")
        assert master.sdo[0x603F].raw == 0
        assert master.sdo[0x1001].raw == 0
    finally:
        if heartbeat is not None:
            heartbeat.stop()
    stats = sim.drive.stats()
    assert stats["sent"]["emcy"] >= 2  # the error and its reset
    assert stats["rejected"].get("pdo_not_operational", 0) >= 1


def test_nmt_stopped_silences_sdo_and_pdos(commissioned_setup):
    sim, network, master = commissioned_setup
    sim.start()
    master.nmt.wait_for_heartbeat(timeout=5)
    master.nmt.state = "OPERATIONAL"
    master.tpdo.read()
    master.tpdo[1].wait_for_reception(timeout=2)
    master.nmt.state = "STOPPED"
    master.nmt.wait_for_heartbeat(timeout=2)
    assert master.nmt.state == "STOPPED"
    master.sdo.RESPONSE_TIMEOUT = 0.3
    master.sdo.MAX_RETRIES = 1  # one try (canopen counts the first)
    with pytest.raises(canopen.SdoCommunicationError):
        master.sdo[0x1000].raw  # noqa: B018 (an SDO upload)
    master.tpdo[1].wait_for_reception(timeout=0.1)  # drain one in flight
    assert master.tpdo[1].wait_for_reception(timeout=0.2) is None
    # Reset communication boots again: boot-up, pre-operational, SDO served.
    bootups = []
    network.subscribe(0x700 + NODE_ID, lambda cob, data, ts: bootups.append(bytes(data)))
    master.nmt.state = "RESET COMMUNICATION"
    wait_for(lambda: bytes([0]) in bootups, 5, "the boot-up message")
    master.nmt.wait_for_heartbeat(timeout=2)
    assert master.nmt.state == "PRE-OPERATIONAL"
    assert master.sdo[0x1000].raw == 0x00010192


def test_rpdo_loss_while_operation_enabled_is_a_fault(commissioned_setup):
    sim, _, master = commissioned_setup
    sim.start()
    master.nmt.wait_for_heartbeat(timeout=5)
    master.sdo[0x1400][5].raw = 100  # RPDO deadline: 100 ms
    master.setup_402_state_machine()
    master.nmt.state = "OPERATIONAL"
    master.tpdo[1].wait_for_reception(timeout=2)
    master.state = "OPERATION ENABLED"
    # The master sends nothing more: the deadline passes.
    emcy = master.emcy.wait(0x8250, timeout=3)
    assert emcy is not None
    wait_for(lambda: master.statusword & 0x4F == 0x08, 5, "the fault state")
    assert master.sdo[0x603F].raw == 0x8250


def test_node_id_is_checked(rig_a_160, virtual_pair):
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(rig_a_160), record=False)
    with pytest.raises(ValueError, match="node id must be 1-127, got 128"):
        Cia402Drive(env, plant, virtual_pair[0], 128)


def test_in_real_time_a_29_bit_or_short_rpdo_is_rejected_and_counted(commissioned_setup):
    """canopen's own listener would hand the drive a 29-bit frame on 0x205; the drive's reads none."""
    sim, network, master = commissioned_setup
    sim.start()
    master.nmt.wait_for_heartbeat(timeout=5)
    master.nmt.state = "OPERATIONAL"
    master.tpdo.read()
    master.tpdo[1].wait_for_reception(timeout=2)
    bus = network.bus
    bus.send(can.Message(arbitration_id=0x200 + NODE_ID, data=[0x06, 0, 0, 0], is_extended_id=True))
    bus.send(can.Message(arbitration_id=0x200 + NODE_ID, data=[0x06, 0, 0], is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x600 + NODE_ID, data=[0x40, 0x00], is_extended_id=False))
    rejected = lambda: sim.drive.stats()["rejected"]  # noqa: E731
    wait_for(
        lambda: rejected().get("wrong_length", 0) == 2 and rejected().get("wrong_format") == 1, 5, "rejects"
    )
    assert master.sdo[0x6040].raw == 0  # no controlword of the three acted
    assert master.sdo[0x6041].raw & 0x4F == 0x40  # switch on disabled
    assert "rpdo1" not in sim.drive.stats()["accepted"]
