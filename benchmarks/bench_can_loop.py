"""The simulated-time CAN loop beside the in-process run: the same scenario, both whole commands.

``pulsectl simulate SCENARIO --json`` (in-process link) and ``pulsectl simulate
SCENARIO --bus virtual --json`` (plant and controller as CAN nodes, every frame
encoded, protected, sent, checked and decoded) run in fresh child processes,
interleaved, ``--repeat`` rounds (:func:`_goals.paired_rounds`); printed: each one's wall
time and their ratio round by round (paired: both runs of a round met the same load) as
min, median and spread, with the load average. The goal is judged on the median ratio.
The CAN run's JSON is compared with the one recorded before the compiled codec and the simulated-time bus
(``tests/golden/simulate_rig_a_gap160_virtual.json``) to 1e-9: faster, not
different. (The CAN run differs from the in-process one by the bus latency:
that is expected and not compared here.)

``--profile`` prints the top of ``cProfile`` of the CAN run (in this process).

Usage::

    python benchmarks/bench_can_loop.py [--scenario scenarios/rig_a_gap160.toml] [--repeat 3]
                                        [--profile] [--check-goals]

Goal (issue 10): the CAN loop within 10x of the in-process run. Exit status 0;
with ``--check-goals`` 1 where the goal is missed or the answer changed.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import pstats
import subprocess
import sys
import time
from pathlib import Path

from _goals import Goal, load_line, paired_ratio, paired_rounds, report

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = "scenarios/rig_a_gap160.toml"
RECORDED = ROOT / "tests" / "golden" / "simulate_rig_a_gap160_virtual.json"
GOAL_RATIO = 10.0


def run(scenario: str, bus: str) -> tuple[float, dict]:
    """(wall time in s, the JSON summary) of one whole ``pulsectl simulate`` in a child process."""
    argv = [sys.executable, "-m", "pulsectl", "simulate", scenario, "--bus", bus, "--json", "--no-progress"]
    start = time.perf_counter()
    out = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=True, timeout=900).stdout
    return time.perf_counter() - start, json.loads(out)


def differences(recorded, now, where: str = "") -> list[str]:
    """Where ``now`` departs from ``recorded`` (numbers to 1e-9 relative, 1e-9 absolute near zero)."""
    if isinstance(recorded, dict):
        return [d for k, v in recorded.items() for d in differences(v, now.get(k, KeyError), f"{where}.{k}")]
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


def profile(scenario: str, top: int) -> None:
    from pulsectl.cli import main

    prof = cProfile.Profile()
    sink = io.StringIO()
    stdout, sys.stdout = sys.stdout, sink
    try:
        prof.runcall(main, ["simulate", str(ROOT / scenario), "--bus", "virtual", "--json", "--no-progress"])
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
    parser.add_argument("--profile", action="store_true", help="also print cProfile's top of the CAN run")
    parser.add_argument("--top", type=int, default=25, help="functions --profile shows (default: 25)")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    summaries: dict[str, dict] = {}

    def contender(bus: str):
        def once() -> float:
            wall, summaries[bus] = run(args.scenario, bus)
            return wall

        return once

    print(f"  {load_line()} (before)")
    times = paired_rounds({"inprocess": contender("inprocess"), "virtual": contender("virtual")}, args.repeat)
    can_summary = summaries["virtual"]
    can = can_summary.get("can", {})
    frames = sum(n for node in can.values() if isinstance(node, dict) for n in node.get("sent", {}).values())
    ratio = paired_ratio(times["virtual"], times["inprocess"])
    duration_s = can_summary.get("duration_s", math.nan)
    print(f"{args.scenario}: {duration_s:,.0f} s simulated, {frames:,d} frames over the CAN loop")
    print(f"  in-process  simulate --json:               {times['inprocess'].text()}")
    print(f"  CAN loop    simulate --bus virtual --json: {times['virtual'].text()}")
    print(f"  ratio CAN / in-process, paired by round:   {ratio.text('x', 1)}")
    print(f"  {load_line()} (after)")
    goals = [
        Goal(
            "CAN loop / in-process, whole commands, median of paired rounds",
            ratio.median,
            GOAL_RATIO,
            "x",
            higher_is_better=False,
        )
    ]
    answer_ok = True
    if args.scenario == DEFAULT_SCENARIO and RECORDED.exists():
        diffs = differences(json.loads(RECORDED.read_text()), can_summary)
        answer_ok = not diffs
        same = "the same to 1e-9" if answer_ok else "CHANGED"
        print(f"  the CAN run's answer against the one recorded before the speed-up: {same}")
        for line in diffs[:10]:
            print("   ", line)
    if args.profile:
        profile(args.scenario, args.top)
    verdict, met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not (met and answer_ok) else 0


if __name__ == "__main__":
    sys.exit(main())
