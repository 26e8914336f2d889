"""``pulsectl plant`` and ``pulsectl controller`` as two OS processes exchanging frames in real time.

Over python-can-remote's server on loopback (this machine has no kernel CAN) and,
where a ``vcan0`` exists (the QEMU guest of ``scripts/socketcan_qemu.sh``), over
real SocketCAN. The scenario is rig A on a 2 s / 3 s schedule: the controller
runs for 6 s, which shows a whole operation and idle and the next start; the
plant outlives it and must then trip to its safe state on the command timeout.

Order of the run: the plant starts first; once its first ``DriveStatus`` is seen
on the bus (a third, short-lived bus client of the test), the controller starts
(its status timeout would stop it at once without a drive). The plant runs until
the test has seen it trip after the controller's end, then gets SIGTERM (it writes
its statistics and log whole and exits 130): however long a loaded machine takes
to start the controller, the plant outlives it. ``PULSECTL_TEST_STARTUP_S`` (default
7 s; 60-80 s in the QEMU guest) scales how long the test waits for a node to start.

Timeouts (``LOADED``): these tests check functions (the start sequence, a whole
cycle, the trip when the controller goes, the CiA 402 boot and heartbeat loss, a
faulty third node) in real time, so their ``[can]`` timeouts leave room for a
loaded scheduler: 1 s command and 2 s status timeouts. With the DBC's native 60 ms
/100 ms, a node tick 92 ms late on a 2-core machine at load 5-7 stopped the
controller ("drive silent"); that is the scheduler, not the function. What the
native 60/100 ms do is shown deterministically in simulated time, with the same
node code (tests/integration/test_native_timeouts_in_simulated_time.py). One test
here runs on the native timeouts: it measures the machine's scheduling latency
first, and says it in every failure message (:func:`scheduling_latency`).

What stays strict whatever the load: every frame the controller sent reaches the
plant, once, in order, with its counter stepping by one; the controller's decisions
are exact on its own clock; the drive runs only after the deliberate start sequence
and trips on the command timeout once the controller is gone (a trip is still a
trip). Windows around each switch of the drive get 100 ms of slack plus the largest
lateness each node measured and reported. The frames' inter-arrival times and
latencies are measured and printed (docs/model.md §8 gives them for an idle
machine), never asserted: they are the machine's, not the code's.

``PULSECTL_TIMING=emulated`` (set by the QEMU script: under software emulation
"timing inside the guest means nothing; behaviour does"; nodes there ran up to
0.36 s late) runs the scenario with 2 s command and status timeouts and keeps every
count, order, CRC, decision, drive-state and safe-state check.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from pulsectl.canbus.codec import dbc_text
from pulsectl.canbus.e2e import COUNTER_MODULO, frame_crc
from pulsectl.commands.options import EXIT_FAULT_STOP

ROOT = Path(__file__).resolve().parents[2]

T_OP_S, T_IDLE_S = 2.0, 3.0
#: run at 0, stop at 2 s, run at 5 s, and 1 s of the second operation.
CONTROLLER_S = 6.0
STARTUP_BUDGET_S = float(os.environ.get("PULSECTL_TEST_STARTUP_S", "7"))

DRIVE_COMMAND, DRIVE_STATUS, HOPPER_SENSORS, CONTROLLER_STATUS = 0x101, 0x181, 0x201, 0x301
T_CMD_S = 0.020  # DriveCommand cycle of the DBC
T_STATUS_S = 0.020  # DriveStatus cycle of the DBC
PLANT_POLL_S = 0.005  # the plant node's receive tick
RUN_HZ = 25.0
STATE_OFF, STATE_RUNNING, STATE_FAULT = 0, 2, 4
FAULT_COMMAND_TIMEOUT = 1


@dataclass(frozen=True)
class Timing:
    """Timeouts of the scenario and tolerances of the checks (the module docstring says why)."""

    command_timeout_s: float  # [can] command_timeout
    status_timeout_s: float  # [can] status_timeout
    sensor_timeout_s: float  # [can] sensor_timeout (the three-client test)
    tick_late_s: float  # how late one tick of the CiA 402 drive may come beyond its measured lateness
    switch_slack_s: float = 0.1  # plus each node's largest lateness


#: The DBC's own timeouts (scenarios/README.md): only for the test that measures the scheduler first.
NATIVE = Timing(command_timeout_s=0.06, status_timeout_s=0.1, sensor_timeout_s=0.3, tick_late_s=0.05)
#: Room for a loaded scheduler: a node may fall ~1 s behind before a timeout reads it as silence.
LOADED = Timing(command_timeout_s=1.0, status_timeout_s=2.0, sensor_timeout_s=1.0, tick_late_s=1.0)
EMULATED = Timing(command_timeout_s=2.0, status_timeout_s=2.0, sensor_timeout_s=2.0, tick_late_s=1.0)
TIMING = EMULATED if os.environ.get("PULSECTL_TIMING") == "emulated" else LOADED
#: How long the plant may run at most: it is stopped by the test once it has tripped.
PLANT_MAX_S = 3600.0


@dataclass(frozen=True)
class Frame:
    t: float
    id: int
    data: bytes


@dataclass
class NodeRun:
    returncode: int
    stats: dict
    stderr: str
    frames: list[Frame]
    launched_at: float  # time.time() when the process was started

    def of(self, frame_id: int) -> list[Frame]:
        return [f for f in self.frames if f.id == frame_id]


def expected_decisions(until_s: float) -> list[tuple[float, bool]]:
    out, t, run = [], 0.0, True
    while t < until_s:
        out.append((t, run))
        t += T_OP_S if run else T_IDLE_S
        run = not run
    return out


def read_blf(path: Path) -> list[Frame]:
    return [Frame(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def node_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def tail(text: str, n: int = 15) -> str:
    return "\n".join(text.splitlines()[-n:])


def wait_for_first(
    bus: can.BusABC,
    frame_id: int,
    proc: subprocess.Popen,
    stderr: Path,
    timeout_s: float,
    *,
    accept: Callable[[can.Message], bool] | None = None,
    what: str = "",
) -> can.Message:
    """Block until ``frame_id`` shows on ``bus`` (the plant is up), or fail naming why.

    With ``accept``: until a frame for which it holds (any identifier).
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(
                f"pulsectl plant exited with {proc.returncode} before sending:\n{tail(stderr.read_text())}"
            )
        msg = bus.recv(timeout=0.2)
        if msg is not None and (accept(msg) if accept else msg.arbitration_id == frame_id):
            return msg
    what = what or f"0x{frame_id:X}"
    pytest.fail(f"pulsectl plant sent no {what} within {timeout_s:.0f} s (PULSECTL_TEST_STARTUP_S)")


def drive_status_tripped(msg: can.Message) -> bool:
    """A DriveStatus of a drive in its fault state (the DBC profile)."""
    if msg.arbitration_id != DRIVE_STATUS or msg.is_error_frame or msg.is_remote_frame:
        return False
    return (
        signals_of([Frame(msg.timestamp, msg.arbitration_id, bytes(msg.data))])[0][1]["DS_State"]
        == STATE_FAULT
    )


def cia402_tripped(msg: can.Message) -> bool:
    """The CiA 402 drive's EMCY (it sends one when it faults), or a TPDO1 statusword with Fault set."""
    if msg.arbitration_id == EMCY_DRIVE:
        return True
    return msg.arbitration_id == TPDO1 and len(msg.data) >= 2 and bool(msg.data[0] & 0x08)


def run_two_nodes(
    spawn,
    scenario: Path,
    bus_args: list[str],
    open_monitor: Callable[[], can.BusABC],
    tmp_path: Path,
    *,
    profile_args: dict[str, list[str]] | None = None,
    first_frame_id: int = DRIVE_STATUS,
    tripped: Callable[[can.Message], bool] | None = None,
    controller_s: float = CONTROLLER_S,
) -> tuple[NodeRun, NodeRun]:
    """The plant, then (once it sends ``first_frame_id``) the controller, as ``python -m pulsectl`` processes.

    ``profile_args`` adds each node's profile options (the CiA 402 pair). Their output goes to
    files (a full pipe would stall a node that logs while the test waits). The controller runs
    ``controller_s``; the plant until ``tripped`` holds for a frame a new monitor sees after the
    controller's end (its latched fault, repeated in every status frame), and then SIGTERM.
    """
    profile_args = profile_args or {}
    tripped = tripped or drive_status_tripped
    env = node_env()
    files = {
        name: {kind: tmp_path / f"{name}.{kind}" for kind in ("blf", "json", "stderr")}
        for name in ("plant", "controller")
    }

    def start(name: str, duration_s: float) -> subprocess.Popen:
        argv = [sys.executable, "-m", "pulsectl", name, str(scenario), *bus_args, *profile_args.get(name, [])]
        argv += ["--duration", f"{duration_s} s", "--json", "--can-log", str(files[name]["blf"])]
        with files[name]["json"].open("wb") as out, files[name]["stderr"].open("wb") as err:
            return spawn(argv, stdout=out, stderr=err, env=env)

    launched = {"plant": time.time()}
    procs = {"plant": start("plant", PLANT_MAX_S)}
    monitor = open_monitor()
    try:
        wait_for_first(
            monitor, first_frame_id, procs["plant"], files["plant"]["stderr"], max(30.0, 5 * STARTUP_BUDGET_S)
        )
    finally:
        monitor.shutdown()
    launched["controller"] = time.time()
    procs["controller"] = start("controller", controller_s)
    print(f"plant start-up (launch to its first frame): {launched['controller'] - launched['plant']:.1f} s")
    budget_s = 5 * STARTUP_BUDGET_S + controller_s + 60.0
    try:
        code = procs["controller"].wait(timeout=budget_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"pulsectl controller did not end within {budget_s:.0f} s")
    # The plant trips on the command timeout once the controller is gone: wait for it to say so.
    monitor = open_monitor()
    try:
        wait_for_first(
            monitor,
            first_frame_id,
            procs["plant"],
            files["plant"]["stderr"],
            STARTUP_BUDGET_S + 60.0 + 2 * TIMING.command_timeout_s,
            accept=tripped,
            what="a tripped drive after the controller's end",
        )
        time.sleep(0.3)  # a few more status frames of the latched fault
    finally:
        monitor.shutdown()
    procs["plant"].terminate()  # SIGTERM: the plant writes its statistics and log whole, exits 130
    codes = {"controller": code, "plant": procs["plant"].wait(timeout=60.0 + 2 * STARTUP_BUDGET_S)}
    runs = {}
    for name, want in (("controller", 0), ("plant", 130)):
        err = files[name]["stderr"].read_text()
        assert codes[name] == want, f"pulsectl {name} exited with {codes[name]}:\n{tail(err)}"
        stats = json.loads(files[name]["json"].read_text())
        runs[name] = NodeRun(codes[name], stats, err, read_blf(files[name]["blf"]), launched[name])
    return runs["plant"], runs["controller"]


