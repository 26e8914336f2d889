"""The plant and controller as CAN nodes on ``virtual`` buses, in simulated time.

The closed loop over CAN against the in-process link, the drive's safe state under
every kind of bad command traffic, fuzzing of the plant node, and the BLF log.
"""

from __future__ import annotations

import math

import can
import numpy as np
import pytest
import simpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant_model.plant import HopperPlant
from pulsectl.canbus.codec import REJECTIONS, MessageCodec, dbc_text
from pulsectl.canbus.faults import parse_fault
from pulsectl.canbus.loop import CanLoop
from pulsectl.canbus.nodes import (
    FAULT_COMMAND_COUNTER,
    FAULT_COMMAND_CRC,
    FAULT_COMMAND_INVALID,
    FAULT_COMMAND_TIMEOUT,
    PlantNode,
)
from pulsectl.scenario.adapters import plant_config
from pulsectl.simulation.run import Simulation, simulate

T_CMD = 0.020  # DriveCommand cycle of the DBC
POLL = 0.005  # the plant node's receive tick


def can_run(scenario, buses, until_s, **options):
    sim = Simulation(scenario, until_s=until_s, loop=CanLoop(buses, **options))
    return sim, sim.run()


def replay(scenario, commands, until_s):
    """A bare in-process plant driven by the given (t, run, frequency) edges."""
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(scenario))

    def driver():
        for t, run_flag, f in commands:
            yield env.timeout(max(t - env.now, 0.0))
            plant.command(run_flag, f)

    env.process(driver())
    env.run(until=until_s)
    plant.sample()
    return plant


def test_closed_loop_over_can_matches_the_in_process_run(rig_a_160, virtual_pair):
    """Same run, within what the command cycle and the signal scaling explain.

    Over CAN each drive edge reaches the plant late by the node offset (1 ms) up
    to one receive tick (5 ms) more: every edge of the CAN run lies within
    [0, 6 ms] after the in-process edge; the first one also waits for the drive's
    start sequence (the fault reset of the start-up, then ``DC_RunRequest = 0`` for
    the command timeout plus two command cycles), and goes out on the next command
    cycle after it. Everything else is the same model: a
    plant replaying the CAN run's edges in-process gives the CAN run's state to
    1e-9. The frequency goes over the wire in 0.01 Hz steps (25 Hz is exact) and
    Ψ in 1e-4 steps, which the schedule does not read. How far Ψ's peak moves is
    then the physics of late edges: (ṁ_I − ṁ_II)·6 ms/(ρ_b·V) per cycle at most,
    adding up where an idle ends before the volume is empty (the knife edge).
    """
    until = 400.0
    ref = simulate(rig_a_160, until_s=until)
    _sim, run = can_run(rig_a_160, virtual_pair, until)
    lag = POLL + 0.001
    hold = _sim.loop.controller_node.first_run_s
    first_lag = hold + T_CMD + lag
    edges_ref = [(e["t_s"], e["run"]) for e in ref.events if e["event"] == "command"]
    edges_can = [(e["t_s"], e["run"], e["frequency_hz"]) for e in run.events if e["event"] == "command"]
    assert [r for _, r in edges_ref] == [r for _, r, _ in edges_can]
    late = np.array([c[0] for c in edges_can]) - np.array([r[0] for r in edges_ref])
    assert late.min() >= 0.0 and late[1:].max() <= lag + 1e-9
    assert hold <= late[0] <= first_lag + 1e-9
    assert all(f == 25.0 for _, _, f in edges_can)
    twin = replay(rig_a_160, edges_can, until)
    assert twin.discharged_kg == pytest.approx(run.summary["discharged_kg"], rel=1e-9)
    assert twin.max_psi == pytest.approx(run.summary["max_psi"], rel=1e-9)
    assert twin.hopper_kg == pytest.approx(run.summary["hopper_mass_kg"], rel=1e-9, abs=1e-9)
    d = ref.design
    rho_v = d.hopper_volume_m3 * rig_a_160.powder.bulk_density_kg_m3
    per_cycle = d.gap.mass_flow_kg_s * lag / rho_v
    # The start sequence shortens the first operation.
    first = d.gap.mass_flow_kg_s * (first_lag - lag) / rho_v
    assert abs(run.summary["max_psi"] - ref.summary["max_psi"]) <= ref.summary["cycles"] * per_cycle + first
    assert run.summary["cycles"] == ref.summary["cycles"]
    stats = run.summary["can"]
    assert (
        sum(stats["plant"]["rejected"].values()) == 0 and sum(stats["controller"]["rejected"].values()) == 0
    )
    assert stats["plant"]["accepted"]["DriveCommand"] >= until / T_CMD - 2
    assert abs(run.summary["mass_balance_error_kg"]) < 1e-9 * run.summary["initial_mass_kg"]


