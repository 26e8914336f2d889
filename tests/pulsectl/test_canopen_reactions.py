"""The drive's reactions, stepped by hand: simulated time, an injected clock, no bus thread.

The node is not started (no notifier): the test writes its objects with the local SDO server,
hands it heartbeat frames through ``canopen.Network.notify`` and calls :meth:`Cia402Drive.tick`.
What the drive sends is read back from the other end of the virtual bus.
"""

from __future__ import annotations

import dataclasses
import struct
import time

import can
import pytest
import simpy
import simpy.rt
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError
from numpy.testing import assert_allclose

from plant_model.plant import HopperPlant
from pulsectl.canbus.canopen.drive import RECEIVE_BACKLOG_S, TICK_S, Cia402Drive
from pulsectl.scenario.adapters import plant_config

NODE_ID, MASTER_ID, CONSUMER_MS = 5, 1, 100


class Clock:
    def __init__(self):
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def nmt(drive, command: int) -> None:
    """An NMT frame to the drive, through the network's dispatch as the bus thread would."""
    drive.network.notify(0x000, bytearray([command, NODE_ID]), 0.0)


def state_of(statusword: int) -> str:
    return next(name for name, (mask, value) in State402.SW_MASK.items() if statusword & mask == value)


@pytest.fixture
def bench(rig_a_160, virtual_pair):
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(rig_a_160), record=False)
    clock = Clock()
    drive = Cia402Drive(env, plant, virtual_pair[0], NODE_ID, clock=clock)
    nmt(drive, 0x01)  # start remote node: operational

    def write(index, sub, fmt, value):
        drive.node.sdo.download(index, sub, struct.pack(fmt, value))

    def heartbeat():
        drive.network.notify(0x700 + MASTER_ID, bytearray([0x05]), clock.now_s)

    yield drive, plant, clock, write, heartbeat, virtual_pair[1]
    drive.close()


def sent(bus) -> list:
    frames = []
    while (msg := bus.recv(timeout=0)) is not None:
        frames.append(msg)
    return frames


def enable(drive, write, heartbeat):
    write(0x1016, 1, "<I", (MASTER_ID << 16) | CONSUMER_MS)
    heartbeat()
    for controlword in (0x06, 0x07, 0x0F):
        write(0x6040, 0, "<H", controlword)
        drive.tick()
    write(0x6042, 0, "<h", 1500)
    drive.tick()
    assert state_of(drive._get(0x6041)) == "OPERATION ENABLED"


@pytest.mark.parametrize(
    ("abort_option", "quick_stop_option", "end", "error"),
    [
        (1, 1, "FAULT", 0x8130),  # fault signal
        (2, 1, "SWITCH ON DISABLED", 0x8130),  # disable voltage command
        (3, 1, "SWITCH ON DISABLED", 0x8130),  # quick stop command, then transition 12
        (3, 5, "QUICK STOP ACTIVE", 0x8130),  # quick stop and stay: the master's old 0x0F does not undo it
    ],
)
def test_heartbeat_loss_takes_the_reaction_of_6007(bench, abort_option, quick_stop_option, end, error):
    drive, plant, clock, write, heartbeat, other_end = bench
    write(0x6007, 0, "<h", abort_option)
    write(0x605A, 0, "<h", quick_stop_option)
    enable(drive, write, heartbeat)
    assert plant.frequency_hz == 25.0  # 1500 rpm / 60; the scenario's ramps are 0 s
    sent(other_end)
    clock.now_s += CONSUMER_MS / 1000.0 * 0.9
    drive.tick()
    assert state_of(drive._get(0x6041)) == "OPERATION ENABLED"  # not yet lost
    clock.now_s += CONSUMER_MS / 1000.0 * 0.2
    for _ in range(3):
        drive.tick()
    assert state_of(drive._get(0x6041)) == end
    assert drive._get(0x603F) == error
    emcy = [m for m in sent(other_end) if m.arbitration_id == 0x80 + NODE_ID]
    assert [struct.unpack_from("<H", m.data)[0] for m in emcy] == [error]
    assert plant.frequency_hz == 0.0  # every reaction stops the drive ("none" is not accepted)


def test_a_fault_reset_needs_the_heartbeat_back(bench):
    drive, _plant, clock, write, heartbeat, _ = bench
    enable(drive, write, heartbeat)
    clock.now_s += 1.0
    drive.tick()
    drive.tick()
    assert state_of(drive._get(0x6041)) == "FAULT"
    heartbeat()
    for controlword in (0x00, 0x80):
        write(0x6040, 0, "<H", controlword)
        drive.tick()
    assert state_of(drive._get(0x6041)) == "SWITCH ON DISABLED"
    assert drive._get(0x603F) == 0 and drive._get(0x1001) == 0
    assert drive._get(0x1003, 1) == 0x8130  # the history keeps it until the master clears it
    write(0x1003, 0, "<B", 0)
    assert drive._get(0x1003, 0) == 0