def check_log(run: NodeRun, who: str) -> None:
    """Every frame decodes with the shipped DBC, its CRC verifies, counters step by 1 per identifier."""
    db = cantools.database.load_string(dbc_text(), database_format="dbc")
    last: dict[int, tuple[int, float]] = {}
    for i, f in enumerate(run.frames):
        msg = db.get_message_by_frame_id(f.id)  # KeyError: a frame that is not in the DBC
        assert len(f.data) == msg.length, f"{who} log frame {i}: {msg.name} of {len(f.data)} bytes"
        db.decode_message(f.id, f.data)
        assert f.data[0] == frame_crc(f.id, f.data), f"{who} log frame {i}: bad CRC of {msg.name}"
        counter = f.data[1] & 0x0F
        if f.id in last:
            prev_counter, prev_t = last[f.id]
            assert counter == (prev_counter + 1) % COUNTER_MODULO, (
                f"{who} log frame {i}: {msg.name} counter {prev_counter} -> {counter}"
            )
            assert f.t >= prev_t, f"{who} log frame {i}: {msg.name} timestamp goes back"
        last[f.id] = (counter, f.t)


def frames_expected(frames: list[Frame], seconds: float) -> float:
    """How many of these periodic frames a window of ``seconds`` should hold, at the node's own rate.

    The rate is measured over the whole log (frames less one over their span), not taken from the
    DBC's cycle: a node that cannot keep real time (an emulated guest: 11-69 TPDO1 frames where a
    20 ms cycle gives 15-74) sends fewer, evenly. A window short of 80 % of that, or empty, means
    the node stopped sending in it.
    """
    span = frames[-1].t - frames[0].t if len(frames) > 1 else 0.0
    rate_hz = (len(frames) - 1) / span if span > 0 else 0.0
    return max(0.8 * rate_hz * seconds, 1.0)


def is_contiguous_run(part: list[bytes], whole: list[bytes]) -> bool:
    n = len(part)
    return any(whole[k : k + n] == part for k in range(len(whole) - n + 1))


def signals_of(frames: list[Frame]) -> list[tuple[float, dict]]:
    db = cantools.database.load_string(dbc_text(), database_format="dbc")
    return [(f.t, db.decode_message(f.id, f.data, decode_choices=False)) for f in frames]


def check_two_process_run(plant: NodeRun, controller: NodeRun, timing: Timing) -> dict[str, float]:
    """Everything the two-process run must show; returns the measured timing figures."""
    ps, cs = plant.stats, controller.stats
    assert cs["status"] == "until" and ps["status"] == "interrupted"  # the plant: SIGTERM after its trip
    sent_cmd, got_cmd = controller.of(DRIVE_COMMAND), plant.of(DRIVE_COMMAND)
    assert sent_cmd, "the controller sent no DriveCommand"
    left_s = plant.frames[-1].t - sent_cmd[-1].t
    # No rejected frame on either side.
    assert sum(ps["rejected"].values()) == 0, ps["rejected"]
    assert sum(cs["rejected"].values()) == 0, cs["rejected"]

    # The controller's decisions, exact on its own (simulated real-time) clock.
    got = [(d["t_s"], d["run"]) for d in cs["decisions"]]
    want = expected_decisions(CONTROLLER_S)
    assert [r for _, r in got] == [r for _, r in want], (
        f"decisions {got}; controller: {cs['reason']!r}, late ticks {cs['late_ticks']}, max lateness "
        f"{cs['max_lateness_s']:.3f} s; plant: faults {ps['drive_faults']}, late ticks {ps['late_ticks']}, "
        f"max lateness {ps['max_lateness_s']:.3f} s\ncontroller stderr:\n{tail(controller.stderr)}\n"
        f"plant stderr:\n{tail(plant.stderr)}"
    )
    np.testing.assert_allclose([t for t, _ in got], [t for t, _ in want], atol=1e-6)
    assert cs["cycles"] == 2 and cs["phase"] == "operation"

    # Logs: decode, CRC, counters.
    check_log(plant, "plant")
    check_log(controller, "controller")

    # Every DriveCommand the controller sent reached the plant: once, in order, none lost.
    n_cycles = round(CONTROLLER_S / T_CMD_S)
    assert cs["sent"]["DriveCommand"] == len(sent_cmd) == len(got_cmd) == ps["accepted"]["DriveCommand"]
    # One frame per 20 ms cycle, plus at most one at once for each decision between cycles.
    assert n_cycles <= len(sent_cmd) <= n_cycles + len(want), len(sent_cmd)
    assert [f.data for f in got_cmd] == [f.data for f in sent_cmd]
    # And what the controller accepted of the plant's frames is an unbroken stretch of what it sent.
    for fid, name in ((DRIVE_STATUS, "DriveStatus"), (HOPPER_SENSORS, "HopperSensors")):
        received = [f.data for f in controller.of(fid)]
        assert len(received) == cs["accepted"][name] > 0
        assert is_contiguous_run(received, [f.data for f in plant.of(fid)]), name
    assert (
        ps["accepted"]["ControllerStatus"]
        == cs["sent"]["ControllerStatus"]
        == len(plant.of(CONTROLLER_STATUS))
    )

    # Timing of DriveCommand as the plant's bus received it.
    arrivals = np.array([f.t for f in got_cmd])
    gaps = np.diff(arrivals)
    latency = arrivals - np.array([f.t for f in sent_cmd])
    figures = {
        "inter_arrival_p50_ms": 1e3 * float(np.percentile(gaps, 50)),
        "inter_arrival_p99_ms": 1e3 * float(np.percentile(gaps, 99)),
        "inter_arrival_max_ms": 1e3 * float(gaps.max()),
        "latency_p50_ms": 1e3 * float(np.percentile(latency, 50)),
        "latency_p99_ms": 1e3 * float(np.percentile(latency, 99)),
        "plant_max_lateness_ms": 1e3 * ps["max_lateness_s"],
        "controller_max_lateness_ms": 1e3 * cs["max_lateness_s"],
    }
    # The grid does not drift: n cycles span n·20 ms (to the jitter of the two end frames).
    span = arrivals[-1] - arrivals[0]
    assert abs(span - (n_cycles - 1) * T_CMD_S) <= timing.switch_slack_s + cs["max_lateness_s"], span

    # The drive as the plant reported it, on the controller's clock (t0: its first command).
    t0 = sent_cmd[0].t
    t_end = sent_cmd[-1].t - t0  # the controller's last command
    status = [(t - t0, s) for t, s in signals_of(plant.of(DRIVE_STATUS))]
    slack = timing.switch_slack_s + ps["max_lateness_s"] + cs["max_lateness_s"]
    assert slack < 0.5 * T_IDLE_S, f"the nodes ran too late ({slack:.2f} s) to check the drive's states"
    ends = [t for t, _ in want[1:]] + [t_end]
    checked = 0
    # The drive's start sequence (fault reset, then DC_RunRequest = 0 for the command timeout
    # plus two cycles) delays the first run request; later ones follow an idle longer than it.
    first_run_s = cs["start_sequence_s"]
    assert first_run_s >= timing.command_timeout_s
    for k, ((start, run), end) in enumerate(zip(want, ends, strict=True)):
        lo, hi = (first_run_s if k == 0 else start) + slack, end - slack
        if hi - lo < 0.1:
            continue  # too short to tell, given the nodes' lateness
        inside = [s for t, s in status if lo <= t <= hi]
        want_n = frames_expected(plant.of(DRIVE_STATUS), hi - lo)
        assert len(inside) >= want_n, (start, end, len(inside), want_n)
        freq = {s["DS_ActualFrequency"] for s in inside}
        states = {s["DS_State"] for s in inside}
        assert freq == ({RUN_HZ} if run else {0.0}), (start, end, freq)
        assert states == ({STATE_RUNNING} if run else {STATE_OFF}), (start, end, states)
        checked += 1
    # One drive start per operation that outlasts the start sequence (the first one only where
    # the sequence ends within it): it went out once each, and the drive took it.
    starts = sum(
        run and end > (first_run_s if k == 0 else start)
        for k, ((start, run), end) in enumerate(zip(want, ends, strict=True))
    )
    assert ps["drive_starts"] == starts, (ps["drive_starts"], ps["refused"])
    assert cs["start_sequences_again"] == 0 and ps["refused"] == {}
    # At least the first operation and the idle (the first operation only where the start
    # sequence leaves it long enough to tell: not with the emulated timing's 2 s timeouts).
    assert checked >= (2 if T_OP_S - first_run_s - 2 * slack >= 0.1 else 1)
    before = [s for t, s in status if t < -slack]
    assert before and {s["DS_ActualFrequency"] for s in before} == {0.0}
    assert {s["DS_FaultCode"] for t, s in status if t <= t_end} == {0}

    # After the controller stopped, the drive tripped on the command timeout, and stays tripped:
    # no earlier than the timeout (less the plant's lateness), no later than the timeout plus a
    # poll tick, a status cycle and the slack.
    tripped = [(t, s) for t, s in status if s["DS_FaultCode"] != 0]
    assert tripped, "the plant never reported a fault after the controller stopped"
    t_trip = tripped[0][0] - t_end
    timeout = timing.command_timeout_s
    low = timeout - ps["max_lateness_s"] - 0.01
    assert low <= t_trip <= timeout + PLANT_POLL_S + T_STATUS_S + slack, t_trip
    assert all(
        s["DS_FaultCode"] == FAULT_COMMAND_TIMEOUT
        and s["DS_State"] == STATE_FAULT
        and s["DS_ActualFrequency"] == 0.0
        for _, s in tripped
    )
    assert [d["code"] for d in ps["drive_faults"]] == [FAULT_COMMAND_TIMEOUT]
    assert ps["drive_state"] == "fault" and ps["drive_fault"] == FAULT_COMMAND_TIMEOUT
    figures["trip_after_last_command_ms"] = 1e3 * t_trip
    # Start-up of each process (launch to its first frame) and what was left of the plant's budget.
    figures["plant_startup_s"] = plant.frames[0].t - plant.launched_at
    figures["controller_startup_s"] = t0 - controller.launched_at
    figures["plant_time_left_s"] = left_s
    return figures