def first_fault(run):
    faults = run.summary["can"]["drive_faults"]
    return (faults[0]["t_s"], faults[0]["code"]) if faults else (None, None)


def frequency_at(run, t):
    tr = run.trace
    return float(np.interp(t, tr["t_s"], tr["frequency_hz"]))


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ("DriveCommand:drop@5", FAULT_COMMAND_TIMEOUT),
        ("DriveCommand:freeze_counter@5", FAULT_COMMAND_COUNTER),
        ("DriveCommand:corrupt_crc@5", FAULT_COMMAND_CRC),
        ("DriveCommand:wrong_length@5", FAULT_COMMAND_INVALID),
    ],
)
def test_bad_command_traffic_puts_the_drive_in_its_safe_state(rig_a_160, virtual_pair, fault, code):
    """From 5 s on the controller's commands go bad: the drive trips in time and ramps to stop."""
    sim, run = can_run(rig_a_160, virtual_pair, 12.0, faults=[parse_fault(fault)])
    t_trip, got = first_fault(run)
    assert got == code
    limit = (
        sim.scenario.can.command_timeout_s + POLL + T_CMD if code == FAULT_COMMAND_TIMEOUT else T_CMD + POLL
    )
    assert 5.0 <= t_trip <= 5.0 + limit + 1e-9
    # Latched: the drive stays stopped although the controller still asks it to run.
    ramp = sim.scenario.drive.ramp_down_s
    assert frequency_at(run, t_trip + ramp + 0.5) == 0.0
    assert frequency_at(run, 11.9) == 0.0
    assert sim.plant.fault == code
    # The controller noticed and stopped pulsing, with the reason in its status.
    assert sim.controller.phase == "stopped" and "drive fault" in sim.controller.reason


def test_the_drive_never_starts_on_invalid_frames(rig_a_160, virtual_pair):
    _sim, run = can_run(rig_a_160, virtual_pair, 3.0, faults=[parse_fault("DriveCommand:corrupt_crc")])
    assert run.trace["frequency_hz"].max() == 0.0
    assert run.summary["can"]["plant"]["rejected"]["bad_crc"] >= 3.0 / T_CMD - 2
    assert run.summary["discharged_kg"] == 0.0


def test_a_silent_drive_stops_the_controller(rig_a_160, virtual_pair):
    sim, run = can_run(rig_a_160, virtual_pair, 5.0, faults=[parse_fault("DriveStatus:drop@2")])
    assert sim.controller.phase == "stopped" and "drive silent" in sim.controller.reason
    stop_times = [t for t, run_flag in sim.loop.controller_node.decisions if not run_flag]
    assert stop_times and 2.0 < stop_times[0] <= 2.0 + sim.scenario.can.status_timeout_s + 2 * T_CMD
    # Then the drive gets stop commands: it ramps down.
    assert frequency_at(run, 4.9) == 0.0


class Commander:
    """A bus node of the test that sends DriveCommand frames (valid CRC and counter unless told)."""

    def __init__(self, env, bus):
        self.env, self.bus, self.codec = env, bus, MessageCodec()
        self.sent = 0

    def frame(self, run, reset=0, counter=None, frequency_hz=25.0):
        fid, data = self.codec.encode(
            "DriveCommand",
            counter=counter,
            DC_RunRequest=run,
            DC_FaultReset=reset,
            DC_TargetFrequency=frequency_hz,
        )
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False, check=True)

    def send(self, msg):
        self.bus.send(msg)
        self.sent += 1

    def every_cycle(self, until_s, run, reset=0):
        """Send (run, reset) every command cycle until ``until_s`` (a SimPy process)."""
        while self.env.now < until_s - 1e-12:
            self.send(self.frame(run, reset))
            yield self.env.timeout(T_CMD)


