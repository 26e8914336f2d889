"""The pulse controller as CANopen master of the simulated CiA 402 drive, in simulated time.

Both nodes run on the two ends of a simulated-time bus (:class:`Cia402Loop` inside a
:class:`Simulation`, or built by hand where a test needs to reach into one of them). The oracles:
the in-process run of the same scenario, the ramps of ``[drive]`` (the velocity a linear ramp has at
each TPDO1's time), the timeouts of ``[can]`` and the codes of CiA 301 (EMCY 0x8130, abort codes).
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
import simpy

from plant_model.plant import HopperPlant
from pulsectl.canbus.canopen.drive import TICK_S, Cia402Drive
from pulsectl.canbus.canopen.loop import Cia402Loop
from pulsectl.canbus.canopen.master import RPDO_CYCLE_S, SdoAccess, make_master, state_of
from pulsectl.canbus.simbus import SimulatedBus, simulated_bus_pair
from pulsectl.cli import main
from pulsectl.control.modes import MODES
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config
from pulsectl.scenario.load import apply_overrides, parse_scenario
from pulsectl.simulation.run import Simulation, simulate

ROOT = Path(__file__).resolve().parents[2]
NODE_ID = 5
MASTER_ID = 1
RPM = 1500  # 25 Hz × 60


def with_schedule(scenario, t_op_s, t_idle_s, ramp_s=0.0, **can):
    drive = dataclasses.replace(scenario.drive, ramp_up_s=ramp_s, ramp_down_s=ramp_s)
    control = dataclasses.replace(scenario.control, mode="schedule", t_op_s=t_op_s, t_idle_s=t_idle_s)
    return dataclasses.replace(
        scenario, drive=drive, control=control, can=dataclasses.replace(scenario.can, **can)
    )


def cia402_run(scenario, until_s):
    frames: list[can.Message] = []
    with simulated_bus_pair() as buses:
        loop = Cia402Loop(buses, drive_node_id=NODE_ID, on_frame=frames.append)
        sim = Simulation(scenario, until_s=until_s, loop=loop)
        result = sim.run()
    return sim, result, frames


def of(frames, cob_id):
    return [m for m in frames if m.arbitration_id == cob_id]


class Bench:
    """The drive and the master by hand on a simulated-time bus, each reachable by the test."""

    def __init__(self, scenario, buses, *, master_at_s=0.0):
        self.env = simpy.Environment()
        self.scenario = scenario
        self.plant = HopperPlant(self.env, plant_config(scenario), record=False)
        self.frames: list[can.Message] = []
        self.drive = Cia402Drive(
            self.env, self.plant, buses[0], NODE_ID, on_frame=self.frames.append, realtime=False
        )
        self.drive.start()
        self.controller = make_controller(scenario, design_scenario(scenario))
        self.master = None
        self._buses = buses
        if master_at_s == 0.0:
            self._make_master()
        else:
            self.env.process(self._later(master_at_s))

    def _make_master(self):
        self.master = make_master(self.scenario, NODE_ID)(
            self.env, self.controller, self._buses[1], realtime=False, on_frame=self.frames.append
        )

    def _later(self, t):
        yield self.env.timeout(t)
        self._make_master()

    def at(self, t, action):
        def proc():
            yield self.env.timeout(t)
            action()

        self.env.process(proc())

    def run(self, until_s):
        self.env.run(until=until_s)
        return self


def drop_sent(network, cob_id, from_s, env):
    """From ``from_s`` on, ``network`` no longer sends frames of ``cob_id`` (a silenced producer)."""
    send = network.send_message

    def filtered(can_id, data, remote=False):
        if can_id == cob_id and env.now >= from_s:
            return
        send(can_id, data, remote)

    network.send_message = filtered


# -- the same run as in-process ---------------------------------------------------------------------


@pytest.mark.slow
def test_the_cia402_loop_gives_the_in_process_run_within_the_drive_tick(rig_a_160):
    """Every drive edge of the CANopen run lies within one drive tick after the in-process one.

    The master decides at the controller's own deadlines and sends RPDO1 at once; the drive takes
    it at its next tick (every ``TICK_S``): each edge is late by (0, TICK_S]. The first one also
    waits for the boot (SDO configuration, NMT start, the power state machine walked), whose end is
    the master's ``start_sequence_s``. A plant that replays the CANopen run's edges in-process gives
    its mass and Ψ to 1e-9, and Ψ's peak moves by no more than the flow of a late edge:
    ṁ_gap · TICK_S / (ρ_b · V) per cycle, plus the boot's share of the first operation.
    """
    until = 400.0
    ref = simulate(rig_a_160, until_s=until)
    _sim, run, frames = cia402_run(rig_a_160, until)
    edges_ref = [(e["t_s"], e["run"]) for e in ref.events if e["event"] == "command"]
    edges = [(e["t_s"], e["run"], e["frequency_hz"]) for e in run.events if e["event"] == "command"]
    assert [r for _, r in edges_ref] == [r for _, r, _ in edges]
    late = np.array([t for t, _, _ in edges]) - np.array([t for t, _ in edges_ref])
    boot = run.summary["can"]["controller"]["start_sequence_s"]
    assert 0.0 < boot < 1.0
    assert late[1:].min() > 0.0 and late[1:].max() <= TICK_S + 1e-9
    assert boot <= late[0] <= boot + TICK_S + 1e-9
    assert all(f == rig_a_160.drive.frequency_hz for _, _, f in edges)
    # The same model: a plant replaying the edges in-process.
    env = simpy.Environment()
    twin = HopperPlant(env, plant_config(rig_a_160))

    def driver():
        for t, run_flag, f in edges:
            yield env.timeout(max(t - env.now, 0.0))
            twin.command(run_flag, f)

    env.process(driver())
    env.run(until=until)
    twin.sample()
    assert twin.discharged_kg == pytest.approx(run.summary["discharged_kg"], rel=1e-9)
    assert twin.max_psi == pytest.approx(run.summary["max_psi"], rel=1e-9)
    d = ref.design
    rho_v = d.hopper_volume_m3 * rig_a_160.powder.bulk_density_kg_m3
    per_cycle = d.gap.mass_flow_kg_s * TICK_S / rho_v
    first = d.gap.mass_flow_kg_s * boot / rho_v
    assert abs(run.summary["max_psi"] - ref.summary["max_psi"]) <= ref.summary["cycles"] * per_cycle + first
    assert run.summary["cycles"] == ref.summary["cycles"]
    stats = run.summary["can"]
    assert stats["plant"]["rejected"] == {} and stats["controller"]["rejected"] == {}
    assert stats["controller"]["stop_reason_name"] == "none"
    # RPDO1 on its cycle (at once on a change besides), the master's heartbeat on the same cycle.
    rpdo = of(frames, 0x200 + NODE_ID)
    assert until / RPDO_CYCLE_S - 2 <= len(rpdo) <= until / RPDO_CYCLE_S + len(edges) + 20
    assert abs(len(of(frames, 0x700 + MASTER_ID)) - until / RPDO_CYCLE_S) <= 2


@pytest.mark.parametrize("mode", list(MODES))
def test_every_control_mode_runs_the_in_process_cycles_over_cia402(rig_a_160, mode):
    """Any ``[control] mode`` through the master: the in-process run's decisions, cycle for cycle.

    The level and continuous modes decide on Ψ, the adaptive mode on a level switch and the load
    cells, all of which the master reads from TPDO2 (every 100 ms),
    so their edges may come later than in-process; the decisions, their order and the cycles are
    the same, and no stop reason is raised.
    """
    overrides = {"control.mode": mode}
    if mode == "adaptive":  # it times its pulses on a level switch (and reads no level probe)
        overrides |= {"sensors.level_switches": [0.4], "sensors.level_probe": False}
    scenario = parse_scenario(apply_overrides(rig_a_160.raw, overrides), source="variant")
    until = 120.0
    ref = simulate(scenario, until_s=until)
    _sim, run, _frames = cia402_run(scenario, until)
    edges_ref = [(e["t_s"], e["run"]) for e in ref.events if e["event"] == "command"]
    edges = [(e["t_s"], e["run"]) for e in run.events if e["event"] == "command"]
    assert edges_ref and [r for _, r in edges] == [r for _, r in edges_ref]
    assert all(t >= t_ref for (t, _), (t_ref, _) in zip(edges, edges_ref, strict=True))
    assert run.summary["cycles"] == ref.summary["cycles"]
    assert run.summary["can"]["controller"]["stop_reason_name"] == "none"
    assert run.summary["discharged_kg"] > 0.0


def test_the_simulate_command_runs_the_cia402_pair(capsys, tmp_path, monkeypatch):
    log = tmp_path / "cia402.blf"
    argv = ["simulate", "scenarios/rig_a_gap160.toml", "--bus", "virtual", "--profile", "cia402"]
    monkeypatch.chdir(ROOT)
    assert main([*argv, "--until", "30 s", "--json", "--no-progress", "--can-log", str(log)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["can"]["profile"] == "cia402" and summary["cycles"] == 1
    assert summary["can"]["controller"]["drive_power_state"] == "operation enabled"
    frames = list(can.LogReader(str(log)))
    assert of(frames, 0x000) and of(frames, 0x185) and of(frames, 0x205)
    for args in (
        [*argv, "--fault", "DriveCommand:drop"],  # DBC faults: not on the CANopen profile
        ["simulate", "scenarios/rig_a_gap160.toml", "--profile", "cia402"],  # in-process: no bus
    ):
        assert main(args) == 2
        assert "--profile" in capsys.readouterr().err


# -- the commissioning and a full cycle ---------------------------------------------------------------


def test_a_full_operation_idle_cycle_reaches_and_leaves_the_target_within_the_ramps(rig_a_160):
    """6 s on, 6 s off with 2 s ramps: TPDO1 shows the linear ramp of [drive], up and down.

    The drive publishes its plant's frequency at each tick, rounded to whole rpm: at a TPDO1's time t
    after a run edge at t0 the velocity is RPM·(t − t0)/ramp to ±0.5 rpm until it reaches RPM, and
    the same down from the idle edge. Bit 10 (target reached) is set exactly where it stands still.
    """
    ramp = 2.0
    scenario = with_schedule(rig_a_160, 6.0, 6.0, ramp)
    _sim, run, frames = cia402_run(scenario, 13.0)
    edges = [(e["t_s"], e["run"]) for e in run.events if e["event"] == "command"]
    assert [r for _, r in edges] == [True, False, True]
    (t_on, _), (t_off, _), (t_again, _) = edges
    status = [(m.timestamp, *struct.unpack_from("<Hhh", m.data)) for m in of(frames, 0x180 + NODE_ID)]
    checked = 0
    for t, sw, actual, demand in status:
        assert actual == demand
        if t_on <= t < t_off:
            want = min(RPM * (t - t_on) / ramp, RPM)
        elif t_off <= t < t_again:
            want = max(RPM - RPM * (t - t_off) / ramp, 0.0)
        else:
            continue
        assert abs(actual - want) <= 0.5 + 1e-6, (t, actual, want)
        ramping = 0.0 < want < RPM
        assert bool(sw & 0x0400) == (not ramping), (t, hex(sw))
        assert state_of(sw) == "OPERATION ENABLED"
        checked += 1
    assert checked >= 0.8 * (t_again - t_on) / 0.02
    # It reached the target (held RPM for the rest of the operation) and stopped (0 through the idle).
    held = [a for t, _, a, _ in status if t_on + ramp + TICK_S <= t < t_off]
    stood = [a for t, _, a, _ in status if t_off + ramp + TICK_S <= t < t_again]
    assert held and set(held) == {RPM} and stood and set(stood) == {0}
    # The ramps came from the master's SDO writes: 1500 rpm in 2 s, written as 750 rpm per 1 s.
    writes = [m.data for m in of(frames, 0x600 + NODE_ID) if m.data[0] & 0xE0 == 0x20]
    written = {struct.unpack_from("<HB", d, 1): d[4:] for d in writes}
    assert struct.unpack("<I", written[(0x6048, 1)])[0] == RPM / ramp
    assert struct.unpack("<H", written[(0x6048, 2)][:2])[0] == 1
    assert struct.unpack("<b", written[(0x6060, 0)][:1])[0] == 2
    assert struct.unpack("<I", written[(0x1016, 1)])[0] == (MASTER_ID << 16) | round(
        1000 * scenario.can.command_timeout_s
    )


def test_a_drive_already_operational_with_a_latched_fault_is_brought_to_operation(rig_a_160):
    """The master comes up after the drive: NMT pre-operational, SDO, start, fault reset (15), enable."""
    scenario = with_schedule(rig_a_160, 5.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses, master_at_s=1.0)
        drive = bench.drive
        drive.network.notify(0x000, bytearray([0x01, NODE_ID]), 0.0)  # started by someone else
        drive._communication_lost(0x8130)  # and latched a fault
        bench.run(0.5)
        assert state_of(drive._get(0x6041)) == "FAULT" and drive.nmt_state == "OPERATIONAL"
        bench.run(4.0)
    master = bench.master
    nmt = [bytes(m.data) for m in of(bench.frames, 0x000)]
    assert nmt == [bytes([0x80, NODE_ID]), bytes([0x01, NODE_ID])]
    controlwords = [struct.unpack_from("<H", m.data)[0] for m in of(bench.frames, 0x200 + NODE_ID)]
    first_edge = next(i for i, cw in enumerate(controlwords) if cw & 0x80)
    assert controlwords[first_edge - 1] == 0x00  # a rising edge of bit 7
    assert master.stats()["drive_power_state"] == "operation enabled"
    assert drive._get(0x603F) == 0 and bench.plant.frequency_hz == 25.0
    assert master.stats()["stop_reason_name"] == "none" and bench.controller.phase == "operation"


# -- stopping: heartbeats, EMCY, fault, refused SDO, silence ---------------------------------------


def test_a_lost_drive_heartbeat_stops_the_master_with_its_reason(rig_a_160):
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        bench.at(5.0, bench.drive.node.nmt.stop_heartbeat)
        bench.run(8.0)
    master, timeout = bench.master, scenario.can.status_timeout_s
    stats = master.stats()
    assert stats["stop_reason_name"] == "drive_silent"
    assert "drive silent" in master.reason and "heartbeat" in master.reason
    stop = [t for t, r in master.decisions if not r]
    # The last heartbeat went out at most one producer period (timeout / 2) before 5 s, or at 5 s; the
    # master takes it in at its next tick (one RPDO cycle at most) and sees the silence at a tick.
    assert stop and 5.0 - timeout / 2 + timeout < stop[0] <= 5.0 + timeout + 2 * RPDO_CYCLE_S + 1e-9
    # It commands "shutdown": the drive leaves operation enabled (transition 8) and stops.
    assert state_of(bench.drive._get(0x6041)) == "READY TO SWITCH ON"
    assert bench.plant.frequency_hz == 0.0


def test_a_drive_that_loses_the_masters_heartbeat_faults_and_the_master_stops_on_the_emcy(rig_a_160):
    """0x6007 = 1 (the master sets it): fault, 0x603F = 0x8130, an EMCY; the master stops on it, for good."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        drop_sent(bench.master.network, 0x700 + MASTER_ID, 5.0, bench.env)
        bench.run(9.0)
    master, drive = bench.master, bench.drive
    consumer_s = scenario.can.command_timeout_s
    assert [c for _, c in drive.fault_log] == [0x8130]
    t_fault = drive.fault_log[0][0]
    # The last heartbeat went out in the RPDO cycle before 5 s; the drive takes it in at its next tick
    # and sees the loss at a tick.
    assert 5.0 - RPDO_CYCLE_S + consumer_s < t_fault <= 5.0 + consumer_s + 2 * TICK_S + 1e-9
    emcy = [struct.unpack_from("<HB", m.data) for m in of(bench.frames, 0x80 + NODE_ID)]
    assert emcy == [(0x8130, 0x11)]
    assert [e["code"] for e in master.stats()["emcy"]] == [0x8130]
    assert master.stats()["stop_reason_name"] == "drive_fault"
    assert "EMCY 0x8130" in master.reason and bench.controller.phase == "stopped"
    # The drive ramped to stop and stays in fault: the master resets nothing by itself.
    assert state_of(drive._get(0x6041)) == "FAULT" and bench.plant.frequency_hz == 0.0
    late = [struct.unpack_from("<H", m.data)[0] for m in of(bench.frames, 0x205) if m.timestamp > t_fault]
    assert late and not any(cw & 0x80 for cw in late)


