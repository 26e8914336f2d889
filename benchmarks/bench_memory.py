"""Peak memory of ``pulsectl simulate``, with and without ``--out``, against run length and sample period.

The rig A discharge (``scenarios/rig_a_gap160.toml``, about 70 min of simulated time) with its
silo 1x, 10x and 100x as large (``[silo] fill_volume`` scaled: about 4,300 s to 420,000 s
simulated) at 1 s samples, and the 1x silo at samples of 1 s, 0.1 s and 0.01 s (some 4,500 to
some 430,000 rows). Each run is the whole command in a fresh child process, whose peak resident
set size (``resource.getrusage``, ``ru_maxrss``) is reported:

- ``--out DIR``: the rows and events are streamed to ``trace.csv`` and ``events.jsonl`` as they
  are made, the summary comes from running aggregates and the plot from a second, decimating
  pass over the file;
- without ``--out``: the summary alone; the run keeps no rows and takes no sample ticks (a run
  before issue 25 sampled the whole trace into memory and threw it away: 339 MB on the 100x silo).

Also printed: the peak of a child that only imports what a run needs (the floor), and the load
average (memory does not depend on it; the wall times printed beside do).

Usage::

    python benchmarks/bench_memory.py [--silos 1,10,100] [--intervals 1,0.1,0.01] [--check-goals]

Goals (issue 24 item 5): in each mode the peak is flat in the run's length (largest / smallest
over the silos <= 1.5x) and in the sample period (over the intervals <= 1.5x). Exit status 0;
with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, load_line, report

from pulsectl.commands.options import DefaultsHelpFormatter

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160.toml"
GOAL_GROWTH = 1.5

_CHILD = r"""
import contextlib, io, json, resource, sys
sys.path.insert(0, {root!r})
argv = json.loads(sys.argv[1])
if argv:
    from pulsectl.cli import main
    with contextlib.redirect_stdout(io.StringIO()):
        status = main(argv)
else:  # the floor: what a run imports, and no run
    import pulsectl.cli, pulsectl.commands.simulate, pulsectl.simulation.run
    status = 0
print(json.dumps({{"status": status, "peak_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}}))
"""


def scaled_scenario(directory: Path, silos: float) -> Path:
    """The scenario with its silo ``silos`` times as large, as a file (what a user would run)."""
    from pulsectl.files import dumps_toml
    from pulsectl.scenario.load import load_scenario

    base = load_scenario(SCENARIO)
    path = directory / f"rig_a_gap160_silo{silos:g}x.toml"
    scaled = base.with_values({"silo.fill_volume": silos * base.fill_volume_m3})
    path.write_text(dumps_toml(scaled.raw), encoding="utf-8")
    return path


def measure(argv: list[str]) -> dict[str, float]:
    """One whole command in a child process: its peak RSS (MiB) and wall time (s)."""
    code = _CHILD.format(root=str(ROOT))
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", code, json.dumps(argv)], capture_output=True, text=True, check=True, cwd=ROOT
    )
    wall = time.perf_counter() - start
    got = json.loads(done.stdout.strip().splitlines()[-1])
    if got["status"] != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {got['status']}: {done.stderr[-500:]}")
    return {"peak_mib": got["peak_kib"] / 1024.0, "wall_s": wall}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--silos", default="1,10,100", help="silo sizes, times rig A's, comma-separated")
    parser.add_argument("--intervals", default="1,0.1,0.01", help="sample intervals in s, comma-separated")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    silos = [float(x) for x in args.silos.split(",")]
    intervals = [float(x) for x in args.intervals.split(",")]
    print(load_line())
    floor = measure([])["peak_mib"]
    print(f"rig A 160 mm, full discharge; peak RSS of a child that only imports: {floor:.0f} MiB")
    goals = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = Path(tmp)
        runs = [("silo", s, str(scaled_scenario(tmp_dir, s)), 1.0) for s in silos]
        runs += [("interval", i, str(SCENARIO), i) for i in intervals]
        peaks: dict[tuple[str, str], list[float]] = {}
        print(f"{'':>16} | {'--out DIR':>9} {'wall':>7} | {'no --out':>9} {'wall':>7}")
        for sweep, x, scenario, interval in runs:
            base = ["simulate", scenario, "--sample-interval", f"{interval:g} s", "--no-progress"]
            with_out = measure([*base, "--out", str(tmp_dir / "out")])
            without = measure(base)
            peaks.setdefault((sweep, "--out"), []).append(with_out["peak_mib"])
            peaks.setdefault((sweep, "no --out"), []).append(without["peak_mib"])
            label = f"{x:g}x silo, 1 s" if sweep == "silo" else f"1x silo, {x:g} s"
            print(
                f"{label:>16} | {with_out['peak_mib']:>5.0f} MiB {with_out['wall_s']:>6.1f}s "
                f"| {without['peak_mib']:>5.0f} MiB {without['wall_s']:>6.1f}s"
            )
    print(load_line())
    for (sweep, mode), values in peaks.items():
        what = "run length (silo size)" if sweep == "silo" else "sample period"
        growth = max(values) / min(values)
        goals.append(
            Goal(f"{mode} peak over the {what}, largest / smallest", growth, GOAL_GROWTH, "x", 2, False)
        )
    verdict, met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not met else 0


if __name__ == "__main__":
    sys.exit(main())