def lone_plant(scenario, bus, **kwargs):
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(scenario))
    return env, plant, PlantNode(env, plant, bus, **kwargs)


def run_for(env, process, until_s):
    env.process(process)
    env.run(until=until_s)


def trip_by_timeout(env, plant, node, commander):
    """Start the drive with the deliberate sequence, then fall silent: the drive trips (fault 1)."""
    t = env.now
    run_for(env, commander.every_cycle(t + 0.1, 0), t + 0.1)
    run_for(env, commander.every_cycle(t + 0.3, 1), t + 0.3)
    assert plant.run_requested and plant.target_hz == 25.0
    env.run(until=t + 0.5)
    assert plant.fault == FAULT_COMMAND_TIMEOUT and plant.target_hz == 0.0


def test_the_drive_starts_only_after_the_start_sequence(rig_a_160, virtual_pair):
    """Power-up: run requests alone never start the drive; RunRequest = 0 for the command
    timeout, then a rising edge, does. An edge that comes too early is refused and needs a
    new run of RunRequest = 0."""
    env, plant, node = lone_plant(rig_a_160, virtual_pair[0])
    tx = Commander(env, virtual_pair[1])
    timeout = node.command_timeout_s
    run_for(env, tx.every_cycle(0.04, 1), 0.04)  # a first frame with RunRequest = 1 (a replay, say)
    run_for(env, tx.every_cycle(0.04 + timeout / 2, 0), 0.04 + timeout / 2)
    run_for(env, tx.every_cycle(0.3, 1), 0.3)  # an edge after half the timeout: too early
    assert not plant.run_requested and plant.frequency_hz == 0.0 and plant.fault == 0
    assert node.refused["run_before_ready"] == round(0.04 / T_CMD) + round((0.3 - 0.04 - timeout / 2) / T_CMD)
    run_for(env, tx.every_cycle(0.3 + timeout + T_CMD, 0), 0.3 + timeout + T_CMD)
    run_for(env, tx.every_cycle(0.5, 1), 0.5)
    assert plant.run_requested and plant.frequency_hz == 25.0 and plant.fault == 0
    assert node.start_log and node.start_log[0] >= 0.3 + timeout
    assert node.fault_log == []


def test_fault_reset_clears_the_latched_fault(rig_a_160, virtual_pair):
    env, plant, node = lone_plant(rig_a_160, virtual_pair[0])
    tx = Commander(env, virtual_pair[1])
    trip_by_timeout(env, plant, node, tx)
    t = env.now
    tx.send(tx.frame(0))  # valid, but without a reset: stays latched
    env.run(until=t + 0.01)
    assert plant.fault == FAULT_COMMAND_TIMEOUT
    tx.send(tx.frame(1, reset=1))  # a reset with a run request is not honoured
    env.run(until=t + 0.02)
    assert plant.fault == FAULT_COMMAND_TIMEOUT and node.refused["reset_with_run_request"] == 1
    tx.send(tx.frame(0, reset=1))
    env.run(until=t + 0.03)
    assert plant.fault == 0 and not plant.run_requested and plant.target_hz == 0.0
    # Then the start sequence: RunRequest = 0 for the command timeout, and a rising edge.
    run_for(env, tx.every_cycle(t + 0.03 + node.command_timeout_s + T_CMD, 0), t + 0.12)
    run_for(env, tx.every_cycle(t + 0.2, 1), t + 0.2)
    assert plant.fault == 0 and plant.run_requested and plant.target_hz == 25.0
    assert [code for _, code in node.fault_log] == [FAULT_COMMAND_TIMEOUT]


def test_a_frozen_counter_trips_and_latches(rig_a_160, virtual_pair):
    env, plant, node = lone_plant(rig_a_160, virtual_pair[0])
    tx = Commander(env, virtual_pair[1])
    run_for(env, tx.every_cycle(0.1, 0), 0.1)
    tx.send(tx.frame(1, counter=tx.codec._counters["DriveCommand"] - 1))  # the same counter again
    env.run(until=0.11)
    assert plant.fault == FAULT_COMMAND_COUNTER and not plant.run_requested
    # Polled at 1 ms + k·5 ms: the frame sent at 100 ms is seen at 101 ms.
    assert node.fault_log == [(pytest.approx(0.101), FAULT_COMMAND_COUNTER)]


