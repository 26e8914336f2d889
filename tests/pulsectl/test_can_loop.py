"""The simulated-time CAN loop: the same answer as before it was made faster, and the bus it runs on.

``tests/golden/simulate_rig_a_gap160_virtual*.json`` are the outputs of
``simulate --bus virtual --json`` for rig A 160 mm, recorded from the code
before the compiled codec and the simulated-time bus (python-can's ``virtual``
bus and cantools' own packing then). The first 300 s are run here; the full
discharge is compared by ``benchmarks/bench_can_loop.py``, which runs it anyway.
"""

from __future__ import annotations

import collections
import json
from pathlib import Path

import can
import numpy as np
import pytest
from golden_compare import GOLDEN, differences

from pulsectl.canbus.simbus import SimulatedBus, simulated_bus_pair

ROOT = Path(__file__).resolve().parents[2]


def assert_same_answer(recorded: dict, now: dict) -> None:
    """Every recorded key is there with its value, numbers to round-off (:mod:`golden_compare`)."""
    found = differences(recorded, now)
    assert not found, "\n".join(found[:20])


def test_the_can_loop_gives_the_recorded_answer(capsys, monkeypatch):
    from pulsectl.cli import main

    monkeypatch.chdir(ROOT)
    argv = ["simulate", "scenarios/rig_a_gap160.toml", "--bus", "virtual", "--until", "300 s"]
    assert main([*argv, "--json", "--no-progress"]) == 0
    now = json.loads(capsys.readouterr().out)
    recorded = json.loads((GOLDEN / "simulate_rig_a_gap160_virtual_300s.json").read_text(encoding="utf-8"))
    assert recorded["cycles"] >= 3 and recorded["can"]["plant"]["sent"]  # it covers pulsing over the bus
    assert_same_answer(recorded, now)


def test_the_comparison_can_fail():
    recorded = {"a": 1.0, "b": [1, "x"], "c": {"d": True}}
    assert_same_answer(recorded, recorded)
    for changed in ({**recorded, "a": 1.0 + 1e-6}, {**recorded, "b": [1, "y"]}, {"a": 1.0, "b": [1, "x"]}):
        with pytest.raises(AssertionError):
            assert_same_answer(recorded, changed)


def frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + i, data=bytes([i]), timestamp=0.5 * i, is_extended_id=False)


def test_a_frame_sent_reaches_the_other_end_only_in_order_with_its_timestamp():
    with simulated_bus_pair() as (a, b):
        assert isinstance(a, can.BusABC) and isinstance(b, can.BusABC)
        sent = [frame(i) for i in range(3)]
        for msg in sent:
            a.send(msg)
        b.send(frame(7))
        got = [b.recv(timeout=0) for _ in range(3)]
        assert [m.arbitration_id for m in got] == [0x100, 0x101, 0x102]
        assert [m.timestamp for m in got] == [0.0, 0.5, 1.0]  # the sender's (simulated) time kept
        assert b.recv(timeout=0) is None  # nothing of its own comes back
        assert a.recv(timeout=0).arbitration_id == 0x107 and a.recv(timeout=0) is None


def test_taking_all_frames_at_once_gives_what_receiving_one_by_one_gives():
    with simulated_bus_pair() as (a, b), simulated_bus_pair() as (c, d):
        for bus in (a, c):
            for i in range(5):
                bus.send(frame(i))
        one_by_one = list(iter(lambda: d.recv(timeout=0), None))
        taken = b.take_all()
        assert [(m.arbitration_id, m.timestamp) for m in taken] == [
            (m.arbitration_id, m.timestamp) for m in one_by_one
        ] and len(taken) == 5
        assert b.take_all() == [] and b.recv(timeout=0) is None  # taken means gone
        # With filters, as recv(timeout=0) until None: a frame filtered out ends the drain.
        for bus in (b, d):
            bus.set_filters([{"can_id": 0x100, "can_mask": 0x7FE, "extended": False}])
        for bus in (a, c):
            for i in (0, 1, 2, 1):
                bus.send(frame(i))
        drains = [[m.arbitration_id for m in b.take_all()] for _ in range(3)]
        assert drains == [[0x100, 0x101], [0x101], []]
        assert drains[:2] == [[m.arbitration_id for m in iter(lambda: d.recv(timeout=0), None)] for _ in "ab"]
    with pytest.raises(can.CanOperationError, match="is shut down"):
        b.take_all()