def third_node(buses):
    """A third end of the simulated-time bus: both nodes receive what it sends (it receives nothing)."""
    end = SimulatedBus()
    end._peers.extend(buses)
    return end


def malformed_rpdo1(env, how):
    """RPDO1 with the master's own command (0x000F, 1500 rpm), one byte short or one byte long."""
    data = struct.pack("<Hh", 0x0F, RPM)
    data = data[:-1] if how == "short" else data + b"\x00"
    return can.Message(arbitration_id=0x200 + NODE_ID, data=data, is_extended_id=False, timestamp=env.now)


def emcy_of(frames):
    """The drive's EMCY frames as canopen's own consumer decodes them."""
    consumer = canopen.emcy.EmcyConsumer()
    for m in of(frames, 0x80 + NODE_ID):
        consumer.on_emcy(m.arbitration_id, m.data, m.timestamp)
    return consumer


@pytest.mark.parametrize(("how", "code"), [("short", 0x8210), ("long", 0x8220)], ids=["short", "long"])
def test_a_malformed_rpdo_from_a_third_node_stops_the_master_on_the_emcy_for_good(rig_a_160, how, code):
    """The drive reports the bad RPDO1 (CiA 301: 0x8210 too short, 0x8220 too long) and runs on; the
    master stops pulsing on that EMCY, its code in the reason, commands "shutdown" and never enables
    the drive again, though the drive resets the error at the master's next valid RPDO1."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        third = third_node(buses)
        bench.at(5.0, lambda: third.send(malformed_rpdo1(bench.env, how)))
        bench.run(9.0)
    master, drive = bench.master, bench.drive
    emcy = emcy_of(bench.frames)
    assert [e.code for e in emcy.log] == [code, 0x0000]
    t_emcy = emcy.log[0].timestamp
    assert 5.0 <= t_emcy <= 5.0 + TICK_S + 1e-9  # at the drive's next tick
    assert drive.stats()["rejected"] == {"wrong_length": 1} and drive._get(0x1003, 1) == code
    assert drive.fault_log == []  # the drive itself did not fault
    assert [e["code"] for e in master.stats()["emcy"]] == [code, 0x0000]
    assert master.stats()["stop_reason_name"] == "drive_fault"
    assert f"EMCY 0x{code:04X} from drive node {NODE_ID}" in master.reason
    assert bench.controller.phase == "stopped"
    stop = [t for t, r in master.decisions if not r]
    # The master takes the EMCY in at its next tick, one RPDO cycle at most later.
    assert stop and t_emcy < stop[0] <= t_emcy + RPDO_CYCLE_S + 1e-9
    # From the stop on: "shutdown" only, never "enable operation" nor a fault reset, for 4 s.
    late = [struct.unpack_from("<H", m.data)[0] for m in of(bench.frames, 0x205) if m.timestamp >= stop[0]]
    assert len(late) >= 4.0 / RPDO_CYCLE_S - 1 and set(late) == {0x06}
    # The master's RPDO1 stays its own: 4 bytes, whatever another node sent on its COB-ID.
    assert {len(m.data) for m in of(bench.frames, 0x205)} == {4}
    assert state_of(drive._get(0x6041)) == "READY TO SWITCH ON" and drive._get(0x603F) == 0
    assert not bench.plant.run_requested and bench.plant.frequency_hz == 0.0


def test_the_master_stops_on_an_emcy_whose_reset_comes_in_the_same_poll(rig_a_160):
    """A bad RPDO1, then a valid one, reach the drive in one tick: EMCY 0x8210 and its error reset go
    out together and reach the master in one poll, after which canopen's consumer holds no active
    error. The master stops all the same: whether it stops must not hang on the phase of frames."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        third = third_node(buses)

        def bad_then_good():
            third.send(malformed_rpdo1(bench.env, "short"))
            good = struct.pack("<Hh", 0x0F, RPM)
            third.send(can.Message(arbitration_id=0x205, data=good, is_extended_id=False, timestamp=5.0))

        bench.at(5.0, bad_then_good)
        bench.run(6.0)
    master = bench.master
    emcy = emcy_of(bench.frames)
    assert [e.code for e in emcy.log] == [0x8210, 0x0000] and emcy.active == []
    assert emcy.log[0].timestamp == emcy.log[1].timestamp  # sent in one tick of the drive
    assert master.drive.emcy.active == []  # the master's own consumer: the reset came with it
    assert master.stats()["stop_reason_name"] == "drive_fault"
    assert "EMCY 0x8210" in master.reason and bench.controller.phase == "stopped"
    assert not bench.plant.run_requested