@pytest.mark.slow
def test_plant_and_controller_processes_over_python_can_remote(
    spawn, remote_server, short_schedule, tmp_path
):
    """A full operation/idle cycle and the next start over python-can-remote on loopback."""
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    scenario = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=T_IDLE_S,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )

    def monitor() -> can.BusABC:
        return can.Bus(interface="remote", channel=remote_server, ignore_config=True)

    plant, controller = run_two_nodes(
        spawn, scenario, ["-i", "remote", "-c", remote_server], monitor, tmp_path
    )
    figures = check_two_process_run(plant, controller, TIMING)
    print("two processes over python-can-remote:", json.dumps({k: round(v, 2) for k, v in figures.items()}))


def scheduling_latency(duration_s: float = 1.0, period_s: float = PLANT_POLL_S) -> dict[str, float]:
    """How late this machine wakes a process that sleeps to a 5 ms grid (a node's tick), over 1 s."""
    late = []
    due = time.monotonic()
    end = due + duration_s
    while due < end:
        due += period_s
        time.sleep(max(due - time.monotonic(), 0.0))
        late.append(time.monotonic() - due)
    return {"p99_ms": 1e3 * float(np.percentile(late, 99)), "max_ms": 1e3 * max(late)}


#: What the native 60 ms command timeout leaves for lateness: less one command cycle and a poll tick.
NATIVE_MARGIN_S = NATIVE.command_timeout_s - T_CMD_S - PLANT_POLL_S
#: The largest measured wake-up lateness the native run is tried at: a third of that margin (the
#: two nodes and the server then run beside each other and add their own load).
NATIVE_LATENCY_MAX_S = NATIVE_MARGIN_S / 3


