"""Peak memory and time of ``pulsectl calibrate`` on load-cell traces of 10⁴ to 10⁷ rows.

Each trace is one hour of rig A (scenarios/rig_a_gap160.toml with a hidden d_eff of 38 µm) on its
own timer, the drive state logged, 0.5 kg noise and 0.1 kg resolution, sampled ever faster so that
it has the given number of rows; the files are written into a temporary directory and removed
afterwards. Each size is read and fitted (``powder.permeation_size``) by ``pulsectl calibrate`` in
a fresh process, whose peak resident memory (ru_maxrss) and wall time are printed, beside the
peak of the same process that only imports pulsectl (the baseline, measured in the same run).

Usage::

    python benchmarks/bench_calibrate_memory.py [--rows 1e4,1e5,1e6,1e7]

Goal: the 10⁷-row trace within 500 MB.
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

import numpy as np

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, load_line, report

from pulsectl.analysis import calibration as cal
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160.toml"
SPAN_S = 3600.0
GOAL_MB = 500.0
#: The child: run the CLI (or only import it) and report its own peak memory and time as JSON.
CHILD = """
import json, resource, sys, time
start = time.perf_counter()
from pulsectl.cli import main
code = main(sys.argv[1:]) if len(sys.argv) > 1 else 0
print(json.dumps({"code": code, "seconds": time.perf_counter() - start,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}), file=sys.stderr)
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--rows", default="1e4,1e5,1e6,1e7", help="trace sizes, comma-separated")
    return p


def write_trace(path: Path, rows: int) -> None:
    """One hour of the rig on ``rows`` samples, written in blocks (never the whole text in memory)."""
    scenario = load_scenario(SCENARIO)
    truth = cal.with_values(scenario, cal.parse_fit(["powder.permeation_size"]), [38e-6], source="hidden")
    run = Simulation(truth, until_s=SPAN_S, sample_interval_s=SPAN_S).run().trace
    ts = run["t_s"]
    keep = np.r_[ts[1:] > ts[:-1], True]
    load = (run["silo_mass_kg"] + run["hopper_mass_kg"])[keep]
    on = (run["frequency_hz"] > 0)[keep]
    rng = np.random.default_rng(0)
    dt = SPAN_S / rows
    with open(path, "w", encoding="utf-8") as f:
        f.write("t_s,load_cell_mass_kg,drive_on\n")
        for start in range(0, rows, 1_000_000):
            i = np.arange(start, min(rows, start + 1_000_000))
            t = i * dt
            mass = np.round((np.interp(t, ts[keep], load) + rng.normal(0.0, 0.5, t.size)) * 10) / 10
            state = on[np.searchsorted(ts[keep], t, side="right") - 1].astype(int)
            block = np.column_stack([t, mass, state])
            np.savetxt(f, block, fmt=["%.6f", "%.1f", "%d"], delimiter=",")


def child(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True, timeout=3600)
    last = out.stderr.strip().splitlines()[-1]
    result = json.loads(last)
    if result["code"] != 0:
        raise SystemExit(f"pulsectl calibrate failed: {out.stderr[-2000:]}")
    result["stdout"] = out.stdout
    return result


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sizes = [int(float(x)) for x in args.rows.split(",")]
    print(f"{load_line()} (before; the times below depend on it)")
    base = child([])
    print(f"baseline (the interpreter importing pulsectl): {base['peak_mb']:.0f} MB, {base['seconds']:.2f} s")
    head = f"{'rows':>10} {'file MB':>8} {'peak MB':>8} {'over baseline':>13} {'time s':>7} {'µs/row':>7}"
    print(head + "  d_eff µm")
    goals = []
    with tempfile.TemporaryDirectory(prefix="bench_calibrate_memory") as tmp:
        for rows in sizes:
            path = Path(tmp) / f"trace_{rows}.csv"
            write_trace(path, rows)
            start = time.perf_counter()
            r = child(
                ["calibrate", str(SCENARIO), "--data", str(path), "--fit", "powder.permeation_size", "--json"]
            )
            wall = time.perf_counter() - start
            d = json.loads(r["stdout"])["parameters"]["powder.permeation_size"]
            print(
                f"{rows:>10,} {path.stat().st_size / 1e6:>8.0f} {r['peak_mb']:>8.0f} "
                f"{r['peak_mb'] / base['peak_mb']:>12.2f}x {wall:>7.1f} {wall / rows * 1e6:>7.2f}  "
                f"{d['value'] * 1e6:.4f} ± {d['std_error'] * 1e6:.2g}"
            )
            path.unlink()
            if rows == max(sizes):
                goals.append(
                    Goal(
                        f"peak memory of a {rows:,}-row trace",
                        r["peak_mb"],
                        GOAL_MB,
                        unit=" MB",
                        digits=0,
                        higher_is_better=False,
                    )
                )
    print(f"{load_line()} (after)")
    text, _ = report(goals)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