def test_after_an_emcy_stop_only_a_new_boot_runs_the_drive_again(rig_a_160):
    """The stopped master stays stopped; the drive runs again only by the deliberate sequence of a
    master started anew (the controller run again): NMT pre-operational, SDO, NMT start, the power
    state machine walked to operation enabled."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        third = third_node(buses)
        bench.at(2.0, lambda: third.send(malformed_rpdo1(bench.env, "long")))
        bench.run(4.0)
        assert "EMCY 0x8220" in bench.master.reason and not bench.plant.run_requested
        bench.master.network.send_message = lambda *a, **k: None  # the stopped controller exits
        bench.run(5.0)
        assert not bench.plant.run_requested  # nothing restarts it by itself
        # The controller started again: a new master, on its own end of the bus.
        end = SimulatedBus()
        end._peers.append(buses[0])
        buses[0]._peers.append(end)
        frames: list[can.Message] = []
        controller = make_controller(scenario, design_scenario(scenario))
        master = make_master(scenario, NODE_ID)(
            bench.env, controller, end, realtime=False, on_frame=frames.append
        )
        bench.run(8.0)
        end.shutdown()
    assert [bytes(m.data) for m in of(frames, 0x000)] == [bytes([0x80, NODE_ID]), bytes([0x01, NODE_ID])]
    walk = [struct.unpack_from("<H", m.data)[0] for m in of(frames, 0x205)]
    first_enable = walk.index(0x0F)
    assert walk[first_enable - 1] == 0x07 and 0x06 in walk[:first_enable]
    assert master.stats()["stop_reason_name"] == "none" and controller.phase == "operation"
    assert master.stats()["drive_power_state"] == "operation enabled"
    assert bench.plant.run_requested and bench.plant.frequency_hz == scenario.drive.frequency_hz


def test_the_statusword_fault_alone_stops_the_master(rig_a_160):
    """Where the EMCY is lost, the statusword's fault bit (TPDO1) still stops pulsing."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        drop_sent(bench.drive.network, 0x80 + NODE_ID, 0.0, bench.env)
        drop_sent(bench.master.network, 0x700 + MASTER_ID, 5.0, bench.env)
        bench.run(8.0)
    master = bench.master
    assert master.stats()["emcy"] == [] and master.stats()["stop_reason_name"] == "drive_fault"
    assert "statusword: fault" in master.reason
    stop = [t for t, r in master.decisions if not r]
    assert stop and stop[0] <= bench.drive.fault_log[0][0] + 2 * RPDO_CYCLE_S + TICK_S