@pytest.mark.slow
def test_the_two_processes_on_the_dbc_native_timeouts_where_the_scheduler_keeps_them(
    spawn, remote_server, short_schedule, tmp_path
):
    """The same run on the DBC's own 60 ms/100 ms timeouts, on a machine whose scheduler keeps them.

    It measures the scheduling latency first: above a third of what the 60 ms leave (35 ms), it
    skips saying so (the same timeouts are held in simulated time by
    test_native_timeouts_in_simulated_time.py); below, it runs and every failure names the latency.
    A failure of a run whose nodes measured themselves more than half that margin late is a skip
    that says so and what failed: the scheduler, not the code, missed the timeout.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    if TIMING is EMULATED:
        pytest.skip("not under emulation (timing in the guest means nothing)")
    latency = scheduling_latency()
    said = (
        f"scheduling latency measured before the run: p99 {latency['p99_ms']:.1f} ms, "
        f"max {latency['max_ms']:.1f} ms"
    )
    if latency["max_ms"] / 1e3 > NATIVE_LATENCY_MAX_S:
        pytest.skip(f"{said}, above {1e3 * NATIVE_LATENCY_MAX_S:.0f} ms: this machine cannot keep 60 ms now")
    scenario = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=T_IDLE_S,
        command_timeout_s=NATIVE.command_timeout_s,
        status_timeout_s=NATIVE.status_timeout_s,
    )

    def monitor() -> can.BusABC:
        return can.Bus(interface="remote", channel=remote_server, ignore_config=True)

    try:
        plant, controller = run_two_nodes(
            spawn, scenario, ["-i", "remote", "-c", remote_server], monitor, tmp_path
        )
    except (AssertionError, pytest.fail.Exception) as exc:
        pytest.fail(f"{exc}\n({said})")
    # The nodes measure their own lateness during the run: where it went past half of what the 60 ms
    # leave, the scheduler did not keep the native timeouts this time, and a failure says nothing of
    # the code (a 1 s measurement before the run cannot promise the next 15 s on a shared machine).
    late_s = max(plant.stats["max_lateness_s"], controller.stats["max_lateness_s"])
    try:
        figures = check_two_process_run(plant, controller, NATIVE)
    except AssertionError as exc:
        lateness = f"the nodes ran up to {1e3 * late_s:.0f} ms late during the run"
        if late_s > NATIVE_MARGIN_S / 2:
            first = str(exc).splitlines()[0][:200]
            pytest.skip(
                f"{lateness}, past {1e3 * NATIVE_MARGIN_S / 2:.0f} ms: the scheduler did not keep 60 ms "
                f"({said}); it failed: {first}"
            )
        pytest.fail(f"{exc}\n({said}; {lateness})")
    print("native timeouts:", said, json.dumps({k: round(v, 2) for k, v in figures.items()}))


#: The adaptive controller scaled to real time: rig A 160 mm with the issue's sensors (noise-free
#: load cells, so that both runs weigh alike), a 4 L volume below the gap (3 kg: it fills to the
#: switch in about 1.5 s and drains in 3 s), 0.5 s ramps, load cells read every 0.25 s and a 2 s
#: flat window: the two learning cycles end by about 15 s, the first adaptive cycle by 19 s.
MASS_RESOLUTION_KG = 0.1
ADAPTIVE_SCALED = {
    "control.mode": "adaptive",
    "sensors.level_probe": False,
    "sensors.level_switches": [0.4],
    "sensors.mass_resolution": f"{MASS_RESOLUTION_KG} kg",
    "hopper.volume_below_gap": "4 L",
    "drive.ramp_up": "0.5 s",
    "drive.ramp_down": "0.5 s",
    "control.load_cell_period": "0.25 s",
    "control.flat_window": "2 s",
}
ADAPTIVE_S = 25.0
T_SENSORS_S = 0.100  # HopperSensors cycle of the DBC


@pytest.mark.slow
def test_the_adaptive_controller_as_two_processes_acts_as_over_the_simulated_can_loop(
    spawn, remote_server, tmp_path
):
    """``pulsectl controller`` (adaptive) against ``pulsectl plant`` over python-can-remote.

    The adaptive controller runs in real time unchanged: against the simulated-time CAN loop of
    the same scenario at every phase its sensor grid may have (20 phases over one HopperSensors
    cycle), the real run

    - alternates run and stop from a run, and starts as many cycles as those runs, give or take
      the one that may fall on either side of the end;
    - runs its first (learning) run as long as they do, within the real-time latency (one
      DriveCommand cycle, the plant's receive tick, the largest DriveCommand delivery delay
      measured on the bus, each node's measured lateness) and one HopperSensors cycle (the
      switch that ends it is read on 0.1 s samples);
    - keeps, on the plant's own account, each run's peak Ψ from the third on within
      psi_max + 0.02 (issue 12's bound; the simulated runs are held to it too);
    - has discharged, as the plant's load cells weigh it at the controller's end, what they
      have at that time, within what moving each decision by the latency and a sensor cycle can
      change (at most the gap's mass flow over that time per decision) and the load cells'
      resolution.

    Why not the same decisions at the same times: the controller learns from switch readings
    on 0.1 s samples, and in real time each frame's own jitter decides on which sample a
    crossing lands; what it learns then moves its later decisions. In simulated time, grids
    4 ms apart move single decisions by up to 0.5 s and change the number of decisions in 25 s
    from 8 to 10, so an envelope of fixed-phase runs cannot hold a real run's decisions (it
    failed in CI); what the test holds it to is what does not depend on that.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    from pulsectl.canbus.loop import CanLoop
    from pulsectl.canbus.simbus import simulated_bus_pair
    from pulsectl.files import dumps_toml
    from pulsectl.scenario.load import apply_overrides, load_scenario
    from pulsectl.simulation.run import Simulation

    raw = load_scenario(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml").raw
    # The timeouts only guard here (the timer test above holds the DBC's native 60/100 ms): a
    # loaded machine that delays one DriveStatus past 100 ms would stop the controller ("drive
    # silent", a run a new user saw fail at load average 3), and the outcomes are the assertion.
    overrides = {
        **ADAPTIVE_SCALED,
        "can.command_timeout": "0.5 s",
        "can.status_timeout": "1 s",
        "can.sensor_timeout": "1 s",
    }
    path = tmp_path / "adaptive_scaled.toml"
    path.write_text(dumps_toml(apply_overrides(raw, overrides)), encoding="utf-8")

    def monitor() -> can.BusABC:
        return can.Bus(interface="remote", channel=remote_server, ignore_config=True)

    plant, controller = run_two_nodes(
        spawn, path, ["-i", "remote", "-c", remote_server], monitor, tmp_path, controller_s=ADAPTIVE_S
    )
    ps, cs = plant.stats, controller.stats
    assert cs["status"] == "until" and ps["status"] == "interrupted"  # the plant: SIGTERM after its trip
    assert sum(ps["rejected"].values()) == 0 and sum(cs["rejected"].values()) == 0
    assert cs["alarm"] == "none" and cs["sensors_stale_at_s"] == [], cs["reason"]
    assert cs["stop_reason_name"] == "none", cs["reason"]
    sent, arrived = controller.of(DRIVE_COMMAND), plant.of(DRIVE_COMMAND)
    assert [f.data for f in arrived] == [f.data for f in sent]
    delivery_s = max(max(b.t - a.t for a, b in zip(sent, arrived, strict=True)), 0.0)
    # What delays a frame or a decision in real time against simulated time: the controller's
    # tick, the plant's receive tick, the bus's delivery, each node's lateness.
    latency = T_CMD_S + PLANT_POLL_S + delivery_s + ps["max_lateness_s"] + cs["max_lateness_s"]

    sims = []
    for offset_s in np.linspace(0.0, T_SENSORS_S, 20, endpoint=False):
        with simulated_bus_pair() as pair:
            loop = CanLoop(pair, plant_offset_s=offset_s)
            run = Simulation(load_scenario(path), until_s=ADAPTIVE_S, loop=loop)
            result = run.run()
        assert run.controller.alarm == "none"
        summary = result.summary | {"trace": result.trace}
        sims.append((loop.controller_node.decisions, summary, run.plant.run_peaks_psi()))
    psi_bound = sims[0][1]["psi_max"] + 0.02
    gap_flow_kg_s = sims[0][1]["design"]["gap_mass_flow_kg_s"]

    got = [(d["t_s"], d["run"]) for d in cs["decisions"]]
    assert [r for _, r in got] == [k % 2 == 0 for k in range(len(got))], got
    counts = [s["cycles"] for _, s, _ in sims]
    assert min(counts) >= 4  # the two learning cycles and adaptive ones
    assert min(counts) - 1 <= cs["cycles"] <= max(counts) + 1, (cs["cycles"], counts)

    first_run = got[1][0] - got[0][0]
    sim_first = [want[1][0] - want[0][0] for want, _, _ in sims]
    slack = latency + T_SENSORS_S
    assert min(sim_first) - slack <= first_run <= max(sim_first) + slack, (first_run, sim_first, slack)

    for _, _, peaks in sims:
        assert max(peaks[2:]) <= psi_bound, peaks
    peaks = ps["cycle_peak_psi"]
    assert len(peaks) == ps["drive_starts"] >= 4
    assert max(peaks[2:]) <= psi_bound, peaks
    assert ps["max_psi"] == pytest.approx(max(peaks), abs=1e-12)

    # Discharged so far, as the plant's load cells weigh it (silo and volume: what has not left),
    # at the last HopperSensors before the controller's end, against the simulated runs then.
    t0 = sent[0].t  # the controller's t = 0 on the wall clock (its first command)
    weighed = [(t - t0, sig["HS_LoadCellMass"]) for t, sig in signals_of(plant.of(HOPPER_SENSORS))]
    at_s, mass_kg = [(t, m) for t, m in weighed if t <= ADAPTIVE_S][-1]
    real_kg = sims[0][1]["initial_mass_kg"] - mass_kg
    discharged = [float(np.interp(at_s, s["trace"]["t_s"], s["trace"]["discharged_kg"])) for _, s, _ in sims]
    moved_kg = len(got) * slack * gap_flow_kg_s + MASS_RESOLUTION_KG / 2
    print(
        f"adaptive, two processes: {cs['cycles']} cycles (simulated {min(counts)}-{max(counts)}); "
        f"first run {first_run:.3f} s (simulated {min(sim_first):.3f}-{max(sim_first):.3f} s, slack "
        f"{slack:.3f} s); peak Ψ from the third run {max(peaks[2:]):.3f} (bound {psi_bound:.2f}); "
        f"discharged at {at_s:.2f} s {real_kg:.2f} kg (simulated {min(discharged):.2f}-"
        f"{max(discharged):.2f} kg, ± {moved_kg:.2f} kg)"
    )
    assert min(discharged) - moved_kg <= real_kg <= max(discharged) + moved_kg


def vcan0_available() -> bool:
    if not Path("/sys/class/net/vcan0").exists() or not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
    except OSError:
        return False
    return True


@pytest.mark.slow
@pytest.mark.socketcan
@pytest.mark.skipif(not vcan0_available(), reason="no vcan0 SocketCAN interface here")
def test_plant_and_controller_processes_over_socketcan(spawn, short_schedule, tmp_path):
    """The same two-process run over real SocketCAN (``vcan0``), as in the QEMU guest."""
    scenario = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=T_IDLE_S,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )

    def monitor() -> can.BusABC:
        return can.Bus(interface="socketcan", channel="vcan0", ignore_config=True)

    plant, controller = run_two_nodes(spawn, scenario, ["-i", "socketcan", "-c", "vcan0"], monitor, tmp_path)
    figures = check_two_process_run(plant, controller, TIMING)
    print("two processes over SocketCAN vcan0:", json.dumps({k: round(v, 2) for k, v in figures.items()}))


#: The CiA 402 pair: the drive's node id, its COB-IDs, the master's heartbeat.
DRIVE_NODE = 5
HEARTBEAT_DRIVE, TPDO1, RPDO1, EMCY_DRIVE, HEARTBEAT_MASTER = 0x705, 0x185, 0x205, 0x085, 0x701
CIA402_ARGS = {
    "plant": ["--profile", "cia402", "--node-id", str(DRIVE_NODE)],
    "controller": ["--profile", "cia402", "--drive-node-id", str(DRIVE_NODE)],
}
RUN_RPM = 1500  # 25 Hz × 60
HEARTBEAT_ERROR = 0x8130  # EMCY / 0x603F: the drive lost the master's heartbeat (CiA 301)


def check_cia402_run(plant: NodeRun, controller: NodeRun, timing: Timing) -> dict[str, float]:
    """What the CiA 402 pair must show: the master's boot, exact decisions, the drive following
    them in TPDO1, every RPDO1 received, and the drive's 0x6007 fault once the master is gone."""
    ps, cs = plant.stats, controller.stats
    assert cs["status"] == "until" and ps["status"] == "interrupted"  # the plant: SIGTERM after its trip
    assert ps["rejected"] == {} and cs["rejected"] == {}, (ps["rejected"], cs["rejected"])
    assert cs["boot"] == "done" and cs["stop_reason_name"] == "none", (cs["boot"], cs["reason"])
    got = [(d["t_s"], d["run"]) for d in cs["decisions"]]
    want = expected_decisions(CONTROLLER_S)
    assert [r for _, r in got] == [r for _, r in want], (got, cs["reason"], tail(controller.stderr))
    np.testing.assert_allclose([t for t, _ in got], [t for t, _ in want], atol=1e-6)
    assert cs["cycles"] == 2 and cs["phase"] == "operation"
    # Every RPDO1 the master sent reached the drive, in order; the SDO exchange was whole.
    sent_rpdo = [f.data for f in controller.of(RPDO1)]
    assert sent_rpdo and cs["sent"]["rpdo1"] == len(sent_rpdo) == ps["accepted"]["rpdo1"]
    assert [f.data for f in plant.of(RPDO1)] == sent_rpdo
    assert (
        cs["sent"]["sdo_rx"] == ps["accepted"]["sdo_rx"] == ps["sent"]["sdo_tx"] == cs["accepted"]["sdo_tx"]
    )
    # The drive as TPDO1 reported it, on the master's clock (t0: its first heartbeat, at env time 0).
    t0 = controller.of(HEARTBEAT_MASTER)[0].t
    t_end = controller.of(HEARTBEAT_MASTER)[-1].t - t0
    status = [(f.t - t0, *struct.unpack("<Hhh", f.data)) for f in plant.of(TPDO1)]
    slack = timing.switch_slack_s + cs["max_lateness_s"] + 2 * 0.02  # and a TPDO1 and an RPDO1 cycle
    boot = cs["start_sequence_s"]
    ends = [t for t, _ in want[1:]] + [t_end]
    checked = 0
    for k, ((start, run), end) in enumerate(zip(want, ends, strict=True)):
        lo, hi = (boot if k == 0 else start) + slack, end - slack
        if hi - lo < 0.1:
            continue
        inside = [(sw, v) for t, sw, v, _ in status if lo <= t <= hi]
        want_n = frames_expected(plant.of(TPDO1), hi - lo)
        assert len(inside) >= want_n, (start, end, len(inside), want_n)
        assert {v for _, v in inside} == ({RUN_RPM} if run else {0}), (start, end)
        assert {sw & 0x6F for sw, _ in inside} == {0x27}  # operation enabled throughout
        checked += 1
    assert checked >= (2 if T_OP_S - boot - 2 * slack >= 0.1 else 1)
    # The master gone, the drive lost its heartbeat and its RPDO1 (both deadlines are the command
    # timeout; whichever passes first, a master silent as a whole is a heartbeat error): reaction 1
    # of 0x6007, an EMCY, latched.
    codes = [d["code"] for d in ps["drive_faults"]]
    assert codes == [HEARTBEAT_ERROR], [hex(c) for c in codes]
    assert ps["power_state"] == "fault" and ps["error_code"] == codes[0] and ps["frequency_hz"] == 0.0
    emcy = [struct.unpack_from("<HB", f.data) for f in plant.of(EMCY_DRIVE)]
    assert emcy == [(codes[0], 0x11)]
    t_trip = plant.of(EMCY_DRIVE)[0].t - t0 - t_end
    consumer_s = timing.command_timeout_s
    # A tick of the drive may come late beyond what it measured (a second under emulation).
    late_s = timing.tick_late_s
    assert consumer_s - 0.02 <= t_trip <= consumer_s + slack + ps["max_lateness_s"] + late_s, t_trip
    tpdo = np.diff([f.t for f in controller.of(TPDO1)])
    figures = {
        "boot_s": boot,
        "tpdo1_inter_arrival_p50_ms": 1e3 * float(np.percentile(tpdo, 50)),
        "tpdo1_inter_arrival_p99_ms": 1e3 * float(np.percentile(tpdo, 99)),
        "trip_after_last_heartbeat_ms": 1e3 * t_trip,
        "controller_max_lateness_ms": 1e3 * cs["max_lateness_s"],
    }
    return figures


def run_cia402_pair(spawn, short_schedule, tmp_path, bus_args, monitor) -> dict[str, float]:
    scenario = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=T_IDLE_S,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )
    plant, controller = run_two_nodes(
        spawn,
        scenario,
        bus_args,
        monitor,
        tmp_path,
        profile_args=CIA402_ARGS,
        first_frame_id=HEARTBEAT_DRIVE,
        tripped=cia402_tripped,
    )
    return check_cia402_run(plant, controller, TIMING)