def recorded_session(scenario, virtual_pair, until_s=1.0):
    """Every DriveCommand the controller node sent in a closed loop over CAN from its start."""
    frames = []

    def keep(msg):
        if msg.arbitration_id == 0x101:
            frames.append(msg)

    can_run(scenario, virtual_pair, until_s, on_frame=keep)
    return frames


def replay_pair_fault_reset_run():
    """Two recorded frames with FaultReset = 1 and RunRequest = 1, in step (counters 5, 6)."""
    codec = MessageCodec()
    out = []
    for counter in (5, 6):
        fid, data = codec.encode(
            "DriveCommand", counter=counter, DC_RunRequest=1, DC_FaultReset=1, DC_TargetFrequency=25.0
        )
        out.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    return out


@pytest.mark.parametrize("copies", [1, 4])
def test_replayed_fault_reset_run_frames_do_not_restart_a_tripped_drive(rig_a_160, virtual_pair, copies):
    """The issue's attack: after a command-timeout trip, two recorded frames with FaultReset = 1
    and RunRequest = 1 (a jump, then in step) are replayed, once or four times over in a row.
    The first jumps and the next two resync; any later one is valid but a reset with a run
    request, which is not honoured: the drive stays latched and at rest."""
    env, plant, node = lone_plant(rig_a_160, virtual_pair[0])
    tx = Commander(env, virtual_pair[1])
    trip_by_timeout(env, plant, node, tx)
    before = node.codec.counts()
    pair = replay_pair_fault_reset_run()
    t0 = env.now

    def attack():
        for _ in range(copies):
            for msg in pair:
                virtual_pair[1].send(msg)
                yield env.timeout(T_CMD)

    run_for(env, attack(), t0 + 1.0)
    assert plant.fault == FAULT_COMMAND_TIMEOUT and plant.frequency_hz == 0.0 and plant.target_hz == 0.0
    assert node.start_log[1:] == []
    after = node.codec.counts()
    rejected = {k: after["rejected"][k] - before["rejected"][k] for k in after["rejected"]}
    accepted = after["accepted"].get("DriveCommand", 0) - before["accepted"].get("DriveCommand", 0)
    # The counter of the trip's last frame is far from 5: the first jumps, the second resyncs.
    assert rejected["counter_jump"] >= 1 and rejected["counter_resync"] >= 1
    assert accepted + sum(rejected.values()) == 2 * copies
    if copies == 1:
        assert (accepted, rejected["counter_jump"], rejected["counter_resync"]) == (0, 1, 1)


def test_replaying_recorded_run_frames_of_a_real_session_does_not_restart(rig_a_160, virtual_pair):
    """Frames a real controller sent while running (RunRequest = 1), replayed in their order after
    a trip: the drive stays latched (no reset with RunRequest = 0 among them)."""
    import uuid

    session = recorded_session(rig_a_160, virtual_pair)
    running = [m for m in session if m.data[1] & 0x10]
    assert len(running) > 20
    channel = uuid.uuid4().hex
    rx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    tx_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        env, plant, node = lone_plant(rig_a_160, rx)
        trip_by_timeout(env, plant, node, Commander(env, tx_bus))

        def attack():
            for msg in running:
                tx_bus.send(msg)
                yield env.timeout(T_CMD)

        run_for(env, attack(), env.now + T_CMD * len(running) + 0.1)
        assert plant.fault == FAULT_COMMAND_TIMEOUT and plant.frequency_hz == 0.0
    finally:
        rx.shutdown()
        tx_bus.shutdown()


def test_the_controller_sends_exactly_the_start_sequence(rig_a_160, virtual_pair):
    """What the controller node sends from its start: FaultReset = 1 with RunRequest = 0, then
    RunRequest = 0 for at least the drive's command timeout, then RunRequest = 1 (one edge)."""
    session = recorded_session(rig_a_160, virtual_pair)
    bits = [((m.data[1] >> 4) & 1, (m.data[1] >> 5) & 1, m.timestamp) for m in session]
    assert all(not (run and reset) for run, reset, _ in bits)
    runs = [run for run, _, _ in bits]
    first_run = runs.index(1)
    assert all(runs[first_run:])  # one rising edge, then it keeps running (a 1 s schedule start)
    resets = [reset for _, reset, _ in bits[:first_run]]
    assert resets[0] == 1 and resets[-1] == 0 and sorted(resets, reverse=True) == resets
    last_reset_t = max(t for run, reset, t in bits if reset)
    assert bits[first_run][2] - last_reset_t >= rig_a_160.can.command_timeout_s