def test_a_refused_sdo_stops_the_boot_and_the_drive_never_runs(rig_a_160):
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        bench.master._sdo_queue.insert(2, SdoAccess(0x6060, 0, 3))  # profile velocity: not supported
        bench.run(3.0)
    master = bench.master
    assert "refused the SDO write 0x6060:00 = 3" in master.reason and "0x06090030" in master.reason
    assert master.stats()["stop_reason_name"] == "drive_fault"
    assert of(bench.frames, 0x000) == [] and of(bench.frames, 0x205) == []  # no NMT start, no RPDO
    assert bench.plant.discharged_kg == 0.0 and bench.drive.nmt_state == "PRE-OPERATIONAL"


def test_without_a_drive_the_master_stops_after_the_startup_timeout(rig_a_160):
    scenario = with_schedule(rig_a_160, 30.0, 5.0, startup_timeout_s=1.0)
    env = simpy.Environment()
    with simulated_bus_pair() as buses:
        controller = make_controller(scenario, design_scenario(scenario))
        master = make_master(scenario, NODE_ID)(env, controller, buses[1], realtime=False)
        env.run(until=2.0)
    assert master.stats()["stop_reason_name"] == "drive_silent" and "since start" in master.reason
    stop = [t for t, r in master.decisions if not r]
    assert stop and 1.0 < stop[0] <= 1.0 + RPDO_CYCLE_S
    assert master.stats()["boot"] == "waiting for the drive"