@pytest.mark.slow
def test_the_cia402_drive_and_its_master_as_processes_over_python_can_remote(
    spawn, remote_server, short_schedule, tmp_path
):
    """``plant --profile cia402`` and ``controller --profile cia402``: boot, a full cycle, heartbeat loss."""
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")

    def monitor() -> can.BusABC:
        return can.Bus(interface="remote", channel=remote_server, ignore_config=True)

    figures = run_cia402_pair(spawn, short_schedule, tmp_path, ["-i", "remote", "-c", remote_server], monitor)
    print("CiA 402 pair over python-can-remote:", json.dumps({k: round(v, 3) for k, v in figures.items()}))


@pytest.mark.slow
@pytest.mark.socketcan
@pytest.mark.skipif(not vcan0_available(), reason="no vcan0 SocketCAN interface here")
def test_the_cia402_drive_and_its_master_as_processes_over_socketcan(spawn, short_schedule, tmp_path):
    """The same CiA 402 pair over real SocketCAN (``vcan0``), as in the QEMU guest."""

    def monitor() -> can.BusABC:
        return can.Bus(interface="socketcan", channel="vcan0", ignore_config=True)

    figures = run_cia402_pair(spawn, short_schedule, tmp_path, ["-i", "socketcan", "-c", "vcan0"], monitor)
    print("CiA 402 pair over SocketCAN vcan0:", json.dumps({k: round(v, 3) for k, v in figures.items()}))


#: The three-client test: a level-mode controller, the sensors played by the test.
SENSORS_ON_S = 2.0  # how long after the controller's first command the test's sensor frames go on
#: The controller's run: the sensors' 2 s, their timeout, and time to see the drive stopped.
CONTROLLER_LEVEL_S = SENSORS_ON_S + TIMING.sensor_timeout_s + 3.0


def level_scenario(short_schedule, tmp_path: Path) -> Path:
    base = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=T_IDLE_S,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    ).read_text(encoding="utf-8")
    assert 'mode = "schedule"' in base
    text = base.replace('mode = "schedule"', 'mode = "level"')
    text += f'sensor_timeout = "{TIMING.sensor_timeout_s} s"\n'
    path = tmp_path / "level.toml"
    path.write_text(text, encoding="utf-8")
    return path


def command_frame(codec, *, run: int, reset: int, counter: int | None = None, **flags) -> can.Message:
    """A DriveCommand with a valid payload and CRC; ``flags`` set the frame's format."""
    fid, data = codec.encode(
        "DriveCommand", counter=counter, DC_RunRequest=run, DC_FaultReset=reset, DC_TargetFrequency=RUN_HZ
    )
    kw = {"is_extended_id": False, **flags}
    if kw.get("is_remote_frame"):
        return can.Message(arbitration_id=fid, dlc=len(data), **kw)
    return can.Message(arbitration_id=fid, data=data, **kw)


@pytest.mark.slow
def test_a_faulty_third_node_never_starts_the_drive_and_a_blind_controller_stops(
    spawn, remote_server, short_schedule, tmp_path
):
    """Three clients of python-can-remote: ``pulsectl plant``, the test (a faulty node, then the
    hopper sensors) and a level-mode ``pulsectl controller``.

    1. The test sends 0x101 commands with RunRequest = 1, valid payload and CRC, in every other
       frame format (29-bit, CAN FD, remote, error): the plant counts each as ``wrong_format``.
    2. It arms the drive with valid commands (RunRequest = 0) and falls silent: the drive trips
       on the command timeout (the test waits until a DriveStatus says so, however late the plant
       runs). It replays a recorded FaultReset = 1 + RunRequest = 1 pair: the drive stays latched
       (ten more DriveStatus frames say so). Up to here the drive never ran.
    3. The controller starts, resets the fault and sends the start sequence: the drive runs (the
       only start of the run). The test's sensor frames stop 2 s after the controller's first
       command: the controller stops the drive within the sensor timeout and says why.
    """
    from pulsectl.canbus.codec import MessageCodec

    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    if TIMING is EMULATED:
        pytest.skip("not under emulation (the emulated guest runs the SocketCAN tests)")
    scenario = level_scenario(short_schedule, tmp_path)
    env = node_env()
    bus_args = ["-i", "remote", "-c", remote_server]
    kinds = ("blf", "json", "stderr")
    files = {n: {k: tmp_path / f"{n}3.{k}" for k in kinds} for n in ("plant", "controller")}

    def start(name: str, duration: str, *extra: str) -> subprocess.Popen:
        argv = [sys.executable, "-m", "pulsectl", name, str(scenario), *bus_args, *extra]
        argv += ["--duration", duration, "--json", "--can-log", str(files[name]["blf"])]
        with files[name]["json"].open("wb") as out, files[name]["stderr"].open("wb") as err:
            return spawn(argv, stdout=out, stderr=err, env=env)

    # The plant sends no HopperSensors of its own: the test plays the sensors.
    plant = start("plant", "300 s", "--fault", "HopperSensors:drop")
    bus = can.Bus(interface="remote", channel=remote_server, ignore_config=True)
    codec = MessageCodec()
    sent_format = 0
    try:
        wait_for_first(bus, DRIVE_STATUS, plant, files["plant"]["stderr"], max(30.0, 5 * STARTUP_BUDGET_S))
        # 1. Every other frame format, with RunRequest = 1.
        formats = [
            {"is_extended_id": True},
            {"is_fd": True},
            {"is_fd": True, "bitrate_switch": True},
            {"is_extended_id": True, "is_fd": True},
            {"is_remote_frame": True},
            {"is_error_frame": True},
        ]
        for k in range(30):
            bus.send(command_frame(codec, run=1, reset=0, **formats[k % len(formats)]))
            sent_format += 1
            time.sleep(T_CMD_S)
        # 2. Arm, fall silent: the drive trips on the command timeout.
        for _ in range(5):
            bus.send(command_frame(codec, run=0, reset=0))
            time.sleep(T_CMD_S)
        last_counter = (codec._counters["DriveCommand"] - 1) % COUNTER_MODULO
        trip_wait_s = TIMING.command_timeout_s + 60.0
        wait_for_first(
            bus,
            DRIVE_STATUS,
            plant,
            files["plant"]["stderr"],
            trip_wait_s,
            accept=drive_status_tripped,
            what="a tripped DriveStatus after the test fell silent",
        )
        # The replay: two frames recorded in another session, FaultReset = 1 and RunRequest = 1.
        for c in (last_counter + 8, last_counter + 9):
            bus.send(command_frame(codec, run=1, reset=1, counter=c % COUNTER_MODULO))
            time.sleep(T_CMD_S)
        # Ten DriveStatus frames (200 ms of the plant's own cycle) after the replay went out.
        for _ in range(10):
            wait_for_first(bus, DRIVE_STATUS, plant, files["plant"]["stderr"], 60.0)
        attack_end = time.time()
        # 3. The level-mode controller, and the sensors (Ψ = 0.3, between psi_low and psi_high).
        controller = start("controller", f"{CONTROLLER_LEVEL_S} s")
        first_command = silence = None
        next_sensor = time.monotonic()
        deadline = time.monotonic() + 5 * STARTUP_BUDGET_S + CONTROLLER_LEVEL_S + 30.0
        while controller.poll() is None and time.monotonic() < deadline:
            now = time.monotonic()
            if silence is None and now >= next_sensor:
                fid, data = codec.encode(
                    "HopperSensors", HS_LevelSwitches=0, HS_LoadCellMass=1000.0, HS_Level=0.3
                )
                bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                next_sensor += 0.1
                if first_command is not None and now - first_command >= SENSORS_ON_S:
                    silence = time.time()  # that was the last sensor frame
            msg = bus.recv(timeout=0.005)
            if first_command is None and msg is not None and msg.arbitration_id == DRIVE_COMMAND:
                first_command = time.monotonic()
        # The blind controller's run ends in a safe stop (sensors stale): its exit status says so.
        code = controller.wait(timeout=30.0)
        assert code == EXIT_FAULT_STOP, tail(files["controller"]["stderr"].read_text())
        assert silence is not None, "the controller ended before the sensors went silent"
    finally:
        bus.shutdown()
    time.sleep(0.3)
    plant.terminate()  # SIGTERM: the plant writes its statistics and exits 130
    assert plant.wait(timeout=30.0) == 130, tail(files["plant"]["stderr"].read_text())
    ps = json.loads(files["plant"]["json"].read_text())
    cs = json.loads(files["controller"]["json"].read_text())

    # 1. Each frame of another format was rejected as such.
    assert ps["rejected"]["wrong_format"] == sent_format
    # 2. The trip, and the replay refused by the counter check (a jump, then the resync).
    assert ps["rejected"]["counter_jump"] >= 1 and ps["rejected"]["counter_resync"] >= 1
    assert [d["code"] for d in ps["drive_faults"]][:1] == [FAULT_COMMAND_TIMEOUT]
    status = signals_of([f for f in read_blf(files["plant"]["blf"]) if f.id == DRIVE_STATUS])
    before = [s for t, s in status if t < attack_end]
    assert before and {s["DS_ActualFrequency"] for s in before} == {0.0}
    assert before[-1]["DS_State"] == STATE_FAULT  # still latched after the replay
    # 3. The controller's deliberate sequence is the only start; then the blind controller stops.
    assert ps["drive_starts"] == 1 and cs["start_sequences_again"] == 0
    running = [t for t, s in status if s["DS_ActualFrequency"] == RUN_HZ]
    assert running and attack_end < running[0] < silence
    slack = 0.2 + ps["max_lateness_s"] + cs["max_lateness_s"]
    after = [s for t, s in status if t > silence + TIMING.sensor_timeout_s + slack]
    assert after and {s["DS_ActualFrequency"] for s in after} == {0.0}
    assert cs["stop_reason"] == 4 and cs["sensors_stale"] is True and "sensors stale" in cs["reason"]
    assert [d["run"] for d in cs["decisions"]] == [True, False]
    stop_after = next(t for t, s in status if t > silence and s["DS_ActualFrequency"] == 0.0) - silence
    print(
        "three clients:",
        json.dumps({"rejected": ps["rejected"], "refused": ps["refused"], "stop_after_s": stop_after}),
    )


