"""Start-up of the CLI: ``pulsectl --help`` and ``pulsectl design`` beside a bare ``python -c pass``.

Each is a fresh child process (``python -m pulsectl ...``, what the ``pulsectl`` script runs),
the three interleaved round by round (:func:`_goals.paired_rounds`); printed per command: the
wall and CPU time (user + system of the child) as min, median and spread, the paired excess
over the bare interpreter, and the load average. ``--importtime`` adds the slowest imports of
``pulsectl design`` (``python -X importtime``, cumulative).

Usage::

    python benchmarks/bench_startup.py [--rounds 7] [--importtime] [--check-goals]

Goals (issue 24 item 1, "on an idle machine"): ``pulsectl design`` <= 0.5 s and ``pulsectl
--help`` <= 0.25 s, judged on the least CPU time of the rounds (a shared machine's wall time
measures its load; the CPU time of a single-threaded start-up is what it takes when idle).
Exit status 0; with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from _goals import Goal, Spread, child_times, load_line, paired_ratio, paired_rounds, report

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "scenarios/rig_a_gap160.toml"
COMMANDS = {
    "python -c pass": ["-c", "pass"],
    "pulsectl --help": ["-m", "pulsectl", "--help"],
    "pulsectl design": ["-m", "pulsectl", "design", SCENARIO],
}
GOALS_S = {"pulsectl --help": 0.25, "pulsectl design": 0.5}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds of the three")
    parser.add_argument("--importtime", action="store_true", help="also the slowest imports of design")
    parser.add_argument("--top", type=int, default=12, help="imports --importtime shows")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def importtime(top: int) -> None:
    """The ``top`` imports of ``pulsectl design`` by cumulative time (``python -X importtime``)."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", *COMMANDS["pulsectl design"]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    rows = []
    for line in done.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit():
            rows.append((int(parts[1]), parts[2].strip()))
    print(f"slowest imports of pulsectl design (cumulative, python -X importtime, {load_line()}):")
    for us, name in sorted(rows, reverse=True)[:top]:
        print(f"  {us / 1e6:7.3f} s  {name}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cpu: dict[str, list[float]] = {name: [] for name in COMMANDS}

    def contender(name: str):
        def run() -> float:
            wall, cpu_s, _ = child_times([sys.executable, *COMMANDS[name]], cwd=ROOT, timeout=120)
            cpu[name].append(cpu_s)
            return wall

        return run

    print(load_line(), "(before)")
    walls = paired_rounds({name: contender(name) for name in COMMANDS}, args.rounds)
    base = walls["python -c pass"]
    for name in COMMANDS:
        c = Spread(tuple(cpu[name]))
        line = f"{name:16} wall {walls[name].text()} | CPU {c.text()}"
        if name != "python -c pass":
            line += f" | wall / python -c pass: {paired_ratio(walls[name], base).text('x', 1)}"
        print(line)
    print(load_line(), "(after)")
    if args.importtime:
        importtime(args.top)
    goals = [
        Goal(f"{name}, least CPU time", min(cpu[name]), limit, " s", 3, higher_is_better=False)
        for name, limit in GOALS_S.items()
    ]
    verdict, met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not met else 0


if __name__ == "__main__":
    sys.exit(main())