def test_the_drive_nmt_state_is_what_its_heartbeat_says_not_what_the_master_commanded(rig_a_160):
    """A drive deaf to NMT stays pre-operational after "start": the master reports that, and stops."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        drive = bench.drive
        drive.network.unsubscribe(0, drive._on_nmt)
        drive.network.unsubscribe(0, drive.node.nmt.on_command)
        master = bench.master
        send, after_start = master.drive.nmt.send_command, []

        def send_and_look(command):
            send(command)
            after_start.append(master.drive_nmt_state)  # before any heartbeat could answer

        master.drive.nmt.send_command = send_and_look
        bench.run(2.0)
    stats = master.stats()
    assert stats["sent"]["nmt"] == 1  # the start was sent...
    assert after_start == ["PRE-OPERATIONAL"]  # ...and the state stays the drive's last word
    assert stats["drive_nmt_state"] == "PRE-OPERATIONAL"
    assert stats["stop_reason_name"] == "drive_silent"  # no TPDO1 from a node not operational
    assert bench.plant.frequency_hz == 0.0


def test_a_drive_stopped_by_another_node_stops_the_master_with_its_reason(rig_a_160):
    """NMT "stop remote node" from elsewhere while running: the drive's heartbeat says stopped."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        bench.at(1.0, lambda: bench.drive.network.notify(0x000, bytearray([0x02, NODE_ID]), 1.0))
        bench.run(1.5)
    master = bench.master
    assert master.stats()["drive_nmt_state"] == "STOPPED"
    assert "left NMT operational (stopped)" in master.reason
    assert master.stats()["stop_reason_name"] == "drive_fault"