def test_a_fault_reset_is_the_rising_edge_of_bit_7_and_no_held_bit(bench):
    """An edge while the heartbeat is still missing does nothing; bit 7 held high then resets nothing
    either, once the heartbeat is back; a new edge does, even with 0x00 and 0x80 between two ticks."""
    drive, _plant, clock, write, heartbeat, _ = bench
    enable(drive, write, heartbeat)
    clock.now_s += 1.0
    drive.tick()
    drive.tick()
    assert state_of(drive._get(0x6041)) == "FAULT"
    for controlword in (0x00, 0x80):  # the edge, without the heartbeat: the fault is still there
        write(0x6040, 0, "<H", controlword)
        drive.tick()
    assert state_of(drive._get(0x6041)) == "FAULT" and drive._get(0x603F) == 0x8130
    heartbeat()
    for _ in range(3):  # bit 7 held: no edge
        write(0x6040, 0, "<H", 0x80)
        drive.tick()
    assert state_of(drive._get(0x6041)) == "FAULT" and drive._get(0x603F) == 0x8130
    write(0x6040, 0, "<H", 0x00)
    write(0x6040, 0, "<H", 0x80)  # the edge between two ticks is not lost
    drive.tick()
    assert state_of(drive._get(0x6041)) == "SWITCH ON DISABLED" and drive._get(0x603F) == 0


@pytest.mark.parametrize(
    ("nmt_command", "index", "sub", "fmt", "value", "code"),
    [
        (0x01, 0x6060, 0, "<b", 3, 0x06090030),  # profile velocity: not supported
        (0x01, 0x605A, 0, "<h", 9, 0x06090031),  # above the EDS's HighLimit (8)
        (0x01, 0x605A, 0, "<h", -1, 0x06090032),  # below its LowLimit (manufacturer codes: none here)
        (0x01, 0x6007, 0, "<h", 4, 0x06090031),
        (0x01, 0x6007, 0, "<h", -1, 0x06090032),
        (0x01, 0x6007, 0, "<h", 0, 0x06090032),  # no action: the motor would run on without a master
        (0x01, 0x6049, 1, "<I", 1, 0x06090032),  # 1 rpm per s: a stop of 25 min; at least 60 rpm per s
        (0x01, 0x6049, 2, "<H", 65535, 0x06090031),  # per 65535 s: a stop that never ends; 0 or 1 s
        (0x01, 0x604A, 1, "<I", 1, 0x06090032),  # the quick-stop deceleration: at least 600 rpm per s
        (0x01, 0x604A, 2, "<H", 2, 0x06090031),
        (0x01, 0x6046, 2, "<I", 32767, 0x06090031),  # 546 Hz: above the motor's 3600 rpm
        (0x01, 0x6046, 1, "<I", 3601, 0x06090031),
        (0x80, 0x1800, 2, "<B", 1, 0x06090032),  # synchronous TPDO: no SYNC here, event-driven only
        (0x80, 0x1400, 2, "<B", 240, 0x06090032),
        (0x01, 0x6048, 1, "<I", 0, 0x06090032),  # a ramp of 0 rpm per time would never arrive
        (0x01, 0x1003, 0, "<B", 1, 0x06090030),  # only 0 may be written
        (0x80, 0x1600, 0, "<B", 9, 0x06040042),  # more than 8 mapped objects
        (0x80, 0x1A00, 1, "<I", 0x70000010, 0x06040041),  # an object that does not exist
        (0x80, 0x1600, 1, "<I", 0x60400020, 0x06040041),  # the wrong length of the controlword
        (0x01, 0x1800, 5, "<H", 10, 0x08000022),  # communication parameters only outside operational
        (0x01, 0x6041, 0, "<H", 0, 0x06010002),  # read-only
        (0x01, 0x6040, 0, "<I", 0, 0x06070010),  # a 16-bit object written with 32 bits
        (0x01, 0x6046, 3, "<I", 0, 0x06090011),  # no such subindex
        (0x01, 0x1016, 2, "<I", 0, 0x06090011),  # one consumer heartbeat entry only (ARRAY)
        (0x01, 0x7000, 0, "<I", 0, 0x06020000),  # no such object
        (0x01, 0x6048, 3, "<I", 0, 0x06090011),  # no such subindex (RECORD)
    ],
)
def test_bad_sdo_writes_get_the_abort_code_of_cia_301(bench, nmt_command, index, sub, fmt, value, code):
    """nmt_command: 0x80 pre-operational (where a master maps PDOs), 0x01 operational."""
    drive = bench[0]
    nmt(drive, nmt_command)
    with pytest.raises(SdoAbortedError) as info:
        drive.node.set_data(index, sub, struct.pack(fmt, value), check_writable=True)
    assert info.value.code == code