frames = st.builds(
    lambda fid, data, remote, err, ext: (fid, data, remote, err, ext),
    st.one_of(st.sampled_from([0x101, 0x181, 0x201, 0x301]), st.integers(0, 0x7FF)),
    st.binary(min_size=0, max_size=8),
    st.booleans(),
    st.booleans(),
    st.booleans(),
)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(batch=st.lists(frames, min_size=500, max_size=500))
def test_fuzzed_frames_are_accepted_or_rejected_with_a_counted_reason(rig_a_160, batch):
    """10^4 random frames (20 batches of 500) into the plant node: no crash, every frame counted."""
    import uuid

    channel = uuid.uuid4().hex
    rx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    tx = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        env = simpy.Environment()
        plant = HopperPlant(env, plant_config(rig_a_160))
        node = PlantNode(env, plant, rx)
        for fid, data, remote, err, ext in batch:
            msg = can.Message(
                arbitration_id=fid,
                data=b"" if remote else data,
                is_remote_frame=remote,
                dlc=len(data),
                is_error_frame=err,
                is_extended_id=ext,
            )
            tx.send(msg)
        env.run(until=0.01)
        counts = node.codec.counts()
        assert sum(counts["accepted"].values()) + sum(counts["rejected"].values()) == len(batch)
        assert set(counts["rejected"]) == set(REJECTIONS)
        if plant.fault == 0:
            # Without a trip, only valid commands can have moved the drive.
            assert plant.run_requested == bool(node.applied and node.applied[0])
    finally:
        rx.shutdown()
        tx.shutdown()


def test_blf_log_reads_back_and_every_frame_verifies(rig_a_160, virtual_pair, tmp_path):
    import cantools

    from pulsectl.canbus.e2e import frame_crc

    path = tmp_path / "loop.blf"
    logger = can.Logger(str(path))
    try:
        _sim, run = can_run(rig_a_160, virtual_pair, 2.0, on_frame=logger)
    finally:
        logger.stop()
    db = cantools.database.load_string(dbc_text(), database_format="dbc")
    last: dict[int, int] = {}
    n = 0
    prev_t = -math.inf
    for msg in can.LogReader(str(path)):
        n += 1
        assert msg.timestamp >= prev_t - 1e-9
        prev_t = msg.timestamp
        db.decode_message(msg.arbitration_id, msg.data)
        assert msg.data[0] == frame_crc(msg.arbitration_id, bytes(msg.data))
        c = msg.data[1] & 0x0F
        if msg.arbitration_id in last:
            assert c == (last[msg.arbitration_id] + 1) % 16
        last[msg.arbitration_id] = c
    sent = sum(run.summary["can"]["plant"]["sent"].values()) + sum(
        run.summary["can"]["controller"]["sent"].values()
    )
    assert n == sent and n > 200
    assert prev_t <= 2.0 + 1e-9


def test_unknown_ids_are_counted_and_ignored(rig_a_160, virtual_pair):
    """Foreign traffic on the bus (ids the DBC does not know) neither trips the drive nor moves it."""
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(rig_a_160))
    node = PlantNode(env, plant, virtual_pair[0])
    for k in range(50):
        virtual_pair[1].send(can.Message(arbitration_id=0x7E0 + k % 8, data=bytes(8), is_extended_id=False))
    env.run(until=0.5)
    assert node.codec.counts()["rejected"]["unknown_id"] == 50
    assert plant.fault == 0 and not plant.run_requested
    assert node.fault_log == []


def test_controller_waits_for_a_drive_that_starts_later(rig_a_160, virtual_pair):
    """Nodes may start in either order: the silence check is armed by the first valid DriveStatus."""
    from pulsectl.canbus.nodes import ControllerNode
    from pulsectl.scenario.adapters import design_scenario, make_controller

    env = simpy.Environment()
    controller = make_controller(rig_a_160, design_scenario(rig_a_160))
    node = ControllerNode(env, controller, virtual_pair[1], status_timeout_s=0.1, startup_timeout_s=2.0)
    plant = HopperPlant(env, plant_config(rig_a_160))

    def late_drive():
        yield env.timeout(1.0)  # the plant comes up a second after the controller
        PlantNode(env, plant, virtual_pair[0])

    env.process(late_drive())
    env.run(until=3.0)
    assert controller.phase == "operation" and node.stop_reason == 0
    assert plant.run_requested and plant.frequency_hz == 25.0


