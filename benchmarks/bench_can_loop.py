"""The simulated-time CAN loop beside the in-process run: the same scenario, both whole commands.

``pulsectl simulate SCENARIO --json`` (in-process link) and ``pulsectl simulate
SCENARIO --bus virtual --json`` (plant and controller as CAN nodes, every frame
encoded, protected, sent, checked and decoded) run in fresh child processes,
interleaved, ``--repeat`` rounds (:func:`_goals.paired_rounds`); printed: each one's wall
time and CPU time (user + system of the child) and their ratios round by round (paired: both
runs of a round met the same load) as min, median and spread, with the load average. The goal
is judged on the median wall ratio. The CAN run's JSON is compared with the one
recorded before the compiled codec and the simulated-time bus
(``tests/golden/simulate_rig_a_gap160_virtual.json``) to 1e-9: faster, not
different. (The CAN run differs from the in-process one by the bus latency:
that is expected and not compared here.)

``--can-profile cia402`` runs the CAN side as the CiA 402 drive and its CANopen
master (``--profile cia402``: PDOs, SDOs and NMT encoded by canopen) and compares
its JSON with ``tests/golden/simulate_rig_a_gap160_cia402.json``, recorded before
the drive kept its hot objects in attributes.

The rounds are paired: each round runs the in-process command and then the CAN
one, and the ratio is taken per round; the minimum, median and spread (max - min)
of the ratios are printed with the load average before and after, since the
machine's load moves both sides of a round together but not two rounds alike.

``--profile`` prints the top of ``cProfile`` of the CAN run (in this process).

Usage::

    python benchmarks/bench_can_loop.py [--scenario scenarios/rig_a_gap160.toml] [--repeat 3]
                                        [--can-profile dbc|cia402] [--profile] [--check-goals]

Goals: the CAN loop within 10x of the in-process run (issue 10), the CiA 402
loop too (issue 24); the median ratio is the one judged. Exit status 0; with
``--check-goals`` 1 where the goal is missed or the answer changed.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import pstats
import sys
from pathlib import Path

from _goals import Goal, Spread, child_times, load_line, paired_ratio, paired_rounds, report

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = "scenarios/rig_a_gap160.toml"
RECORDED = {
    "dbc": ROOT / "tests" / "golden" / "simulate_rig_a_gap160_virtual.json",
    "cia402": ROOT / "tests" / "golden" / "simulate_rig_a_gap160_cia402.json",
}
GOAL_RATIO = 10.0
#: A mass-balance error is round-off: compared as at most this fraction of the initial mass.
ROUND_OFF = 1e-10
#: CPU seconds of each child run, by bus (steadier than the wall time on a loaded machine).
CPU_S: dict[str, list[float]] = {}


def run(scenario: str, bus: str, can_profile: str = "dbc") -> tuple[float, dict]:
    """(wall time in s, the JSON summary) of one whole ``pulsectl simulate`` in a child process.

    The child's CPU time (user + system) is added to :data:`CPU_S` under ``bus``.
    """
    argv = [sys.executable, "-m", "pulsectl", "simulate", scenario, "--bus", bus, "--json", "--no-progress"]
    if bus != "inprocess" and can_profile != "dbc":
        argv += ["--profile", can_profile]
    wall, cpu, done = child_times(argv, cwd=ROOT, timeout=900)
    CPU_S.setdefault(bus, []).append(cpu)
    return wall, json.loads(done.stdout)


def differences(recorded, now, where: str = "") -> list[str]:
    """Where ``now`` departs from ``recorded`` (numbers to 1e-9 relative, 1e-9 absolute near zero; the
    mass-balance error, a round-off figure, only as within ROUND_OFF of the initial mass)."""
    if isinstance(recorded, dict):
        out = []
        for k, v in recorded.items():
            if k == "mass_balance_error_kg" and "initial_mass_kg" in recorded:
                # Round-off itself: another order of the same sums moves it; it must stay round-off.
                bound = ROUND_OFF * recorded["initial_mass_kg"]
                got = now.get(k, math.inf)
                if not (isinstance(got, int | float) and abs(got) <= bound):
                    out.append(f"{where}.{k}: is {got!r}, beyond round-off ({bound:.1e} kg)")
                continue
            out += differences(v, now.get(k, KeyError), f"{where}.{k}")
        return out
    if isinstance(recorded, list):
        if not isinstance(now, list) or len(now) != len(recorded):
            return [f"{where}: was a list of {len(recorded)}"]
        return [
            d
            for i, (a, b) in enumerate(zip(recorded, now, strict=True))
            for d in differences(a, b, f"{where}[{i}]")
        ]
    if isinstance(recorded, int | float) and not isinstance(recorded, bool):
        ok = isinstance(now, int | float) and math.isclose(now, recorded, rel_tol=1e-9, abs_tol=1e-9)
        return [] if ok else [f"{where}: was {recorded!r}, is {now!r}"]
    return [] if now == recorded else [f"{where}: was {recorded!r}, is {now!r}"]


def profile(scenario: str, top: int, can_profile: str = "dbc") -> None:
    from pulsectl.cli import main

    prof = cProfile.Profile()
    sink = io.StringIO()
    stdout, sys.stdout = sys.stdout, sink
    argv = ["simulate", str(ROOT / scenario), "--bus", "virtual", "--json", "--no-progress"]
    try:
        prof.runcall(main, argv + (["--profile", can_profile] if can_profile != "dbc" else []))
    finally:
        sys.stdout = stdout
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    print("\n".join(line for line in out.getvalue().splitlines() if line.strip()))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help=f"scenario to run, relative to the repository (default: {DEFAULT_SCENARIO})",
    )
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds of the two (default: 3)")
    parser.add_argument(
        "--can-profile",
        choices=sorted(RECORDED),
        default="dbc",
        help="the CAN side: the DBC's nodes or the CiA 402 drive and master (default: dbc)",
    )
    parser.add_argument("--profile", action="store_true", help="also print cProfile's top of the CAN run")
    parser.add_argument("--top", type=int, default=25, help="functions --profile shows (default: 25)")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    summaries: dict[str, dict] = {}

    def contender(bus: str):
        def once() -> float:
            wall, summaries[bus] = run(args.scenario, bus, args.can_profile)
            return wall

        return once

    print(f"  {load_line()} (before)")
    times = paired_rounds({"inprocess": contender("inprocess"), "virtual": contender("virtual")}, args.repeat)
    can_summary = summaries["virtual"]
    can = can_summary.get("can", {})
    frames = sum(n for node in can.values() if isinstance(node, dict) for n in node.get("sent", {}).values())
    ratio = paired_ratio(times["virtual"], times["inprocess"])
    cpu_ratio = paired_ratio(Spread(tuple(CPU_S["virtual"])), Spread(tuple(CPU_S["inprocess"])))
    duration_s = can_summary.get("duration_s", math.nan)
    side = "--profile cia402" if args.can_profile == "cia402" else "(DBC)"
    print(f"{args.scenario}: {duration_s:,.0f} s simulated, {frames:,d} frames over the CAN loop {side}")
    print(f"  in-process  simulate --json:               {times['inprocess'].text()}")
    print(f"  CAN loop    simulate --bus virtual --json: {times['virtual'].text()}")
    print(f"  ratio CAN / in-process, paired by round:   {ratio.text('x', 1)}")
    print(f"  CPU time (user + system) ratio, paired:    {cpu_ratio.text('x', 1)}")
    print(f"  {load_line()} (after)")
    goals = [
        Goal(
            f"CAN loop {side} / in-process, whole commands (median of paired rounds)",
            ratio.median,
            GOAL_RATIO,
            "x",
            higher_is_better=False,
        )
    ]
    answer_ok = True
    recorded = RECORDED[args.can_profile]
    if args.scenario == DEFAULT_SCENARIO and recorded.exists():
        diffs = differences(json.loads(recorded.read_text()), can_summary)
        answer_ok = not diffs
        same = "the same to 1e-9" if answer_ok else "CHANGED"
        print(f"  the CAN run's answer against the one recorded before the speed-up: {same}")
        for line in diffs[:10]:
            print("   ", line)
    if args.profile:
        profile(args.scenario, args.top, args.can_profile)
    verdict, met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not (met and answer_ok) else 0


if __name__ == "__main__":
    sys.exit(main())