@pytest.mark.parametrize(
    ("index", "sub", "code"),
    [(0x7000, 0, 0x06020000), (0x1016, 2, 0x06090011), (0x6046, 3, 0x06090011), (0x1018, 5, 0x06090011)],
)
def test_bad_sdo_reads_get_the_abort_code_of_cia_301(bench, index, sub, code):
    with pytest.raises(SdoAbortedError) as info:
        bench[0].node.sdo.upload(index, sub)
    assert info.value.code == code


def test_a_max_amount_below_the_min_amount_is_refused(bench):
    drive, _plant, _clock, write, _heartbeat, _ = bench
    write(0x6046, 1, "<I", 600)
    with pytest.raises(SdoAbortedError) as info:
        write(0x6046, 2, "<I", 599)
    assert info.value.code == 0x06090036
    write(0x6046, 2, "<I", 600)  # equal is a fixed speed: accepted
    assert (drive._get(0x6046, 1), drive._get(0x6046, 2)) == (600, 600)


def test_the_option_codes_the_eds_allows_are_those_the_drive_takes(bench):
    """0x605A and 0x6007: every value within the EDS's limits is written and acts; none outside."""
    drive, *_, write, _heartbeat, _ = bench
    od = drive.node.object_dictionary
    assert (od[0x605A].min, od[0x605A].max) == (0, 8)  # CiA 402: 0-4 stop then disable, 5-8 stay
    # CiA 402: 0 none, 1 fault, 2 disable voltage, 3 quick stop; "none" refused (it would run on, unwatched).
    assert (od[0x6007].min, od[0x6007].max) == (1, 3)
    for code in range(od[0x605A].min, od[0x605A].max + 1):
        write(0x605A, 0, "<h", code)
        assert drive.machine.quick_stop_option == code
    for code in range(od[0x6007].min, od[0x6007].max + 1):
        write(0x6007, 0, "<h", code)
        assert drive._get(0x6007) == code


def test_velocity_limits_and_ramps_follow_the_objects(bench):
    drive, plant, _clock, write, heartbeat, _ = bench
    write(0x6046, 2, "<I", 1200)  # max amount 1200 rpm = 20 Hz
    write(0x6048, 1, "<I", 600)  # 600 rpm per 2 s: 5 Hz/s
    write(0x6048, 2, "<H", 2)
    enable(drive, write, heartbeat)
    assert plant.target_hz == 20.0
    assert plant.rate_hz_s == pytest.approx(600 / 60 / 2, rel=1e-12)
    assert drive._get(0x6041) & 0x0800, "bit 11 internal limit active: 1500 rpm held to 1200"
    write(0x6042, 0, "<h", -600)  # reverse: the unbalance turns the other way, same frequency
    drive.tick()
    assert plant.target_hz == 10.0
    assert not drive._get(0x6041) & 0x0800  # within the limits
    write(0x6046, 1, "<I", 900)  # min amount 900 rpm: 600 is raised to it
    drive.tick()
    assert plant.target_hz == 15.0 and drive._get(0x6041) & 0x0800


def test_tpdo2_carries_the_hopper_sensors(rig_a_160, virtual_pair):
    """Mass from the mass balance (what was filled less what left), level and switches, over TPDO2."""
    config = plant_config(rig_a_160)
    sensors = dataclasses.replace(config.sensors, level_switches=(0.01, 0.99))
    config = dataclasses.replace(config, sensors=sensors)
    env = simpy.Environment()
    plant = HopperPlant(env, config, record=False)
    drive = Cia402Drive(env, plant, virtual_pair[0], NODE_ID)
    try:
        nmt(drive, 0x01)
        for controlword in (0x06, 0x0F):
            drive.node.sdo.download(0x6040, 0, struct.pack("<H", controlword))
        drive.node.sdo.download(0x6042, 0, struct.pack("<h", 1500))
        drive.tick()
        env.run(until=10.0)  # ten seconds of vibration fill the volume below the gap part way
        sent(virtual_pair[1])
        drive.tick()  # reads the sensors now: the plant's state is that of t = 10 s from here on
        assert 0.01 < plant.psi < 0.99
        frames = [m for m in sent(virtual_pair[1]) if m.arbitration_id == 0x280 + NODE_ID]
        assert len(frames) == 1
        mass_kg, level, switches = struct.unpack("<fHB", frames[0].data)
        assert_allclose(mass_kg, plant.initial_mass_kg - plant.discharged_kg, rtol=1e-6)  # float32
        assert_allclose(level / 10000, plant.hopper_kg / plant.capacity_kg, atol=0.5e-4)
        assert switches == 0b01  # the low switch covered, the high one not
    finally:
        drive.close()