def test_controller_stops_when_no_drive_ever_answers(rig_a_160, virtual_pair):
    from pulsectl.canbus.nodes import ControllerNode
    from pulsectl.scenario.adapters import design_scenario, make_controller

    env = simpy.Environment()
    controller = make_controller(rig_a_160, design_scenario(rig_a_160))
    node = ControllerNode(env, controller, virtual_pair[1], startup_timeout_s=2.0)
    env.run(until=1.9)
    assert controller.phase == "operation"
    env.run(until=2.1)
    assert controller.phase == "stopped" and node.stats()["stop_reason_name"] == "drive_silent"
    assert "since start" in controller.reason


def test_a_fault_latched_before_start_is_reset_and_pulsing_begins(rig_a_160, virtual_pair):
    """The drive kept a fault from an earlier run: the starting controller resets it and pulses."""
    from pulsectl.canbus.nodes import ControllerNode
    from pulsectl.scenario.adapters import design_scenario, make_controller

    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(rig_a_160))
    plant.trip(FAULT_COMMAND_TIMEOUT)
    PlantNode(env, plant, virtual_pair[0])
    controller = make_controller(rig_a_160, design_scenario(rig_a_160))
    nodes = []

    def start_controller_later():
        yield env.timeout(0.5)  # the drive has been reporting its stale fault meanwhile
        nodes.append(ControllerNode(env, controller, virtual_pair[1]))

    env.process(start_controller_later())
    env.run(until=1.5)
    assert plant.fault == 0 and plant.frequency_hz == 25.0
    assert controller.phase == "operation" and nodes[0].stop_reason == 0


def test_a_ready_drive_ignores_run_requests_in_every_other_frame_format(rig_a_160, virtual_pair):
    """The drive is ready (RunRequest = 0 for the command timeout): a valid RunRequest = 1 would
    start it. Sent in every other combination of extended/FD/remote/error flags, with a valid
    payload and CRC, it is counted as wrong_format and the drive stays at rest; the plain one,
    sent last, is accepted and starts it (the drive was ready all along)."""
    import itertools

    env, plant, node = lone_plant(rig_a_160, virtual_pair[0])
    tx = Commander(env, virtual_pair[1])
    run_for(env, tx.every_cycle(0.1, 0), 0.1)
    before = node.codec.counts()
    fmt = node.codec.frame_format("DriveCommand")
    plain = (fmt.is_extended_id, fmt.is_fd, False, False)
    combos = [c for c in itertools.product((False, True), repeat=4) if c != plain]
    assert len(combos) == 15

    def others():
        for k, (ext, fd, remote, err) in enumerate(combos):
            if k % 4 == 0:  # a plain RunRequest = 0 every cycle keeps the drive ready and armed
                yield env.timeout(T_CMD)
                tx.send(tx.frame(0))
            good = tx.frame(1)
            msg = can.Message(
                arbitration_id=good.arbitration_id,
                data=b"" if remote else good.data,
                dlc=len(good.data),
                is_extended_id=ext,
                is_fd=fd and not remote,
                is_remote_frame=remote,
                is_error_frame=err,
            )
            tx.send(msg)
            tx.codec._counters["DriveCommand"] -= 1  # not taken as a DriveCommand: the next is in step

    run_for(env, others(), 0.1 + 4 * T_CMD + POLL)
    assert plant.target_hz == 0.0 and node.start_log == [] and plant.fault == 0
    after = node.codec.counts()
    assert after["rejected"]["wrong_format"] - before["rejected"]["wrong_format"] == len(combos)
    assert after["accepted"]["DriveCommand"] - before["accepted"]["DriveCommand"] == 4  # the RunRequest = 0
    # (The remote+FD combinations go out as remote frames: CAN FD has none.)
    tx.send(tx.frame(1))
    env.run(until=env.now + 2 * POLL)
    assert plant.target_hz == 25.0 and len(node.start_log) == 1
    total = node.codec.counts()
    assert sum(total["accepted"].values()) + sum(total["rejected"].values()) == tx.sent