def test_the_master_takes_its_own_node_id_and_the_drive_watches_that_heartbeat(rig_a_160):
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    env = simpy.Environment()
    frames: list[can.Message] = []
    with simulated_bus_pair() as buses:
        plant = HopperPlant(env, plant_config(scenario), record=False)
        drive = Cia402Drive(env, plant, buses[0], NODE_ID, on_frame=frames.append, realtime=False)
        drive.start()
        controller = make_controller(scenario, design_scenario(scenario))
        master = make_master(scenario, NODE_ID, master_node_id=0x20)(
            env, controller, buses[1], realtime=False, on_frame=frames.append
        )
        env.run(until=1.0)
        assert (
            master.stats()["node_id"] == 0x20 and master.stats()["drive_power_state"] == "operation enabled"
        )
        assert plant.frequency_hz > 0.0
        assert of(frames, 0x720) and not of(frames, 0x700 + MASTER_ID)
        assert drive._get(0x1016, 1) >> 16 == 0x20  # the consumer heartbeat the master configured
        drop_sent(master.network, 0x720, 1.0, env)  # its heartbeat alone falls silent
        env.run(until=1.5)
    assert [code for _, code in drive.fault_log] == [0x8130]
    assert "EMCY 0x8130" in master.reason


def test_frames_that_are_not_what_the_eds_says_are_rejected_and_counted(rig_a_160):
    """A TPDO1 a byte short, a 29-bit frame on the heartbeat's id, a 2-byte heartbeat: none is taken."""
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        bench.run(2.0)
        master = bench.master
        before = master.status
        bad = [
            can.Message(arbitration_id=0x185, data=bytes([0x08, 0x00, 0, 0, 0]), is_extended_id=False),
            can.Message(arbitration_id=0x705, data=bytes([0x05]), is_extended_id=True),
            can.Message(arbitration_id=0x705, data=bytes([0x05, 0x00]), is_extended_id=False),
        ]
        bench.drive.network.send_message = lambda *a, **k: None  # the drive falls silent
        for msg in bad * 20:
            bench.at(0.0, lambda m=msg: buses[0].send(m))
        bench.run(3.0)
    rejected = master.stats()["rejected"]
    assert rejected == {"wrong_length": 40, "wrong_format": 20}
    assert master.status == before  # the short TPDO1 with a fault statusword was not read
    assert master.stats()["stop_reason_name"] == "drive_silent"  # bad frames do not keep it alive
    assert math.isfinite(master.stats()["start_sequence_s"])


# -- the power state machine over the wire ----------------------------------------------------------

#: (transition of CiA 402, controlword sent in RPDO1, state TPDO1 then shows), walked in one run.
WALK = [
    (2, 0x06, "READY TO SWITCH ON"),
    (7, 0x02, "SWITCH ON DISABLED"),  # quick stop
    (2, 0x06, "READY TO SWITCH ON"),
    (7, 0x00, "SWITCH ON DISABLED"),  # disable voltage
    (2, 0x06, "READY TO SWITCH ON"),
    (3, 0x07, "SWITCHED ON"),
    (6, 0x06, "READY TO SWITCH ON"),
    (3, 0x07, "SWITCHED ON"),
    (10, 0x00, "SWITCH ON DISABLED"),
    (2, 0x06, "READY TO SWITCH ON"),
    (3, 0x07, "SWITCHED ON"),
    (10, 0x02, "SWITCH ON DISABLED"),
    (2, 0x06, "READY TO SWITCH ON"),
    (3, 0x07, "SWITCHED ON"),
    (4, 0x0F, "OPERATION ENABLED"),
    (5, 0x07, "SWITCHED ON"),
    (4, 0x0F, "OPERATION ENABLED"),
    (8, 0x06, "READY TO SWITCH ON"),
    ("3+4", 0x0F, "OPERATION ENABLED"),
    (9, 0x00, "SWITCH ON DISABLED"),
    (2, 0x06, "READY TO SWITCH ON"),
    ("3+4", 0x0F, "OPERATION ENABLED"),
    (11, 0x02, "QUICK STOP ACTIVE"),  # 0x605A = 5 (set below): stop and stay
    (16, 0x0F, "OPERATION ENABLED"),
    (11, 0x02, "QUICK STOP ACTIVE"),
    (12, 0x00, "SWITCH ON DISABLED"),
    (2, 0x06, "READY TO SWITCH ON"),
    ("3+4", 0x0F, "OPERATION ENABLED"),
]