def test_nmt_stopped_while_enabled_stops_the_drive_without_an_emcy(bench):
    """CiA 402 counts NMT stopped among the events of 0x6007; a stopped node sends no EMCY (CiA 301)."""
    drive, plant, _clock, write, heartbeat, other_end = bench
    enable(drive, write, heartbeat)
    sent(other_end)
    nmt(drive, 0x02)  # stop remote node
    for _ in range(3):
        drive.tick()
    assert state_of(drive._get(0x6041)) == "FAULT" and plant.frequency_hz == 0.0
    assert drive._get(0x603F) == 0x8100
    assert [m for m in sent(other_end) if m.arbitration_id == 0x80 + NODE_ID] == []
    # Started again, a fault reset clears it (and announces the reset with an EMCY 0x0000).
    nmt(drive, 0x01)
    for controlword in (0x00, 0x80):
        write(0x6040, 0, "<H", controlword)
        drive.tick()
    assert state_of(drive._get(0x6041)) == "SWITCH ON DISABLED" and drive._get(0x603F) == 0
    emcy = [m for m in sent(other_end) if m.arbitration_id == 0x80 + NODE_ID]
    assert [struct.unpack_from("<H", m.data)[0] for m in emcy] == [0x0000]


def run_master(drive, clock, heartbeat, *, until_s, rpdo_until_s, hb_until_s, hb_phase_s, rpdo_phase_s):
    """A master at 20 ms (heartbeat and RPDO1 0x000F, 1500 rpm, each with its phase) over a drive at 10 ms.

    Its heartbeat stops at ``hb_until_s``, its RPDOs at ``rpdo_until_s``; the drive's first 0x6007
    reaction is returned as (time, error code), or None.
    """
    step_s, period_s = 0.001, 0.020
    rpdo = bytearray(struct.pack("<Hh", 0x0F, 1500))
    for i in range(round(until_s / step_s)):
        clock.now_s = t = i * step_s
        if t < hb_until_s and round((t - hb_phase_s) / step_s) % round(period_s / step_s) == 0:
            heartbeat()
        if t < rpdo_until_s and round((t - rpdo_phase_s) / step_s) % round(period_s / step_s) == 0:
            drive.network.notify(0x200 + NODE_ID, rpdo, t)
        if i % 10 == 0:
            drive.tick()
            if drive.fault_log:
                return t, drive.fault_log[0][1]
    return None


@pytest.fixture
def watched(bench):
    """The bench drive with a consumer heartbeat and an RPDO deadline of 60 ms each (the master's boot)."""
    drive, _plant, clock, write, heartbeat, _ = bench
    nmt(drive, 0x80)
    write(0x1400, 5, "<H", 60)
    write(0x1016, 1, "<I", (MASTER_ID << 16) | 60)
    nmt(drive, 0x01)
    heartbeat()
    for controlword in (0x06, 0x07, 0x0F):
        write(0x6040, 0, "<H", controlword)
        drive.tick()
    assert state_of(drive._get(0x6041)) == "OPERATION ENABLED"
    return drive, clock, heartbeat


@pytest.mark.parametrize("hb_phase_ms", [0, 3, 7, 10, 13, 19])
@pytest.mark.parametrize("rpdo_phase_ms", [0, 9, 18])
def test_a_master_that_falls_silent_is_a_heartbeat_error_whatever_the_phase(
    watched, hb_phase_ms, rpdo_phase_ms
):
    """Heartbeat and RPDOs stop together: 0x8130 (never 0x8250), within a drive tick of a deadline."""
    drive, clock, heartbeat = watched
    death_s = 1.0
    reaction = run_master(
        drive,
        clock,
        heartbeat,
        until_s=2.0,
        rpdo_until_s=death_s,
        hb_until_s=death_s,
        hb_phase_s=hb_phase_ms / 1000,
        rpdo_phase_s=rpdo_phase_ms / 1000,
    )
    assert reaction is not None
    t_s, code = reaction
    assert code == 0x8130
    assert drive._get(0x603F) == 0x8130 and drive._get(0x1003, 1) == 0x8130
    # The last frame came at most 20 ms before the death; the deadline is 60 ms; the tick 10 ms.
    assert death_s - 0.020 + 0.060 - 1e-9 <= t_s <= death_s + 0.060 + 0.010