def test_the_nodes_light_frame_is_the_can_message_python_can_would_make():
    """Where nothing records the frames, the simulated-time nodes send SimulatedFrame; every field a
    receiver, a filter or python-can's own code reads is the one of ``can.Message``'s constructor."""
    from pulsectl.canbus.simbus import SimulatedFrame

    for is_extended_id, is_fd, data in [(False, False, bytes(range(4))), (True, True, bytes(12))]:
        light = SimulatedFrame(2.5, 0x181, is_extended_id, is_fd, data)
        full = can.Message(
            timestamp=2.5, arbitration_id=0x181, is_extended_id=is_extended_id, is_fd=is_fd, data=data
        )
        assert isinstance(light, can.Message)
        assert {k: getattr(light, k) for k in can.Message.__slots__ if k != "__weakref__"} == {
            k: getattr(full, k) for k in can.Message.__slots__ if k != "__weakref__"
        }
        assert light.equals(full) and full.equals(light)


def test_a_logged_run_records_python_cans_own_messages(rig_a_160):
    """``--can-log`` (any ``on_frame``) gets ``can.Message`` itself with the simulated send times; the
    run without a logger (light frames) sends the same frames at the same times."""
    from pulsectl.canbus.loop import CanLoop
    from pulsectl.canbus.simbus import SimulatedFrame
    from pulsectl.simulation.run import Simulation

    logged = []
    with simulated_bus_pair() as pair:
        loop = CanLoop(pair, on_frame=logged.append)
        Simulation(rig_a_160, until_s=2.0, loop=loop).run()
    assert logged and all(type(m) is can.Message for m in logged)
    sniffed = []
    with simulated_bus_pair() as pair:
        for end in pair:  # what each end sends is queued at the other: record it on the way
            peer = end._peers[0]
            peer._queue = RecordingQueue(sniffed)
        loop = CanLoop(pair)
        Simulation(rig_a_160, until_s=2.0, loop=loop).run()
    assert sniffed and all(type(m) is SimulatedFrame for m in sniffed)
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in logged] == [
        (m.timestamp, m.arbitration_id, bytes(m.data)) for m in sniffed
    ]
    stamps = [m.timestamp for m in logged]
    assert stamps == sorted(stamps) and 0.0 == stamps[0] and 1.9 < stamps[-1] <= 2.0  # simulated time


class RecordingQueue(collections.deque):
    """A receive queue that also notes every frame put in it."""

    def __init__(self, record: list) -> None:
        super().__init__()
        self.record = record

    def append(self, msg) -> None:
        self.record.append(msg)
        super().append(msg)


def test_a_wait_for_a_frame_that_never_comes_ends_at_its_timeout():
    with simulated_bus_pair() as (_, b):
        assert b.recv(timeout=0.01) is None


def test_filters_apply_as_on_any_python_can_bus():
    with simulated_bus_pair() as (a, b):
        b.set_filters([{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}])
        for i in range(3):
            a.send(frame(i))
        # BusABC.recv skips what the filters drop until its timeout.
        assert b.recv(timeout=0.01).arbitration_id == 0x101
        assert b.recv(timeout=0.01) is None


def test_a_shut_down_end_refuses_to_send_and_receive():
    bus = SimulatedBus()
    bus.shutdown()
    with pytest.raises(can.CanOperationError, match="simulated-time bus 'pulsectl' is shut down"):
        bus.send(frame(0))
    with pytest.raises(can.CanOperationError, match="is shut down"):
        bus.recv(timeout=0)


@pytest.mark.parametrize(
    "faults",
    [
        (),
        ("DriveCommand:drop@5-5.2",),  # the drive times out, trips, is reset and started again
        ("DriveCommand:delay=0.013@3-6", "HopperSensors:drop@2-4"),
        ("DriveCommand:corrupt_crc@4-4.05", "DriveStatus:cycle=0.05@1-3"),
    ],
    ids=["plain", "command_timeout", "delayed_commands", "bad_crc"],
)
def test_skipping_idle_ticks_changes_nothing(rig_a_160, virtual_pair, faults):
    """The plant node on the simulated-time bus sleeps through idle ticks; on python-can's ``virtual``
    bus it polls every tick. Same frames, same trips, same trace."""
    from pulsectl.canbus.faults import parse_fault
    from pulsectl.canbus.loop import CanLoop
    from pulsectl.simulation.run import Simulation

    def run(buses):
        loop = CanLoop(buses, faults=[parse_fault(f) for f in faults])
        result = Simulation(rig_a_160, until_s=12.0, loop=loop).run()
        return result, loop.plant_node

    with simulated_bus_pair() as pair:
        skipped, skipped_node = run(pair)
    polled, polled_node = run(virtual_pair)
    assert skipped_node.fault_log == polled_node.fault_log
    assert skipped_node.start_log == polled_node.start_log
    if faults == ("DriveCommand:drop@5-5.2",):
        assert polled_node.fault_log, "the dropped commands must trip the drive"
    assert_same_answer(json.loads(json.dumps(polled.summary)), json.loads(json.dumps(skipped.summary)))
    for column, values in polled.trace.items():
        if values.dtype.kind == "f":
            np.testing.assert_allclose(skipped.trace[column], values, rtol=1e-12, atol=1e-12, err_msg=column)
        else:
            assert list(skipped.trace[column]) == list(values), column
