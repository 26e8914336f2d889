"""Benchmark of the CAN layer: codec and node frame rates, real-time transmit error, bus load.

(a) Frame rate per core, against the physical limit of classical CAN at 1 Mbit/s for 8-byte
    standard frames with worst-case bit stuffing, 7,407 frames/s (docs/model.md §8): the codec
    (:class:`pulsectl.canbus.codec.MessageCodec` encode, then check-and-decode on a second codec),
    and a :class:`pulsectl.canbus.nodes.PlantNode` in simulated time on a ``virtual`` bus receiving
    ``DriveCommand`` frames from a feeder and sending its own ``DriveStatus``/``HopperSensors``
    (the feeder's cost is included: a lower bound of the node's rate). The limit is a constant, so
    the rounds here are repeated measurements: ``--repeat`` rounds, the codec's three measurements
    interleaved and each node run paired with its baseline run (:func:`_goals.paired_rounds`),
    printed as min, median and spread. Goal: >= 10x the limit, judged on the median.
(b) In real time on a ``virtual`` bus: a :class:`pulsectl.canbus.nodes.ControllerNode` in a
    :class:`simpy.rt.RealtimeEnvironment` (rig A in ``continuous`` mode, so every command is on
    the 20 ms grid), with the drive's status frames fed by python-can's ``send_periodic``; a
    plain receiving bus in a thread stamps every ``DriveCommand`` on receive. The error of each
    frame against its slot on the schedule (env start + k·20 ms), as sent (the frame's own
    timestamp) and as received: p50/p99/max and the drift (slope of a linear fit of error vs
    time). Goal: p99 <= 2 ms, no drift.
(c) Bus load of the message set at 500 kbit/s from the DBC (lengths and cycle times; a standard
    frame with worst-case stuffing has 47 + 8·DLC + floor((34 + 8·DLC − 1)/4) bits), per message
    and in total, and the same from the frame counts of a simulated-time closed loop over CAN.

Usage::

    python benchmarks/bench_can.py [--minutes 3] [--sim-seconds 600] [--repeat 3] [--profile] [--check-goals]

``--minutes 0.5`` for a quick run of (b). ``--profile`` adds a cProfile of the codec and measured
alternatives for its hot spots (candidates for pulsectl/canbus/codec.py and pulsectl/canbus/e2e.py; the
benchmark only measures them; best of ``--repeat`` runs each). The load average is printed at the
start and after each part. Exit status 0, or 1 with ``--check-goals`` when a goal is missed.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import io
import math
import os
import pstats
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import simpy
import simpy.rt

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, Spread, load_line, paired_rounds, report

from plant_model.plant import HopperPlant
from pulsectl.canbus.codec import MessageCodec
from pulsectl.canbus.e2e import crc8_sae_j1850, frame_crc, protect
from pulsectl.canbus.loop import CanLoop
from pulsectl.canbus.nodes import ControllerNode, PlantNode
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160.toml"

#: Classical CAN, 8-byte standard frames, worst-case stuffing (docs/model.md §8).
LIMIT_1MBIT_FRAMES_S = 7407
GOAL_RATIO = 10.0
GOAL_P99_S = 0.002
BITRATE_LOAD = 500_000

SIGNALS = {
    "DriveCommand": {"DC_RunRequest": 1, "DC_FaultReset": 0, "DC_TargetFrequency": 25.0},
    "DriveStatus": {"DS_State": 2, "DS_ActualFrequency": 25.0, "DS_FaultCode": 0},
    "HopperSensors": {"HS_LevelSwitches": 1, "HS_LoadCellMass": 1234.56, "HS_Level": 0.4321},
    "ControllerStatus": {
        "CS_Mode": 0,
        "CS_Phase": 0,
        "CS_TimeToSwitch": 12.3,
        "CS_CycleCount": 7,
        "CS_StopReason": 0,
        "CS_SensorsStale": 0,
        "CS_Alarm": 0,
    },
}


def frame_bits(dlc: int) -> int:
    """Bits of a standard data frame with worst-case bit stuffing (incl. 3 bits interframe space).

    >>> frame_bits(8), round(1e6 / frame_bits(8))
    (135, 7407)
    """
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def unique_channel() -> str:
    return f"bench-can-{uuid.uuid4().hex[:12]}"


def virtual_bus(channel: str, **kwargs) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, ignore_config=True, **kwargs)


def best_rate(fn, n: int, repeat: int) -> float:
    """Best of ``repeat`` runs of fn(n), in calls per second."""
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - start)
    return n / best


# -- (a) codec and node frame rates ----------------------------------------------------------------


def codec_rates(n: int, repeat: int, codec_cls: type[MessageCodec] = MessageCodec) -> dict[str, Spread]:
    """Frames/s of encode, of check-and-decode, and of both, over the four messages in turn.

    ``repeat`` interleaved rounds of the three; each one's rates over the rounds.
    """
    names = list(SIGNALS)
    tx, rx = codec_cls(), codec_cls()
    # 16 frames per message with the counters 0..15: replayed in a loop, every counter steps by one.
    frames = [tx.encode(names[i % 4], **SIGNALS[names[i % 4]]) for i in range(64)]

    def encode(k: int) -> None:
        enc = tx.encode
        for i in range(k):
            name = names[i & 3]
            enc(name, **SIGNALS[name])

    def receive(k: int) -> None:
        rec = rx.receive
        for i in range(k):
            fid, data = frames[i & 63]
            rec(fid, data, timestamp=0.0)

    pair_tx, pair_rx = codec_cls(), codec_cls()

    def both(k: int) -> None:
        enc, rec = pair_tx.encode, pair_rx.receive
        for i in range(k):
            name = names[i & 3]
            fid, data = enc(name, **SIGNALS[name])
            rec(fid, data, timestamp=0.0)

    def rate(fn, k: int):
        def run() -> float:
            start = time.perf_counter()
            fn(k)
            return k / (time.perf_counter() - start)

        return run

    rates = paired_rounds(
        {"encode": rate(encode, n), "receive": rate(receive, n - n % 64), "encode+receive": rate(both, n)},
        repeat,
    )
    rejected = sum(rx.rejected.values()) + sum(pair_rx.rejected.values())
    if rejected:
        raise RuntimeError(
            f"the codec rejected {rejected} benchmark frames: {rx.rejected + pair_rx.rejected}"
        )
    return rates


def node_rate(
    sim_s: float, command_period_s: float, codec_cls: type[MessageCodec] = MessageCodec, repeat: int = 1
) -> dict:
    """A PlantNode in simulated time fed DriveCommand every ``command_period_s``: frames/s of wall time.

    ``frames_s`` counts the feeder and the virtual bus too; ``node_frames_s`` divides by the wall
    time less that of a baseline run in the same round: the same feeder, and in place of the
    node a process that drains its bus on the node's 5 ms tick. ``repeat`` paired rounds of the
    two; the times and rates are :class:`Spread` over them.
    """
    scenario = load_scenario(SCENARIO)
    codec = MessageCodec()
    payloads = [codec.encode("DriveCommand", **SIGNALS["DriveCommand"]) for _ in range(16)]
    messages = [
        can.Message(arbitration_id=fid, data=data, is_extended_id=False, check=True) for fid, data in payloads
    ]

    def run(with_node: bool):
        channel = unique_channel()
        node_bus = virtual_bus(channel, preserve_timestamps=True)
        feeder_bus = virtual_bus(channel, preserve_timestamps=True)
        try:
            env = simpy.Environment()

            def feeder():
                k = 0
                while True:
                    msg = messages[k & 15]
                    msg.timestamp = env.now
                    feeder_bus.send(msg)
                    k += 1
                    while feeder_bus.recv(timeout=0.0) is not None:  # what the node sent
                        pass
                    yield env.timeout(command_period_s)

            def drain():
                while True:
                    while node_bus.recv(timeout=0.0) is not None:
                        pass
                    yield env.timeout(0.005)

            node = plant = None
            if with_node:
                plant = HopperPlant(env, plant_config(scenario), record=False)
                node = PlantNode(env, plant, node_bus)
                node.codec = codec_cls()
            else:
                env.process(drain())
            env.process(feeder())
            start = time.perf_counter()
            env.run(until=sim_s)
            return time.perf_counter() - start, node, plant
        finally:
            node_bus.shutdown()
            feeder_bus.shutdown()

    frames: list[tuple[int, int]] = []

    def with_node() -> float:
        wall, node, plant = run(True)
        counts = node.codec.counts()
        if sum(counts["rejected"].values()) or plant.fault:
            raise RuntimeError(f"the plant node rejected frames or tripped: {counts}, fault {plant.fault}")
        frames.append((sum(counts["accepted"].values()), sum(node.sent.values())))
        return wall

    times = paired_rounds({"node": with_node, "baseline": lambda: run(False)[0]}, repeat)
    if len(set(frames)) != 1:  # simulated time: every round must see the same frames
        raise RuntimeError(f"the rounds of the plant node saw different frame counts: {frames}")
    received, sent = frames[0]
    walls, bases = times["node"].values, times["baseline"].values
    return {
        "received": received,
        "sent": sent,
        "wall_s": times["node"],
        "baseline_wall_s": times["baseline"],
        "frames_s": Spread(tuple((received + sent) / w for w in walls)),
        "node_frames_s": Spread(
            tuple((received + sent) / max(w - b, 1e-9) for w, b in zip(walls, bases, strict=True))
        ),
        "sim_speed": sim_s / times["node"].median,
    }


# -- profile of the codec and measured alternatives ------------------------------------------------


def crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_TABLE = crc8_table()


def frame_crc_table(data_id: int, payload: bytes) -> int:
    """Candidate for pulsectl.canbus.e2e.frame_crc: CRC-8 SAE J1850 by a 256-entry table, no bytes copies."""
    crc = 0xFF
    table = _TABLE
    crc = table[crc ^ (data_id & 0xFF)]
    crc = table[crc ^ ((data_id >> 8) & 0xFF)]
    for b in payload[1:]:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def profile_codec(n: int) -> None:
    tx, rx = MessageCodec(), MessageCodec()
    names = list(SIGNALS)
    prof = cProfile.Profile()
    prof.enable()
    for i in range(n):
        name = names[i & 3]
        fid, data = tx.encode(name, **SIGNALS[name])
        rx.receive(fid, data, timestamp=0.0)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
    print("\n".join(line for line in out.getvalue().splitlines() if line.strip())[:4000])


def profile_node(sim_s: float) -> None:
    prof = cProfile.Profile()
    prof.enable()
    node_rate(sim_s, 0.0005)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
    print("\n".join(line for line in out.getvalue().splitlines() if line.strip())[:4000])


def alternatives(n: int, repeat: int) -> None:
    """Measured gains of candidate changes to the codec's hot spots (not applied to pulsectl)."""
    codec = MessageCodec()
    fid, data = codec.encode("HopperSensors", **SIGNALS["HopperSensors"])
    for k in range(256):
        assert frame_crc_table(0x201, bytes((0, k, 3, 4, 5, 6, 7))) == frame_crc(
            0x201, bytes((0, k, 3, 4, 5, 6, 7))
        )
    assert crc8_sae_j1850(b"123456789") == 0x4B
    r_crc = best_rate(lambda k: [frame_crc(fid, data) for _ in range(k)], n, repeat)
    r_tab = best_rate(lambda k: [frame_crc_table(fid, data) for _ in range(k)], n, repeat)
    print(f"  frame_crc (crccheck Crc8SaeJ1850.calc):   {r_crc:10,.0f}/s")
    print(f"  frame_crc by a 256-entry table:           {r_tab:10,.0f}/s  ({r_tab / r_crc:.1f}x)")

    msg = codec.message("HopperSensors")
    values = {"HS_CRC": 0, "HS_AliveCounter": 0, **SIGNALS["HopperSensors"]}
    r_strict = best_rate(
        lambda k: [msg.encode(values, scaling=True, strict=True) for _ in range(k)], n, repeat
    )
    r_loose = best_rate(
        lambda k: [msg.encode(values, scaling=True, strict=False) for _ in range(k)], n, repeat
    )
    print(f"  cantools encode strict=True:              {r_strict:10,.0f}/s")
    print(f"  cantools encode strict=False:             {r_loose:10,.0f}/s  ({r_loose / r_strict:.1f}x)")
    r_dec = best_rate(
        lambda k: [msg.decode(data, decode_choices=False, scaling=True) for _ in range(k)], n, repeat
    )
    limits = [(s.name, s.minimum, s.maximum) for s in msg.signals]

    def decode_and_check(k: int) -> None:
        for _ in range(k):
            sig = msg.decode(data, decode_choices=False, scaling=True)
            for name, lo, hi in limits:
                v = sig[name]
                if (lo is not None and v < lo) or (hi is not None and v > hi):
                    break
            {k2: float(v) for k2, v in sig.items()}

    r_dc = best_rate(decode_and_check, n, repeat)
    print(f"  cantools decode alone:                    {r_dec:10,.0f}/s")
    print(f"  decode + range check + float dict:        {r_dc:10,.0f}/s")
    r_protect = best_rate(lambda k: [protect(fid, data, 3) for _ in range(k)], n, repeat)
    print(f"  e2e.protect (bytearray + frame_crc):      {r_protect:10,.0f}/s")