@pytest.mark.parametrize("hb_phase_ms", [0, 7, 19])
def test_rpdos_lost_while_the_heartbeat_comes_are_an_rpdo_timeout(watched, hb_phase_ms):
    drive, clock, heartbeat = watched
    reaction = run_master(
        drive,
        clock,
        heartbeat,
        until_s=2.0,
        rpdo_until_s=1.0,
        hb_until_s=2.0,
        hb_phase_s=hb_phase_ms / 1000,
        rpdo_phase_s=0.0,
    )
    assert reaction is not None and reaction[1] == 0x8250
    assert drive._get(0x603F) == 0x8250
    assert 1.0 - 0.020 + 0.060 - 1e-9 <= reaction[0] <= 1.0 + 0.060 + 0.010


def test_the_drive_reports_how_late_its_ticks_came_in_real_time(rig_a_160, virtual_pair, caplog):
    """A SimPy process that blocks 0.2 s holds every tick back: the drive says so (a lower bound only)."""
    env = simpy.rt.RealtimeEnvironment(factor=1.0, strict=False)
    drive = Cia402Drive(
        env, HopperPlant(env, plant_config(rig_a_160), record=False), virtual_pair[0], NODE_ID
    )

    def stall(env):
        yield env.timeout(0.05)
        time.sleep(0.2)  # the interpreter busy elsewhere, as a slow machine is

    try:
        drive.start()
        env.process(stall(env))
        env.sync()
        env.run(until=0.1)
    finally:
        drive.close()
    stats = drive.stats()
    # The tick due at 0.06 s ran at 0.25 s or later: 0.19 s late at least.
    assert stats["max_lateness_s"] >= 0.19 and stats["late_ticks"] >= 1
    assert "cia402-drive is falling behind real time" in caplog.text
    simulated = simpy.Environment()
    plant = HopperPlant(simulated, plant_config(rig_a_160), record=False)
    drive = Cia402Drive(simulated, plant, virtual_pair[0], NODE_ID, realtime=False)
    drive.start()
    simulated.process(stall(simulated))
    simulated.run(until=0.1)
    drive.close()
    assert drive.stats()["max_lateness_s"] is None  # simulated time is never late, however slow


@pytest.mark.parametrize(
    ("cob_id", "data", "extended"),
    [
        (0x205, struct.pack("<H", 0x06) + b"\x00", False),  # RPDO1 a byte short: its controlword too
        (0x205, struct.pack("<Hh", 0x06, 0) + b"\x00", False),  # a byte long
        (0x205, struct.pack("<Hh", 0x06, 0), True),  # right length, 29-bit identifier
        (0x605, bytes([0x40, 0x00, 0x10]), False),  # an SDO request of 3 bytes (would crash canopen)
        (0x000, bytes([0x02, NODE_ID, 0x00]), False),  # NMT stop, 3 bytes
        (0x000, bytes([0x02]), False),  # NMT stop, 1 byte
    ],
    ids=["rpdo-short", "rpdo-long", "rpdo-29-bit", "sdo-3-bytes", "nmt-3-bytes", "nmt-1-byte"],
)
def test_frames_not_as_the_eds_and_cia_301_say_are_rejected_counted_and_never_read(
    rig_a_160, virtual_pair, cob_id, data, extended
):
    """Simulated time, through the drive's own receiving (its tick drains the bus)."""
    env = simpy.Environment()
    drive = Cia402Drive(
        env, HopperPlant(env, plant_config(rig_a_160), record=False), virtual_pair[0], NODE_ID, realtime=False
    )
    master = virtual_pair[1]
    drive.start()
    master.send(can.Message(arbitration_id=0x000, data=[0x01, NODE_ID], is_extended_id=False))
    env.run(until=0.05)
    assert drive.nmt_state == "OPERATIONAL"
    master.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=extended))
    env.run(until=0.1)
    stats = drive.stats()
    assert stats["rejected"] == {"wrong_format" if extended else "wrong_length": 1}
    assert stats["accepted"] == {"nmt": 1}
    assert drive._get(0x6040) == 0 and state_of(drive._get(0x6041)) == "SWITCH ON DISABLED"
    assert drive.nmt_state == "OPERATIONAL"
    drive.close()