def test_a_node_signalled_twice_still_writes_its_statistics_and_a_whole_log(spawn, remote_server, tmp_path):
    """SIGTERM twice, 2 ms apart (GNU ``timeout`` sends it to the command, then to its group): the
    plant stops on the first, the second is let go, so its statistics and its CAN log are still
    written whole (the second one used to break off the clean-up: no statistics)."""
    scenario = ROOT / "scenarios" / "rig_a_gap160.toml"
    blf, out, err = tmp_path / "plant.blf", tmp_path / "plant.json", tmp_path / "plant.stderr"
    argv = [sys.executable, "-m", "pulsectl", "plant", str(scenario), "-i", "remote", "-c", remote_server]
    argv += ["--duration", "1e9 s", "--json", "--can-log", str(blf)]
    with out.open("wb") as o, err.open("wb") as e:
        plant = spawn(argv, stdout=o, stderr=e, env=node_env())
    monitor = can.Bus(interface="remote", channel=remote_server, ignore_config=True)
    try:
        wait_for_first(monitor, DRIVE_STATUS, plant, err, max(30.0, 5 * STARTUP_BUDGET_S))
    finally:
        monitor.shutdown()
    time.sleep(0.5)
    plant.send_signal(signal.SIGTERM)
    time.sleep(0.002)
    plant.send_signal(signal.SIGTERM)
    assert plant.wait(timeout=30.0) == 130, tail(err.read_text())
    stats = json.loads(out.read_text())
    assert stats["status"] == "interrupted" and stats["node"] == "plant"
    assert "Traceback" not in err.read_text()
    frames = read_blf(blf)
    assert len(frames) > 10 and {f.id for f in frames} >= {DRIVE_STATUS, HOPPER_SENSORS}
    result = subprocess.run(
        [sys.executable, "-m", "pulsectl", "decode", str(blf)], capture_output=True, text=True, env=node_env()
    )
    assert result.returncode == 0 and "warning" not in result.stderr, result.stderr


def test_a_killed_node_leaves_a_can_log_that_decodes_up_to_where_it_stopped(spawn, remote_server, tmp_path):
    """SIGKILL (no clean-up at all) a few seconds into a plant node's run: its BLF holds the frames
    up to about one flush period (1 s) before the kill and decodes (python-can's BLFWriter alone
    left 0 bytes even after 40 s). Oracle: the node sends DriveStatus and HopperSensors every
    20 ms and 100 ms, so 3 s of it is well over 10 frames of both."""
    scenario = ROOT / "scenarios" / "rig_a_gap160.toml"
    blf, out, err = tmp_path / "plant.blf", tmp_path / "plant.json", tmp_path / "plant.stderr"
    argv = [sys.executable, "-m", "pulsectl", "plant", str(scenario), "-i", "remote", "-c", remote_server]
    argv += ["--duration", "1e9 s", "--json", "--can-log", str(blf)]
    with out.open("wb") as o, err.open("wb") as e:
        plant = spawn(argv, stdout=o, stderr=e, env=node_env())
    monitor = can.Bus(interface="remote", channel=remote_server, ignore_config=True)
    try:
        wait_for_first(monitor, DRIVE_STATUS, plant, err, max(30.0, 5 * STARTUP_BUDGET_S))
    finally:
        monitor.shutdown()
    time.sleep(3.0)
    plant.send_signal(signal.SIGKILL)
    assert plant.wait(timeout=30.0) == -signal.SIGKILL
    frames = read_blf(blf)
    ids = [f.id for f in frames]
    assert ids.count(DRIVE_STATUS) > 10 and ids.count(HOPPER_SENSORS) > 10
    result = subprocess.run(
        [sys.executable, "-m", "pulsectl", "decode", str(blf)], capture_output=True, text=True, env=node_env()
    )
    # It decodes, saying the header was never completed (a killed logger cannot write it).
    assert result.returncode == 0 and result.stdout.count("DriveStatus") > 10, result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_a_drive_that_runs_on_after_a_stop_as_processes_is_alarmed_and_stop_goes_on(
    spawn, remote_server, short_schedule, tmp_path
):
    """Issue 19.2 once as processes over python-can-remote: ``pulsectl plant --fault drive:no_stop``
    (the drive keeps its speed when told to stop) and a schedule ``pulsectl controller``. At the
    first stop (after t_op) the drive runs on; the controller alarms ``drive_not_stopping``, keeps
    commanding stop and ends in a safe stop (exit 3). Oracle: the drive's own status frames (it ran
    on at 25 Hz after the last run request) and the guard's bound (ramp-down 0 s, a status period,
    the margin), with the nodes' lateness as slack."""
    from pulsectl.control.guard import GuardSettings

    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    scenario = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=T_IDLE_S,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )
    env = node_env()
    bus_args = ["-i", "remote", "-c", remote_server]
    kinds = ("blf", "json", "stderr")
    files = {n: {k: tmp_path / f"{n}.{k}" for k in kinds} for n in ("plant", "controller")}

    def start(name: str, duration: str, *extra: str) -> subprocess.Popen:
        argv = [sys.executable, "-m", "pulsectl", name, str(scenario), *bus_args, *extra]
        argv += ["--duration", duration, "--json", "--can-log", str(files[name]["blf"])]
        with files[name]["json"].open("wb") as out, files[name]["stderr"].open("wb") as err:
            return spawn(argv, stdout=out, stderr=err, env=env)

    plant = start("plant", "300 s", "--fault", "drive:no_stop")
    bus = can.Bus(interface="remote", channel=remote_server, ignore_config=True)
    try:
        wait_for_first(bus, DRIVE_STATUS, plant, files["plant"]["stderr"], max(30.0, 5 * STARTUP_BUDGET_S))
    finally:
        bus.shutdown()
    controller = start("controller", f"{T_OP_S + T_IDLE_S + 3.0} s")
    code = controller.wait(timeout=5 * STARTUP_BUDGET_S + T_OP_S + T_IDLE_S + 60.0)
    assert code == EXIT_FAULT_STOP, tail(files["controller"]["stderr"].read_text())
    assert "safe stop: stop reason drive_disobeys" in files["controller"]["stderr"].read_text()
    plant.terminate()
    assert plant.wait(timeout=30.0) == 130, tail(files["plant"]["stderr"].read_text())
    cs = json.loads(files["controller"]["json"].read_text())
    ps = json.loads(files["plant"]["json"].read_text())
    assert cs["alarm"] == "drive_not_stopping" and cs["stop_reason_name"] == "drive_disobeys"
    assert "drive not stopping" in cs["reason"]
    # The controller's wire: run, then stop, and never run again after the stop.
    commands = signals_of([f for f in read_blf(files["controller"]["blf"]) if f.id == DRIVE_COMMAND])
    runs = [t for t, s in commands if s["DC_RunRequest"] == 1]
    t_stop = next(t for t, s in commands if t > runs[0] and s["DC_RunRequest"] == 0)
    assert all(s["DC_RunRequest"] == 0 for t, s in commands if t >= t_stop)
    # The drive ran on: its status after the stop still says 25 Hz, up to the end of the controller.
    status = signals_of([f for f in read_blf(files["plant"]["blf"]) if f.id == DRIVE_STATUS])
    bound = GuardSettings(status_period_s=T_STATUS_S).stop_bound_s
    slack = 0.2 + ps["max_lateness_s"] + cs["max_lateness_s"]
    later = [s for t, s in status if t_stop + bound + slack < t < commands[-1][0]]
    assert later and {s["DS_ActualFrequency"] for s in later} == {RUN_HZ}
    # The alarm on ControllerStatus, within the bound after the stop (plus a cycle and the slack).
    alarm = cantools.database.load_string(dbc_text(), database_format="dbc")
    choices = alarm.get_message_by_name("ControllerStatus").get_signal_by_name("CS_Alarm").choices
    code_of = {str(v): k for k, v in choices.items()}
    cstatus = signals_of([f for f in read_blf(files["controller"]["blf"]) if f.id == CONTROLLER_STATUS])
    t_alarm = next(t for t, s in cstatus if s["CS_Alarm"] == code_of["drive_not_stopping"])
    assert t_stop <= t_alarm <= t_stop + bound + T_STATUS_S + 0.1 + slack, (t_alarm - t_stop, bound)


# -- Issue 19 as processes: a third node on the CiA 402 bus (NMT, SDO, forged RPDO1) ---------------
#: The drive's tick (the reaction of 0x6007 comes at the next one) and its TPDO1 period, from its EDS.
CIA402_TICK_S = 0.01
NMT_LEFT_ERROR = 0x8100  # 0x603F / EMCY: the drive left NMT operational while operation was enabled
SDO_ABORT_TOO_HIGH, SDO_ABORT_TOO_LOW = 0x06090031, 0x06090032
#: The forged RPDO1's target velocity: a speed the master never commands (it sends 1500 or 0).
FORGED_RPM = RUN_RPM - 1


def cia402_od():
    import canopen

    from pulsectl.canbus.canopen import eds_path

    return canopen.objectdictionary.import_od(eds_path(), DRIVE_NODE)


def tpdo1_period_s() -> float:
    return cia402_od()[0x1800][5].default / 1000.0