# -- (b) real-time transmit error -----------------------------------------------------------------


class Stamper(threading.Thread):
    """A plain receiving bus in a thread: monotonic receive time and frame timestamp of each DriveCommand."""

    def __init__(self, bus: can.BusABC, frame_id: int) -> None:
        super().__init__(daemon=True)
        self.bus, self.frame_id = bus, frame_id
        self.rx: list[float] = []
        self.tx: list[float] = []
        self.running = True

    def run(self) -> None:
        while self.running:
            msg = self.bus.recv(timeout=0.1)
            if msg is not None and msg.arbitration_id == self.frame_id:
                self.rx.append(time.monotonic())
                self.tx.append(msg.timestamp)


def realtime_error(minutes: float) -> dict[str, dict[str, float]]:
    text = SCENARIO.read_text(encoding="utf-8").replace("[control]\n", '[control]\nmode = "continuous"\n', 1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "continuous.toml"
        path.write_text(text, encoding="utf-8")
        scenario = load_scenario(path)
    channel = unique_channel()
    node_bus = virtual_bus(channel, preserve_timestamps=True)
    drive_bus = virtual_bus(channel)
    stamp_bus = virtual_bus(channel)
    codec = MessageCodec()
    cycle = codec.cycle_time_s("DriveCommand")
    status_id, status = codec.encode("DriveStatus", **SIGNALS["DriveStatus"])
    counter = [0]

    def next_status(msg: can.Message) -> None:  # send_periodic's per-frame hook: counter and CRC
        counter[0] += 1
        msg.data = bytearray(protect(status_id, bytes(msg.data), counter[0]))

    stamper = Stamper(stamp_bus, codec.message("DriveCommand").frame_id)
    task = node = None
    try:
        task = drive_bus.send_periodic(
            can.Message(arbitration_id=status_id, data=status, is_extended_id=False),
            cycle,
            modifier_callback=next_status,
        )
        stamper.start()
        controller = make_controller(scenario, design_scenario(scenario))
        wall_offset = time.time() - time.monotonic()
        # The node right before the run: CanNode takes its lateness reference at construction.
        env = simpy.rt.RealtimeEnvironment(factor=1.0, strict=False)
        node = ControllerNode(env, controller, node_bus, realtime=True, status_timeout_s=1e9)
        env.sync()
        start = env.real_start
        env.run(until=minutes * 60.0)
        time.sleep(0.2)
    finally:
        stamper.running = False
        stamper.join(timeout=1.0)
        if task is not None:
            task.stop()
        if node is not None:
            node.close()
        for bus in (node_bus, drive_bus, stamp_bus):
            bus.shutdown()
    if sum(node.codec.rejected.values()) or len(node.decisions) != 1:
        raise RuntimeError(
            f"the controller rejected frames or changed its command: {node.codec.counts()}, "
            f"decisions {node.decisions}"
        )
    rx = np.array(stamper.rx)
    tx = np.array(stamper.tx) - wall_offset
    k = np.arange(len(rx))
    slots = start + k * cycle
    out = {}
    for label, t in (("as sent", tx), ("as received", rx)):
        err = t - slots
        # Drift: the slope of a linear fit of error vs time, over the medians of 5 s windows (a fit
        # of every frame is pulled by the few late frames of the first seconds).
        window = np.floor((t - start) / 5.0)
        centres = [float(np.median((t - start)[window == w])) for w in np.unique(window)]
        medians = [float(np.median(err[window == w])) for w in np.unique(window)]
        slope = float(np.polyfit(centres, medians, 1)[0]) if len(centres) > 1 else math.nan
        slope_all = float(np.polyfit(t - start, err, 1)[0])
        out[label] = {
            "n": len(err),
            "p50_ms": 1e3 * float(np.percentile(err, 50)),
            "p99_ms": 1e3 * float(np.percentile(err, 99)),
            "max_ms": 1e3 * float(err.max()),
            "min_ms": 1e3 * float(err.min()),
            "drift_ms_per_min": 1e3 * slope * 60.0,
            "drift_all_ms_per_min": 1e3 * slope_all * 60.0,
        }
    out["node"] = {
        "late_ticks": node.late_ticks,
        "max_lateness_ms": 1e3 * node.max_lateness_s,
        "expected_frames": math.ceil(minutes * 60.0 / cycle),
    }
    return out


# -- (c) bus load ---------------------------------------------------------------------------------


def bus_load(sim_s: float) -> tuple[list[tuple[str, int, float, int, float]], dict[str, int]]:
    codec = MessageCodec()
    rows = []
    for msg in codec.db.messages:
        per_s = 1000.0 / msg.cycle_time
        bits = frame_bits(msg.length)
        rows.append((msg.name, msg.length, float(msg.cycle_time), bits, per_s))
    scenario = load_scenario(SCENARIO)
    channel = unique_channel()
    buses = (virtual_bus(channel, preserve_timestamps=True), virtual_bus(channel, preserve_timestamps=True))
    counts: dict[str, int] = {m.name: 0 for m in codec.db.messages}
    by_id = {m.frame_id: m.name for m in codec.db.messages}

    def count(msg: can.Message) -> None:
        counts[by_id[msg.arbitration_id]] += 1

    try:
        Simulation(scenario, until_s=sim_s, loop=CanLoop(buses, on_frame=count)).run()
    finally:
        for bus in buses:
            bus.shutdown()
    return rows, counts


def part_a(args: argparse.Namespace, goals: list[Goal]) -> None:
    """(a) codec and node frame rates, and with --profile the profiles."""
    print(f"(a) frame rate per core; limit of classical CAN at 1 Mbit/s: {LIMIT_1MBIT_FRAMES_S:,} frames/s")
    base = codec_rates(args.n, args.repeat)
    for name, rate in base.items():
        ratio = rate.median / LIMIT_1MBIT_FRAMES_S
        print(f"  codec {name:<16} {rate.text(' frames/s', 0)}; median {ratio:5.1f}x the limit")
    goals.append(
        Goal(
            "codec encode+receive (median of rounds)",
            base["encode+receive"].median / LIMIT_1MBIT_FRAMES_S,
            GOAL_RATIO,
            "x",
        )
    )
    nodes = (
        ("plant node, DriveCommand every 20 ms ", 0.020, args.sim_seconds),
        ("plant node, DriveCommand every 0.5 ms", 0.0005, args.sim_seconds / 20),
    )
    base_nodes = []
    for label, period, sim_s in nodes:
        r = node_rate(sim_s, period, repeat=args.repeat)
        base_nodes.append(r)
        print(
            f"  {label}: {r['received']:,} in + {r['sent']:,} out in {r['wall_s'].text(' s', 2)}"
            f" (simulated {r['sim_speed']:,.0f}x real time, median)\n"
            f"    baseline (feeder, bus drained): {r['baseline_wall_s'].text(' s', 2)}\n"
            f"    with feeder and virtual bus {r['frames_s'].text(' frames/s', 0)};"
            f" median {r['frames_s'].median / LIMIT_1MBIT_FRAMES_S:5.1f}x the limit\n"
            f"    node alone (less its round's baseline) {r['node_frames_s'].text(' frames/s', 0)};"
            f" median {r['node_frames_s'].median / LIMIT_1MBIT_FRAMES_S:5.1f}x"
        )
    node_ratio = base_nodes[-1]["node_frames_s"].median / LIMIT_1MBIT_FRAMES_S
    goals.append(
        Goal("plant node alone, DriveCommand every 0.5 ms (median of rounds)", node_ratio, GOAL_RATIO, "x")
    )

    if args.profile:
        print("  profile of the shipped codec's encode+receive (cProfile, by own time):")
        profile_codec(args.n // 4)
        print("  profile of the plant node, DriveCommand every 0.5 ms:")
        profile_node(args.sim_seconds / 40)
        print("  hot spots, each measured alone:")
        alternatives(args.n, args.repeat)


def part_b(args: argparse.Namespace, goals: list[Goal]) -> None:
    """(b) the real-time transmit error of DriveCommand."""
    print(
        f"(b) DriveCommand transmit error against the 20 ms schedule, real time, {args.minutes:g} min,"
        " virtual bus"
    )
    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)
    print(f"  interpreter switch interval {sys.getswitchinterval() * 1e3:g} ms")
    rt = realtime_error(args.minutes)
    for label in ("as sent", "as received"):
        s = rt[label]
        print(
            f"  {label:<12} n={s['n']:6d}  p50 {s['p50_ms']:6.3f} ms  p99 {s['p99_ms']:6.3f} ms"
            f"  max {s['max_ms']:6.3f} ms  min {s['min_ms']:6.3f} ms"
            f"  drift {s['drift_ms_per_min']:+.4f} ms/min"
            f" (fit of all frames {s['drift_all_ms_per_min']:+.4f})"
        )
    node = rt["node"]
    print(
        f"  frames {rt['as sent']['n']} of {node['expected_frames']} expected; node late ticks (> 5 ms)"
        f" {node['late_ticks']}, max lateness {node['max_lateness_ms']:.2f} ms"
    )
    # A schedule laid relative to the previous send would drift by about p50 per frame, i.e. some
    # 1000 ms/min; what a fit of an absolute grid shows is the wander of the machine's load.
    drift_total_ms = abs(rt["as received"]["drift_ms_per_min"]) * args.minutes
    print(f"  drift over the whole run {drift_total_ms:.3f} ms (no drift: < 0.5 ms)")
    p99 = rt["as received"]["p99_ms"]
    goals.append(Goal("p99 as received", p99, 1e3 * GOAL_P99_S, " ms", digits=3, higher_is_better=False))
    goals.append(Goal("drift over the run", drift_total_ms, 0.5, " ms", digits=3, higher_is_better=False))


def part_c(args: argparse.Namespace) -> None:
    """(c) the bus load at 500 kbit/s, from the DBC and from a simulated run."""
    print(f"(c) bus load at {BITRATE_LOAD // 1000} kbit/s (standard frames, worst-case stuffing)")
    rows, counts = bus_load(args.sim_seconds)
    total_dbc = total_run = 0.0
    print(
        f"  {'message':<17} DLC  cycle  bits  frames/s   load   |"
        f" simulated {args.sim_seconds:g} s: frames/s  load"
    )
    for name, dlc, cycle_ms, bits, per_s in rows:
        load = bits * per_s / BITRATE_LOAD
        run_per_s = counts[name] / args.sim_seconds
        run_load = bits * run_per_s / BITRATE_LOAD
        total_dbc += load
        total_run += run_load
        print(
            f"  {name:<17} {dlc:3d} {cycle_ms:4.0f} ms {bits:4d} {per_s:8.1f}  {load:6.2%}  |"
            f" {run_per_s:22.2f}  {run_load:6.2%}"
        )
    print(f"  {'total':<17} {'':26} {total_dbc:6.2%}  | {'':22} {total_run:6.2%}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=3.0, help="length of the real-time run (b), in min")
    parser.add_argument(
        "--sim-seconds", type=float, default=600.0, help="simulated time of (a) and (c), in s"
    )
    parser.add_argument("--n", type=int, default=100_000, help="frames per codec measurement")
    parser.add_argument("--repeat", type=int, default=3, help="rounds of each measurement of (a)")
    parser.add_argument("--profile", action="store_true", help="profile the codec, measure alternatives")
    parser.add_argument(
        "--switch-interval",
        type=float,
        default=None,
        metavar="S",
        help="sys.setswitchinterval for (b), e.g. 0.0005 (default: Python's 0.005 s)",
    )
    parser.add_argument("--parts", default="abc", help="which of (a), (b), (c) to run, e.g. b")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.minutes <= 0 or args.sim_seconds <= 0 or args.n < 64 or args.repeat < 1:
        parser.error("need --minutes > 0, --sim-seconds > 0, --n >= 64 and --repeat >= 1")
    if not args.parts or set(args.parts) - set("abc"):
        parser.error(f"--parts takes letters of abc, got {args.parts!r}")
    goals: list[Goal] = []

    print(
        f"python-can {can.__version__}, simpy {simpy.__version__}, Python {sys.version.split()[0]};"
        f" {os.cpu_count()} CPUs (other work skews (a) and (b))"
    )
    print(f"{load_line()} (before)")
    for part, run in (("a", part_a), ("b", part_b), ("c", lambda a, _: part_c(a))):
        if part in args.parts:
            run(args, goals)
            print(f"{load_line()} (after ({part}))")

    verdict, all_met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not all_met else 0


if __name__ == "__main__":
    sys.exit(main())