@pytest.mark.parametrize(
    ("request_", "code"),
    [
        (bytes([0xE0, 0x00, 0x10, 0x00, 0, 0, 0, 0]), 0x05040001),  # no such command specifier
        (bytes([0x00, 0x00, 0x10, 0x00, 0, 0, 0, 0]), 0x05040001),  # a download segment, no transfer begun
        (bytes([0x60, 0x00, 0x10, 0x00, 0, 0, 0, 0]), 0x05040001),  # an upload segment, no transfer begun
    ],
    ids=["ccs-7", "download-segment", "upload-segment"],
)
def test_an_sdo_request_without_sense_is_aborted_and_the_drive_goes_on(
    rig_a_160, virtual_pair, request_, code
):
    """canopen's SDO server raises on these before any transfer; the drive answers the abort itself."""
    env = simpy.Environment()
    drive = Cia402Drive(
        env, HopperPlant(env, plant_config(rig_a_160), record=False), virtual_pair[0], NODE_ID, realtime=False
    )
    master = virtual_pair[1]
    drive.start()
    master.send(can.Message(arbitration_id=0x600 + NODE_ID, data=request_, is_extended_id=False))
    env.run(until=0.05)
    upload = struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4)
    master.send(can.Message(arbitration_id=0x600 + NODE_ID, data=upload, is_extended_id=False))
    env.run(until=0.1)
    answers = [m.data for m in sent(master) if m.arbitration_id == 0x580 + NODE_ID]
    assert len(answers) == 2
    assert answers[0][0] == 0x80 and struct.unpack_from("<HBL", answers[0], 1) == (0x1000, 0, code)
    assert struct.unpack_from("<HBL", answers[1], 1) == (0x1000, 0, 0x00010192)  # and it still serves
    drive.close()


@pytest.mark.parametrize("nmt_command", [0x80, 0x82], ids=["enter-pre-operational", "reset-communication"])
@pytest.mark.parametrize(
    ("abort_option", "end"),
    [(1, "FAULT"), (2, "SWITCH ON DISABLED"), (3, "SWITCH ON DISABLED")],
    ids=["fault", "disable-voltage", "quick-stop"],
)
def test_leaving_operational_while_enabled_takes_the_reaction_of_6007(bench, nmt_command, abort_option, end):
    """NMT "enter pre-operational" or "reset communication" from any node: no RPDO is processed in
    pre-operational, so the master could no longer stop the drive; CiA 402 lists the event for 0x6007.
    The reaction comes at the next tick, with 0x603F = 0x8100 and an EMCY (pre-operational sends
    EMCY, unlike stopped), and the motor stops (the scenario's ramps are 0 s)."""
    drive, plant, _clock, write, heartbeat, other_end = bench
    write(0x6007, 0, "<h", abort_option)
    enable(drive, write, heartbeat)
    assert plant.frequency_hz == 25.0
    sent(other_end)
    nmt(drive, nmt_command)
    assert drive.nmt_state == "PRE-OPERATIONAL"
    drive.tick()
    assert plant.frequency_hz == 0.0 and not plant.run_requested
    for _ in range(2):
        drive.tick()
    assert state_of(drive._get(0x6041)) == end
    assert drive._get(0x603F) == 0x8100 and drive._get(0x1003, 1) == 0x8100
    emcy = [m for m in sent(other_end) if m.arbitration_id == 0x80 + NODE_ID]
    assert [struct.unpack_from("<H", m.data)[0] for m in emcy] == [0x8100]
    # The master's RPDO "enable operation" is not processed in pre-operational: the drive stays stopped.
    drive.network.notify(0x200 + NODE_ID, bytearray(struct.pack("<Hh", 0x0F, 1500)), 0.0)
    drive.tick()
    assert plant.frequency_hz == 0.0 and drive.rejected == {"pdo_not_operational": 1}


def test_a_drive_enabled_in_pre_operational_by_sdo_does_not_react_to_staying_there(bench):
    """The reaction is to the edge out of operational, not to the state: a drive enabled by SDO in
    pre-operational (a deliberate command) runs, and a second "enter pre-operational" changes nothing."""
    drive, plant, _clock, write, heartbeat, _ = bench
    nmt(drive, 0x80)
    enable(drive, write, heartbeat)
    nmt(drive, 0x80)
    drive.tick()
    assert plant.frequency_hz == 25.0 and drive._get(0x603F) == 0