class Cia402Pair:
    """``plant --profile cia402`` (300 s at most, stopped by the test) and ``controller --profile cia402``
    (``controller_s``), started as ``run_two_nodes`` does, with a third end (``bus``) of the test."""

    def __init__(self, spawn, remote_server: str, scenario: Path, tmp_path: Path, controller_s: float):
        self.files = {
            n: {k: tmp_path / f"{n}.{k}" for k in ("blf", "json", "stderr")} for n in ("plant", "controller")
        }
        self.spawn, self.scenario, self.remote = spawn, scenario, remote_server
        self.plant = self._start("plant", 300.0)
        self.bus = can.Bus(interface="remote", channel=remote_server, ignore_config=True)
        wait_for_first(
            self.bus,
            HEARTBEAT_DRIVE,
            self.plant,
            self.files["plant"]["stderr"],
            max(30.0, 5 * STARTUP_BUDGET_S),
        )
        self.controller_s = controller_s
        self.controller = self._start("controller", controller_s)

    def _start(self, name: str, duration_s: float) -> subprocess.Popen:
        f = self.files[name]
        argv = [sys.executable, "-m", "pulsectl", name, str(self.scenario), "-i", "remote", "-c", self.remote]
        argv += [*CIA402_ARGS[name], "--duration", f"{duration_s} s", "--json", "--can-log", str(f["blf"])]
        with f["json"].open("wb") as out, f["stderr"].open("wb") as err:
            return self.spawn(argv, stdout=out, stderr=err, env=node_env())

    def wait_tpdo1(self, accept: Callable[[int, int], bool], what: str) -> float:
        """The time.time() of the first TPDO1 (statusword, rpm) for which ``accept`` holds."""
        deadline = time.monotonic() + 5 * STARTUP_BUDGET_S + 30.0
        while time.monotonic() < deadline:
            if self.controller.poll() is not None:
                pytest.fail(
                    f"pulsectl controller exited with {self.controller.returncode} before {what}:\n"
                    f"{tail(self.files['controller']['stderr'].read_text())}"
                )
            msg = self.bus.recv(timeout=0.2)
            if msg is not None and msg.arbitration_id == TPDO1 and len(msg.data) == 6:
                sw, rpm, _ = struct.unpack("<Hhh", msg.data)
                if accept(sw, rpm):
                    return time.time()
        pytest.fail(
            f"no TPDO1 with {what} within {5 * STARTUP_BUDGET_S + 30.0:.0f} s (PULSECTL_TEST_STARTUP_S)"
        )

    def sdo_client(self):
        """A third node's SDO client of the drive (canopen's, blocking), on its own bus end."""
        import canopen

        network = canopen.Network()
        network.connect(interface="remote", channel=self.remote, ignore_config=True)
        node = canopen.RemoteNode(DRIVE_NODE, cia402_od())
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0 + TIMING.tick_late_s  # a loaded drive answers late
        return network, node

    def finish(self) -> tuple[int, NodeRun, NodeRun]:
        """Wait for the controller's end; SIGTERM the plant; (controller's exit status, plant, controller)."""
        budget_s = 5 * STARTUP_BUDGET_S + self.controller_s + 60.0
        try:
            code = self.controller.wait(timeout=budget_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"pulsectl controller did not end within {budget_s:.0f} s")
        finally:
            self.bus.shutdown()
        time.sleep(0.3)
        self.plant.terminate()
        plant_code = self.plant.wait(timeout=60.0)
        assert plant_code == 130, tail(self.files["plant"]["stderr"].read_text())
        runs = []
        for name in ("plant", "controller"):
            f = self.files[name]
            stats = json.loads(f["json"].read_text())
            runs.append(NodeRun(0, stats, f["stderr"].read_text(), read_blf(f["blf"]), 0.0))
        return code, runs[0], runs[1]


def cia402_long_run(short_schedule) -> Path:
    """The pair's scenario with one long operation (the drive runs through the test's window)."""
    return short_schedule(
        t_op_s=600.0,
        t_idle_s=T_IDLE_S,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )


#: How long the master runs in the tests of a third node: its boot (~1.5 s), the drive at speed,
#: the third node's act, and seconds of the master sending on after it.
THIRD_NODE_CONTROLLER_S = 10.0


def operation_enabled_at_speed(sw: int, rpm: int) -> bool:
    return sw & 0x6F == 0x27 and rpm == RUN_RPM


@pytest.mark.slow
@pytest.mark.parametrize("command", [0x80, 0x82], ids=["enter-pre-operational", "reset-communication"])
def test_nmt_from_a_third_node_stops_the_running_cia402_drive_as_processes(
    spawn, remote_server, short_schedule, tmp_path, command
):
    """Issue 19.1 as processes: the CiA 402 drive runs at 1500 rpm under its master; a third node sends
    NMT "enter pre-operational" (0x80) or "reset communication" (0x82) to it. The drive no longer takes
    RPDOs (the master's "shutdown" cannot reach it) and must stop by the reaction of 0x6007 the master
    set (1, fault), and stay stopped while the master sends on.

    Oracle: the drive's own velocity actual 0x6044 and statusword 0x6041, read by the third node over
    SDO (served in pre-operational; no TPDO goes out there) every 0.1 s until the master's end. Bound:
    the reaction at the drive's next tick, then the ramp down by the quick-stop deceleration 0x604A
    where faster than the scenario's ramp-down (0 s here), plus a tick of the drive that may come
    TIMING.tick_late_s late on a loaded machine and the lateness it measured. Each reading is taken
    at the time its request went out or later, so a reading after the bound must say 0 rpm.
    The master stops as in simulated time (test_canopen_master.py): drive_fault or drive_silent, exit 3.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    od = cia402_od()
    from pulsectl.scenario.load import load_scenario

    scenario = cia402_long_run(short_schedule)
    quick_s = RUN_RPM * od[0x604A][2].default / od[0x604A][1].default
    stop_s = min(load_scenario(scenario).drive.ramp_down_s, quick_s)  # a reaction ramps by 0x604A if faster
    pair = Cia402Pair(spawn, remote_server, scenario, tmp_path, THIRD_NODE_CONTROLLER_S)
    network = None
    readings: list[tuple[float, int, int]] = []
    try:
        t_running = pair.wait_tpdo1(operation_enabled_at_speed, "operation enabled at 1500 rpm")
        t_nmt = time.time()
        pair.bus.send(can.Message(arbitration_id=0x000, data=[command, DRIVE_NODE], is_extended_id=False))
        network, node = pair.sdo_client()
        while pair.controller.poll() is None:
            t_ask = time.time()
            rpm = struct.unpack("<h", node.sdo.upload(0x6044, 0))[0]
            sw = struct.unpack("<H", node.sdo.upload(0x6041, 0))[0]
            readings.append((t_ask - t_nmt, rpm, sw))
            time.sleep(0.1)
    finally:
        if network is not None:
            network.disconnect()
    code, plant, controller = pair.finish()
    ps, cs = plant.stats, controller.stats
    bound_s = CIA402_TICK_S + stop_s + TIMING.tick_late_s + ps["max_lateness_s"]
    after = [(t, rpm, sw) for t, rpm, sw in readings if t > bound_s]
    # Not vacuous: the drive ran just before the frame, and the readings go on well past the bound.
    assert t_nmt - t_running < 1.0, f"the NMT frame went out {t_nmt - t_running:.2f} s after the drive ran"
    assert len(after) >= 10, (
        f"only {len(after)} readings past the bound {bound_s:.2f} s before the master's end: the machine "
        f"took too long (raise THIRD_NODE_CONTROLLER_S)"
    )
    running = [(round(t, 3), rpm) for t, rpm, _ in after if rpm != 0]
    assert running == [], (
        f"NMT 0x{command:02X}: the drive still ran past {bound_s:.2f} s (next tick {CIA402_TICK_S} s, "
        f"ramp {stop_s:.3f} s, a late tick {TIMING.tick_late_s} s, its lateness {ps['max_lateness_s']:.3f} s)"
        f": {running[:5]}"
    )
    # The reaction of 0x6007 = 1: the fault state (statusword 0x4F mask 0x08), latched to the end.
    assert {sw & 0x4F for _, _, sw in after} == {0x08}, sorted({hex(sw) for _, _, sw in after})
    assert [d["code"] for d in ps["drive_faults"]] == [NMT_LEFT_ERROR], ps["drive_faults"]
    assert ps["nmt_state"] == "PRE-OPERATIONAL" and ps["power_state"] == "fault"
    assert ps["frequency_hz"] == 0.0 and ps["error_code"] == NMT_LEFT_ERROR
    emcy = [struct.unpack_from("<H", f.data)[0] for f in plant.of(EMCY_DRIVE)]
    assert emcy == [NMT_LEFT_ERROR], [hex(c) for c in emcy]
    # The master sent on (RPDO1 every cycle until its end), every one reached the drive, and the
    # drive refused each that came after the NMT frame (in its own log's order) as not operational.
    sent_after = [f for f in controller.of(RPDO1) if f.t > t_nmt + bound_s]
    assert len(sent_after) >= frames_expected(controller.of(RPDO1), readings[-1][0] - bound_s)
    assert cs["sent"]["rpdo1"] == ps["accepted"]["rpdo1"]
    k_nmt = next(
        k for k, f in enumerate(plant.frames) if f.id == 0 and f.data == bytes([command, DRIVE_NODE])
    )
    late_rpdo = sum(f.id == RPDO1 for f in plant.frames[k_nmt:])
    # The drive's last TPDO1 before the NMT frame (its own log's order): operation enabled at speed.
    last = next(f for f in reversed(plant.frames[:k_nmt]) if f.id == TPDO1)
    assert operation_enabled_at_speed(*struct.unpack_from("<Hh", last.data)), last.data.hex()
    assert ps["rejected"] == {"pdo_not_operational": late_rpdo} and late_rpdo >= len(sent_after)
    # The master stopped as in simulated time, with its reason, and its run ends in a safe stop.
    assert cs["stop_reason_name"] in ("drive_fault", "drive_silent"), cs["reason"]
    assert code == EXIT_FAULT_STOP, tail(controller.stderr)
    assert f"safe stop: stop reason {cs['stop_reason_name']}" in controller.stderr
    print(
        f"NMT 0x{command:02X} as processes: {len(readings)} SDO readings, last at {readings[-1][0]:.1f} s, "
        f"bound {bound_s:.2f} s, master: {cs['reason']}"
    )


@pytest.mark.slow
def test_sdo_writes_that_would_switch_off_every_stop_are_refused_as_processes(
    spawn, remote_server, short_schedule, tmp_path
):
    """Issue 19.3 as processes: while the CiA 402 drive runs, a third node writes over SDO the
    deceleration 0x6049 of 1 rpm per 65535 s (a stop that never ends) and the abort connection option
    0x6007 = 0 (no reaction to a lost master). The drive refuses each with the abort code of CiA 301
    (below LowLimit, above HighLimit of its EDS), reads back what the master set, and the master's
    scheduled stop still ends: TPDO1 says 0 rpm within the deceleration the drive holds (read back),
    a tick, a TPDO1 period and the nodes' lateness after the master's first RPDO1 that commands it.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    from canopen.sdo import SdoAbortedError

    from pulsectl.canbus.canopen.drive import ramp_time_s

    scenario = short_schedule(
        t_op_s=6.0,
        t_idle_s=60.0,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )
    pair = Cia402Pair(spawn, remote_server, scenario, tmp_path, 6.0 + 4.0)
    network = None
    refused: dict[tuple[int, int], int] = {}
    try:
        t_running = pair.wait_tpdo1(operation_enabled_at_speed, "operation enabled at 1500 rpm")
        network, node = pair.sdo_client()
        before = {key: node.sdo.upload(*key) for key in ((0x6049, 1), (0x6049, 2), (0x6007, 0))}
        for index, sub, fmt, value in ((0x6049, 1, "<I", 1), (0x6049, 2, "<H", 65535), (0x6007, 0, "<h", 0)):
            try:
                node.sdo.download(index, sub, struct.pack(fmt, value))
            except SdoAbortedError as exc:
                refused[(index, sub)] = exc.code
        after = {key: node.sdo.upload(*key) for key in before}
        t_written = time.time()
    finally:
        if network is not None:
            network.disconnect()
    code, plant, controller = pair.finish()
    ps, cs = plant.stats, controller.stats
    assert refused == {
        (0x6049, 1): SDO_ABORT_TOO_LOW,
        (0x6049, 2): SDO_ABORT_TOO_HIGH,
        (0x6007, 0): SDO_ABORT_TOO_LOW,
    }, {k: hex(v) for k, v in refused.items()}
    assert after == before
    assert struct.unpack("<h", after[(0x6007, 0)])[0] == 1  # the master's: fault
    decel = struct.unpack("<I", after[(0x6049, 1)])[0], struct.unpack("<H", after[(0x6049, 2)])[0]
    # The scheduled stop: the master's first RPDO1 with target 0 after it ran; the drive's TPDO1 then.
    rpdo = [(f.t, *struct.unpack("<Hh", f.data)) for f in controller.of(RPDO1)]
    t_stop = next(t for t, cw, rpm in rpdo if t > t_running and rpm == 0)
    assert t_written < t_stop, f"the writes ended {t_written - t_stop:.2f} s after the stop: too late to tell"
    tpdo = [(f.t, *struct.unpack("<Hhh", f.data)) for f in plant.of(TPDO1)]
    assert any(rpm == RUN_RPM for t, _, rpm, _ in tpdo if t_written < t < t_stop), (
        "not running after the writes"
    )
    bound_s = (
        ramp_time_s(RUN_HZ, *decel)
        + CIA402_TICK_S
        + tpdo1_period_s()
        + TIMING.tick_late_s
        + ps["max_lateness_s"]
        + cs["max_lateness_s"]
    )
    later = [rpm for t, _, rpm, _ in tpdo if t > t_stop + bound_s]
    assert later and set(later) == {0}, (
        f"the drive still ran {bound_s:.2f} s after the stop (ramp {ramp_time_s(RUN_HZ, *decel):.2f} s, "
        f"a tick, a TPDO1 period, a late tick {TIMING.tick_late_s} s and the lateness): {sorted(set(later))}"
    )
    t_zero = next(t for t, _, rpm, _ in tpdo if t > t_stop and rpm == 0)
    assert code == 0 and cs["stop_reason_name"] == "none", tail(controller.stderr)
    assert ps["drive_faults"] == [] and ps["rejected"] == {}
    print(
        f"SDO writes refused: {refused}; stop ended {t_zero - t_stop:.3f} s after it (bound {bound_s:.2f} s)"
    )