def test_every_transition_of_the_power_state_machine_over_rpdo1_and_tpdo1(rig_a_160):
    """The profile's transitions 1-16 as a master sees them: controlwords in RPDO1 frames, the state
    read back from the statusword of TPDO1 with canopen's ``State402`` masks (1 at boot; 13-14 on NMT
    stopped while enabled; 15 on the rising edge of bit 7)."""
    with simulated_bus_pair() as (drive_bus, master_bus):
        env = simpy.Environment()
        plant = HopperPlant(env, plant_config(rig_a_160), record=False)
        drive = Cia402Drive(env, plant, drive_bus, NODE_ID, realtime=False)
        drive.start()
        drive.node.sdo.download(0x605A, 0, struct.pack("<h", 5))

        def step(frame_id, data):
            master_bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            env.run(until=env.now + 0.05)  # two TPDO1 periods: the answer to this command is in
            states = []
            while (msg := master_bus.recv(timeout=0)) is not None:
                if msg.arbitration_id == 0x180 + NODE_ID:
                    states.append(state_of(struct.unpack_from("<H", msg.data)[0]))
            return states[-1] if states else None

        assert step(0x000, bytes([0x01, NODE_ID])) == "SWITCH ON DISABLED"  # 1, then NMT start
        for transition, controlword, want in WALK:
            got = step(0x200 + NODE_ID, struct.pack("<Hh", controlword, 0))
            assert got == want, (transition, hex(controlword), got)
        # 13, 14: NMT stopped while operation is enabled (a reaction of 0x6007); no TPDO while stopped.
        assert step(0x000, bytes([0x02, NODE_ID])) is None
        assert drive.machine.state.name == "FAULT" and drive._get(0x603F) == 0x8100
        assert step(0x000, bytes([0x01, NODE_ID])) == "FAULT"
        assert step(0x200 + NODE_ID, struct.pack("<Hh", 0x0F, 0)) == "FAULT"  # no way out but 15
        assert step(0x200 + NODE_ID, struct.pack("<Hh", 0x00, 0)) == "FAULT"
        assert step(0x200 + NODE_ID, struct.pack("<Hh", 0x80, 0)) == "SWITCH ON DISABLED"  # 15
        drive.close()
    covered = {t for t, _, _ in WALK} | {1, 13, 14, 15}
    assert covered == {*range(1, 17), "3+4"}


# -- level mode: a master that cannot see the level holds the drive ------------------------------------


def test_a_level_mode_master_without_tpdo2_holds_the_drive_and_runs_again_on_fresh_data(rig_a_160):
    """As the DBC controller with stale HopperSensors: TPDO2 (the sensors) lost from 2 s to 3 s; the
    master commands 0 rpm within the sensor timeout (3 TPDO2 periods), says why, and runs again once
    TPDO2 is back (Ψ is still below psi_high: the controller itself would run throughout)."""
    level = parse_scenario(apply_overrides(rig_a_160.raw, {"control.mode": "level"}), source="variant")
    with simulated_bus_pair() as buses:
        bench = Bench(level, buses)
        send = bench.drive.network.send_message

        def lossy(can_id, data, remote=False):
            if can_id == 0x280 + NODE_ID and 2.0 <= bench.env.now < 3.0:
                return
            send(can_id, data, remote)

        bench.drive.network.send_message = lossy
        bench.run(2.45)
        master = bench.master
        assert master.stats()["stop_reason_name"] == "sensors_stale" and master.stats()["sensors_stale"]
        assert "TPDO2" in master.reason and "held stopped" in master.reason
        bench.run(4.0)
    timeout = master.sensor_timeout_s
    assert timeout == pytest.approx(3 * 0.1)
    stale_at = master.stats()["sensors_stale_at_s"]
    # The last TPDO2 before the gap went out at 1.9 s or later: stale at most a timeout after it, plus a tick.
    assert len(stale_at) == 1 and 1.9 + timeout < stale_at[0] <= 2.0 + timeout + RPDO_CYCLE_S + 1e-9
    targets = [(m.timestamp, struct.unpack_from("<Hh", m.data)[1]) for m in of(bench.frames, 0x205)]
    held = [v for t, v in targets if stale_at[0] + RPDO_CYCLE_S <= t < 3.0]
    assert held and set(held) == {0}
    again = [v for t, v in targets if 3.0 + 2 * 0.1 <= t]
    assert again and set(again) == {RPM}
    assert master.stats()["stop_reason_name"] == "none" and bench.controller.phase == "operation"


# -- a third node: NMT, forged EMCY and heartbeat ------------------------------------------------------


def watch_plant(bench, every_s=TICK_S / 2):
    """(t, Ψ, frequency) of the plant every ``every_s`` (twice per drive tick) from the start."""
    samples = []

    def proc():
        while True:
            obs = bench.plant.drive_status()
            samples.append((bench.env.now, bench.plant.psi, obs[1]))
            yield bench.env.timeout(every_s)

    bench.env.process(proc())
    return samples