def test_a_stop_ends_in_bounded_time_whatever_a_node_writes(bench):
    """The SDO writes that switched off every stop are refused, a too-large target is held to the
    motor's maximum speed, and the slowest deceleration 0x6049 accepts still stops in bounded time.

    The bounds are the EDS's: 0x6049 at least 60 rpm per 1 s, so a stop from 1500 rpm takes at most
    25 s; a reaction of 0x6007 ramps by the quick-stop deceleration 0x604A (default 3600 rpm per 1 s,
    at least 600), 1500/3600 s from 1500 rpm.
    """
    drive, plant, clock, write, heartbeat, _ = bench
    for index, sub, fmt, value in [
        (0x6049, 1, "<I", 1),  # 1 rpm ...
        (0x6049, 2, "<H", 65535),  # ... per 65535 s
        (0x604A, 1, "<I", 1),
        (0x6007, 0, "<h", 0),  # no reaction to a lost master
        (0x6046, 2, "<I", 32767),  # 546 Hz
    ]:
        with pytest.raises(SdoAbortedError):
            write(index, sub, fmt, value)
    write(0x6049, 1, "<I", 60)  # the slowest accepted: 60 rpm per 1 s
    write(0x6049, 2, "<H", 1)
    enable(drive, write, heartbeat)
    write(0x6042, 0, "<h", 32767)  # a target of 546 Hz: held to 3600 rpm = 60 Hz
    drive.tick()
    assert plant.target_hz == 60.0 and drive._get(0x6041) & 0x0800
    env = drive.env
    write(0x6042, 0, "<h", 1500)
    drive.tick()
    env.run(until=env.now + 36.0)  # 60 Hz down to 25 Hz at 1 Hz/s
    drive.tick()
    assert plant.target_hz == 25.0 and plant.frequency_hz == 25.0
    # A stop commanded by the master (target 0): the deceleration 0x6049 ramp, 1500 rpm in 25 s.
    write(0x6042, 0, "<h", 0)
    drive.tick()
    t0 = env.now
    env.run(until=t0 + 24.9)
    assert plant.frequency_hz > 0.0
    env.run(until=t0 + 25.0 + 1e-6)
    drive.tick()
    assert plant.frequency_hz == 0.0
    # Running again, then the master lost: the reaction (fault) ramps by 0x604A, 1500 rpm in 1500/3600 s.
    write(0x6042, 0, "<h", 1500)
    env.run(until=env.now + 30.0)
    drive.tick()
    assert plant.frequency_hz == 25.0
    heartbeat()
    clock.now_s += 1.0  # the consumer time, 100 ms, is long past
    drive.tick()
    assert drive.fault_log and drive.fault_log[-1][1] == 0x8130
    t1 = env.now
    quick_s = 1500 / 3600
    env.run(until=t1 + 0.9 * quick_s)
    assert plant.frequency_hz > 0.0
    env.run(until=t1 + quick_s + 1e-6)
    drive.tick()
    assert plant.frequency_hz == 0.0 and state_of(drive._get(0x6041)) == "FAULT"


def flood_run(drive, clock, *, until_s, flood_from_s, flood_until_s, master_dies_s, per_ms, reads_per_ms):
    """The master's heartbeat and RPDO1 every 20 ms and, from ``flood_from_s`` to ``flood_until_s``,
    ``per_ms`` frames a millisecond the drive does not use (SYNC, TIME, NMT to node 0x33), all stamped
    with their arrival; the drive reads at most ``reads_per_ms`` of them a millisecond, in order, as a
    receiving thread slower than the flood does (the rest wait), and ticks every 10 ms.

    Returns (the first reaction (t, code) or None; the time the drive first read a frame that arrived
    more than 60 ms after the master's last heartbeat, or None; the largest lag of a frame read, its
    read time less its arrival; the time that lag first exceeded RECEIVE_BACKLOG_S, or None).
    """
    waiting: list[tuple[float, can.Message]] = []
    unused = [
        can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x100, data=bytes(6), is_extended_id=False),
        can.Message(arbitration_id=0x000, data=bytes([0x01, 0x33]), is_extended_id=False),
    ]
    hb = can.Message(arbitration_id=0x700 + MASTER_ID, data=bytes([0x05]), is_extended_id=False)
    rpdo = can.Message(
        arbitration_id=0x200 + NODE_ID, data=struct.pack("<Hh", 0x0F, 1500), is_extended_id=False
    )
    last_hb_s, proof_s, max_lag_s, overrun_s = -1.0, None, 0.0, None
    for i in range(round(until_s * 1000)):
        clock.now_s = t = i / 1000
        if t < master_dies_s and i % 20 == 0:
            waiting += [(t, hb), (t, rpdo)]
            last_hb_s = t
        if flood_from_s <= t < flood_until_s:
            waiting += [(t, unused[(i + k) % 3]) for k in range(per_ms)]
        batch, waiting = waiting[:reads_per_ms], waiting[reads_per_ms:]
        if batch:
            drive.network.deliver(batch, t)
            newest = batch[-1][0]
            if proof_s is None and t >= master_dies_s and newest - last_hb_s > 0.060:
                proof_s = t
            max_lag_s = max(max_lag_s, t - newest)
            if overrun_s is None and t - newest > RECEIVE_BACKLOG_S:
                overrun_s = t
        if i % 10 == 0:
            drive.tick()
            if drive.fault_log:  # on the test's clock (env.now stands still)
                return (t, drive.fault_log[0][1]), proof_s, max_lag_s, overrun_s
    return None, proof_s, max_lag_s, overrun_s