@pytest.mark.slow
def test_forged_rpdo1_frames_during_idle_raise_the_masters_alarm_as_processes(
    spawn, remote_server, short_schedule, tmp_path
):
    """Issue 19.2 (CiA 402) as processes: after the scheduled stop, a third node sends RPDO1 (enable
    operation, 1499 rpm: a speed the master never commands, so that every RPDO1 in the logs tells whose
    it is) every 10 ms, beside the master's own. The drive runs on them (CANopen has no
    authentication: what the master can do is see it). The master alarms ``drive_not_stopping``, keeps
    commanding stop (its RPDO1 never asks for speed after the stop), and ends in a safe stop (exit 3,
    ``drive_disobeys``), as test_command_against_actual.py shows in simulated time. Bound of the
    alarm: the drive shows speed in its next TPDO1 and the master judges at its next RPDO cycle
    (2 × 20 ms and 2 drive ticks there), plus the nodes' lateness and a late tick.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    import re

    from pulsectl.canbus.canopen.master import RPDO_CYCLE_S
    from pulsectl.control.guard import GuardSettings

    scenario = short_schedule(
        t_op_s=T_OP_S,
        t_idle_s=60.0,
        command_timeout_s=TIMING.command_timeout_s,
        status_timeout_s=TIMING.status_timeout_s,
    )
    stop_bound_s = GuardSettings(status_period_s=RPDO_CYCLE_S).stop_bound_s  # ramp-down 0 s
    pair = Cia402Pair(spawn, remote_server, scenario, tmp_path, T_OP_S + 8.0)
    forged = 0
    try:
        t_running = pair.wait_tpdo1(operation_enabled_at_speed, "operation enabled at 1500 rpm")
        t_idle = pair.wait_tpdo1(lambda sw, rpm: rpm == 0, "0 rpm after the run (the scheduled stop)")
        time.sleep(stop_bound_s + 0.5)  # well past the guard's stop bound: the drive obeyed
        t_forge = time.time()
        frame = can.Message(
            arbitration_id=RPDO1, data=struct.pack("<Hh", 0x0F, FORGED_RPM), is_extended_id=False
        )
        while pair.controller.poll() is None and time.time() - t_forge < 4.0:
            pair.bus.send(frame)
            forged += 1
            time.sleep(0.01)
    finally:
        t_forge_end = time.time()
    code, plant, controller = pair.finish()
    ps, cs = plant.stats, controller.stats
    assert forged >= 50, f"only {forged} forged frames before the master's end: the machine took too long"
    # Not vacuous: the drive stopped at the scheduled stop, then ran on the forged frames.
    tpdo = [(f.t, struct.unpack("<Hhh", f.data)[1]) for f in plant.of(TPDO1)]
    assert t_running < t_idle < t_forge
    assert {rpm for t, rpm in tpdo if t_idle < t < t_forge} == {0}
    assert any(rpm == FORGED_RPM for t, rpm in tpdo if t_forge < t < t_forge_end), (
        "the forged RPDO1 ran nothing"
    )
    # The master: the alarm and its safe stop, as in simulated time.
    assert cs["alarm"] == "drive_not_stopping" and cs["stop_reason_name"] == "drive_disobeys", cs["reason"]
    assert code == EXIT_FAULT_STOP, tail(controller.stderr)
    assert "safe stop: stop reason drive_disobeys" in controller.stderr
    # When: the reason gives the master's clock (t = 0 at its first heartbeat).
    m = re.search(r"told to stop at ([0-9.]+) s, still at [0-9.]+ Hz after ([0-9.]+) s", cs["reason"])
    assert m, cs["reason"]
    t_alarm = controller.of(HEARTBEAT_MASTER)[0].t + float(m[1]) + float(m[2])
    slack = 0.1 + TIMING.tick_late_s + ps["max_lateness_s"] + cs["max_lateness_s"]
    bound_s = 2 * RPDO_CYCLE_S + 2 * CIA402_TICK_S + slack
    assert t_forge - slack <= t_alarm <= t_forge + bound_s, (
        f"alarm {t_alarm - t_forge:.3f} s after the first forged frame (bound {bound_s:.2f} s: a TPDO1 and "
        f"an RPDO cycle, 2 drive ticks, slack {slack:.2f} s)"
    )
    # It went on commanding stop: none of its RPDO1 after the scheduled stop asks for speed, to its end
    # (its log holds the forged frames it received too: those at FORGED_RPM, the test's).
    rpdo = [(f.t, *struct.unpack("<Hh", f.data)) for f in controller.of(RPDO1)]
    t_stop = next(t for t, _, rpm in rpdo if t > t_running and rpm == 0)
    after = [(cw, rpm) for t, cw, rpm in rpdo if t >= t_stop and rpm != FORGED_RPM]
    assert {rpm for _, rpm in after} == {0}
    assert 0 < sum(rpm == FORGED_RPM for _, _, rpm in rpdo) <= forged
    assert cs["sent"]["rpdo1"] == len(rpdo) - sum(rpm == FORGED_RPM for _, _, rpm in rpdo)
    assert len([1 for t, *_ in rpdo if t > t_alarm]) >= frames_expected(controller.of(RPDO1), 1.0)
    print(f"forged RPDO1: {forged} frames; alarm {t_alarm - t_forge:.3f} s after the first; {cs['reason']}")