@pytest.mark.parametrize("command", [0x80, 0x82], ids=["enter-pre-operational", "reset-communication"])
def test_nmt_from_another_node_while_running_stops_the_drive_by_6007(rig_a_160, command):
    """A third node sends NMT "enter pre-operational" or "reset communication" to the running drive.

    The drive no longer processes RPDOs, so the master's "shutdown" cannot reach it: it must stop by
    the reaction of 0x6007 the master configured (1, fault). Bound: the drive takes the NMT frame at
    its next tick and reacts in that tick (≤ TICK_S), then ramps down by the quick-stop deceleration
    where faster than 0x6049 (the scenario's ramps are 0 s: at once). So the motor stands still at
    most TICK_S after the frame, and Ψ, below psi_max then, never exceeds psi_max while vibrating
    (t_op 200 s would fill the hopper to Ψ = 1 if the drive ran on, as it did).
    """
    scenario = with_schedule(rig_a_160, 200.0, 5.0)
    t_nmt = 3.0
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        samples = watch_plant(bench)
        third = third_node(buses)
        bench.at(
            t_nmt, lambda: third.send(can.Message(arbitration_id=0, data=[command, 0], is_extended_id=False))
        )
        bench.run(60.0)
    drive, master, plant = bench.drive, bench.master, bench.plant
    running = [t for t, _, f in samples if t > t_nmt + TICK_S + 1e-9 and f > 0.0]
    assert running == []
    psi_at_nmt = max(p for t, p, _ in samples if t <= t_nmt)
    assert psi_at_nmt < scenario.control.psi_max
    assert plant.time_above_psi_max_vibrating_s == 0.0 and plant.max_psi <= 1.0
    assert [c for _, c in drive.fault_log] == [0x8100] and t_nmt <= drive.fault_log[0][0] <= t_nmt + TICK_S
    assert drive.machine.state.name == "FAULT" and drive.nmt_state == "PRE-OPERATIONAL"
    # The master stops too: on the drive's heartbeat (pre-operational, twice) or its silence (no TPDO1
    # outside operational), whichever it sees first.
    assert master.stats()["stop_reason_name"] in ("drive_fault", "drive_silent")
    assert bench.controller.phase == "stopped"


def forged(cob_id, data):
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


@pytest.mark.parametrize(
    "frame",
    [
        forged(0x80 + NODE_ID, struct.pack("<HB5x", 0x8130, 0x11)),  # EMCY: heartbeat error
        forged(0x80 + NODE_ID, struct.pack("<HB5x", 0x2310, 0x03)),  # EMCY: overcurrent
        forged(0x700 + NODE_ID, bytes([0x04])),  # heartbeat: stopped
        forged(0x700 + NODE_ID, bytes([0x7F])),  # heartbeat: pre-operational
        forged(0x700 + NODE_ID, bytes([0x00])),  # heartbeat: boot-up
    ],
    ids=["emcy-8130", "emcy-2310", "hb-stopped", "hb-pre-operational", "hb-boot-up"],
)
def test_one_forged_emcy_or_heartbeat_does_not_stop_the_master_and_a_real_fault_still_does(rig_a_160, frame):
    """CANopen has no authentication: a third node sends one EMCY or heartbeat with the drive's COB-ID.

    The drive's own next TPDO1 shows no fault or warning (the EMCY is dropped), its next heartbeat says
    operational (the forged state is not taken): the master runs on, the drive keeps its cycle. Then a
    real fault (the master's heartbeat lost by the drive: EMCY 0x8130 and a fault statusword) stops it.
    """
    scenario = with_schedule(rig_a_160, 30.0, 5.0)
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        third = third_node(buses)
        bench.at(2.013, lambda: third.send(frame))  # off every grid: no real frame in the same poll
        bench.run(4.0)
        master = bench.master
        assert master.stats()["stop_reason_name"] == "none", master.reason
        assert bench.controller.phase == "operation" and bench.plant.frequency_hz == 25.0
        drop_sent(master.network, 0x700 + MASTER_ID, 5.0, bench.env)
        bench.run(6.0)
    assert [c for _, c in bench.drive.fault_log] == [0x8130]
    assert master.stats()["stop_reason_name"] == "drive_fault" and "EMCY 0x8130" in master.reason
    assert bench.plant.frequency_hz == 0.0


@pytest.mark.parametrize("status_timeout_s", [0.3, 2.0])
def test_a_forged_heartbeat_between_the_first_two_after_the_boot_does_not_stop_the_master(
    rig_a_160, status_timeout_s
):
    """The drive's heartbeat comes every half status timeout; the last one before the master's NMT
    start says pre-operational, and the master had needed two heartbeats in a row to take the drive's
    operational after the boot, i.e. up to the status timeout, as long as the fault mask after the
    start. One forged "pre-operational" heartbeat between the first two real ones (found over
    python-can-remote: tests/integration/test_faults_as_processes.py) kept the boot's pre-operational
    until the mask ended and stopped the master. Now the state the master commanded (operational)
    is taken from the drive's first heartbeat that says it; a change away from it still needs two.
    """
    scenario = with_schedule(rig_a_160, 30.0, 5.0, status_timeout_s=status_timeout_s)
    hb = 0x700 + NODE_ID

    def first_operational_heartbeat():
        with simulated_bus_pair() as buses:
            bench = Bench(scenario, buses).run(3.0 * status_timeout_s + 2.0)
        booted = bench.master.first_run_s
        return next(m.timestamp for m in bench.frames if m.arbitration_id == hb and m.data[0] == 0x05), booted

    t_hb, t_booted = first_operational_heartbeat()
    assert t_booted is not None and t_booted < t_hb + status_timeout_s / 2.0  # the window exists
    with simulated_bus_pair() as buses:
        bench = Bench(scenario, buses)
        third = third_node(buses)
        bench.at(t_hb + 0.013, lambda: third.send(forged(hb, bytes([0x7F]))))
        bench.run(t_hb + 3.0 * status_timeout_s)
        master = bench.master
        assert master.stats()["stop_reason_name"] == "none", master.reason
        assert master.drive_nmt_state == "OPERATIONAL"
        assert bench.controller.phase == "operation" and bench.plant.frequency_hz == 25.0