def test_a_flood_of_unused_frames_read_late_does_not_trip_the_drive(watched):
    """20,000 frames/s for 0.25 s that the drive does not use, read at 5,000/s: its reading falls
    behind by about 0.75 s (4,250 frames left over, at 5 a ms), so the master's heartbeats (60 ms
    consumer time) are read 88 ms apart (22 frames come a ms, 5 are read) and late, but in order and
    stamped on time. They did come: no 0x8130 (the drive before took the time it read a heartbeat for
    the time it came, and tripped), and no 0x8110 either (it lags less than RECEIVE_BACKLOG_S)."""
    drive, clock, _heartbeat = watched
    reaction, _, max_lag_s, _ = flood_run(
        drive,
        clock,
        until_s=4.0,
        flood_from_s=1.0,
        flood_until_s=1.25,
        master_dies_s=99.0,
        per_ms=20,
        reads_per_ms=5,
    )
    assert reaction is None
    assert 0.5 < max_lag_s < RECEIVE_BACKLOG_S
    assert drive.network.received["nmt"] >= 1600 and drive.plant.frequency_hz == 25.0
    assert state_of(drive._get(0x6041)) == "OPERATION ENABLED"


@pytest.mark.parametrize("flood", [True, False], ids=["in-a-flood", "silent-bus"])
def test_a_master_lost_in_a_flood_still_trips_the_drive_once_it_reads_past_the_deadline(watched, flood):
    """The master falls silent at 1.1 s, in the flood or on a silent bus. In the flood, the drive
    trips at the tick after it has read a frame that came more than the consumer time (60 ms) after
    the master's last heartbeat: the detection is late by what the drive had still to read, which
    the overrun check bounds by RECEIVE_BACKLOG_S (here the lag stays below it). On a silent bus it
    reads nothing: it trips at the deadline as before, at the first tick past it."""
    drive, clock, _heartbeat = watched
    reaction, proof_s, max_lag_s, _ = flood_run(
        drive,
        clock,
        until_s=4.0,
        flood_from_s=1.0 if flood else 99.0,
        flood_until_s=1.25,
        master_dies_s=1.1,
        per_ms=20,
        reads_per_ms=5,
    )
    assert reaction is not None and reaction[1] == 0x8130
    t_s = reaction[0]
    last_hb_s = 1.08
    if flood:
        assert proof_s is not None and proof_s <= t_s <= proof_s + TICK_S + 1e-9
        assert t_s > last_hb_s + 0.060 + 0.2  # read late: the backlog, not the deadline, set it
        assert t_s <= last_hb_s + 0.060 + max_lag_s + TICK_S + 1e-9 and max_lag_s < RECEIVE_BACKLOG_S
    else:
        assert last_hb_s + 0.060 - 1e-9 <= t_s <= last_hb_s + 0.060 + TICK_S + 1e-9


def test_a_drive_that_reads_its_frames_too_late_stops_with_can_overrun(watched):
    """A flood it cannot keep up with for long (20,000 frames/s for 1 s, read at 5,000/s): the master's
    commands would reach it more than RECEIVE_BACKLOG_S late, so it acts on none that old and takes
    the reaction of 0x6007 (fault) with 0x8110, CAN overrun, at the tick after its lag passes the
    bound. The master's heartbeats all came: no 0x8130."""
    drive, clock, _heartbeat = watched
    reaction, _, _, overrun_s = flood_run(
        drive,
        clock,
        until_s=5.0,
        flood_from_s=1.0,
        flood_until_s=2.0,
        master_dies_s=99.0,
        per_ms=20,
        reads_per_ms=5,
    )
    assert overrun_s is not None and reaction is not None and reaction[1] == 0x8110
    assert overrun_s <= reaction[0] <= overrun_s + TICK_S + 1e-9
    assert drive._get(0x603F) == 0x8110 and state_of(drive._get(0x6041)) == "FAULT REACTION ACTIVE"
    assert drive.plant.fault == 0x8110 and drive.plant.target_hz == 0.0  # ramping to stop


def test_a_repeated_rpdo_acts_again_after_an_sdo_wrote_its_objects(bench):
    """The drive skips writing an RPDO's data that repeats the last one taken, but only while no object
    was written since: an SDO that set the target to 0 between two equal RPDO1s is undone by the second,
    as a drive that writes every RPDO would."""
    drive, plant, _clock, write, heartbeat, _ = bench
    enable(drive, write, heartbeat)
    rpdo = bytearray(struct.pack("<Hh", 0x0F, 1200))
    drive.network.notify(0x200 + NODE_ID, rpdo, 0.0)
    drive.tick()
    assert plant.target_hz == 20.0
    write(0x6042, 0, "<h", 0)
    drive.tick()
    assert plant.target_hz == 0.0
    drive.network.notify(0x200 + NODE_ID, rpdo, 0.0)
    drive.tick()
    assert plant.target_hz == 20.0 and drive._get(0x6042) == 1200
