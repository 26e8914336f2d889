"""``pulsectl sweep SCENARIO --vary KEY=START:STOP:COUNT``: the closed-form design over ranges of keys."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from pulsectl.analysis.figures import plot_sweep
from pulsectl.analysis.parallel import SerialRunner, make_runner
from pulsectl.analysis.sweep import SweepResult, parse_vary, points_of, sweep
from pulsectl.commands import summary
from pulsectl.commands.options import (
    interrupted,
    load_checked,
    out_dir_option,
    signals_held,
)
from pulsectl.files import FileSet, dumps_json, write_csv

#: Files written into --out.
FILE_NAMES = {"table": "sweep.csv", "plot": "sweep.png", "result": "sweep.json"}
#: Below this many points the default runs in this process (a pool's start-up costs more).
SMALL_POINTS = 400
#: Longest table printed; larger sweeps print a summary.
MAX_PRINTED_ROWS = 60


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help=summary("sweep"),
        description=(
            "Evaluate the closed-form design (pulsectl design) and the pulse schedule with the drive's ramps "
            "at every point of a range of scenario keys; several --vary give their grid. Writes CSV and a "
            "plot with --out; on hopper.gap_width the plot is Fig. 6 of Tomas & Kache (2012): the steady gap "
            "velocity against A_gap, with bridging, region I and region II."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/rig_a_gap160.toml")
    p.add_argument(
        "--vary",
        action="append",
        required=True,
        metavar="KEY=START:STOP:COUNT",
        help="a key and its range, e.g. hopper.gap_width=40mm:290mm:26, or KEY=V1,V2,... (repeatable)",
    )
    p.add_argument("--out", metavar="DIR", help="write sweep.csv, sweep.png and sweep.json here")
    p.add_argument("--json", action="store_true", help="print the rows as JSON (SI units)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="URL", help="an existing Dask scheduler, e.g. tcp://HOST:8786")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_checked(args.scenario)
    variations = [parse_vary(v) for v in args.vary]
    parsed = points_of(scenario, tuple(variations))  # every point checked before anything runs
    n_points = len(parsed[0])
    out = out_dir_option(args.out)
    small = n_points < SMALL_POINTS and args.workers is None and not args.scheduler
    written: list[Path] = []
    with contextlib.ExitStack() as stack:
        # Staged beside --out from the start (a bad --out fails now), swapped in whole at the end.
        files = stack.enter_context(FileSet(out, list(FILE_NAMES.values()))) if out is not None else None
        with SerialRunner() if small else make_runner(args.workers, args.scheduler) as runner:
            result = sweep(scenario, variations, runner=runner, parsed=parsed)
            where = runner.describe()
        if files is not None:
            with signals_held():  # the table, plot and JSON of this sweep, or the earlier set
                files.write(FILE_NAMES["table"], lambda p: write_csv(p, result.columns, result.csv_rows()))
                if result.status == "ok":
                    files.write(FILE_NAMES["plot"], lambda p: plot_sweep(p, result))  # none: nothing to draw
                    files.write_text(FILE_NAMES["result"], dumps_json(result.to_dict(), indent=2) + "\n")
                written = files.commit()
    if result.status == "interrupted":
        return interrupted((result.done, len(result.rows), "points", written[0]) if written else None)
    if args.json:
        sys.stdout.write(dumps_json(result.to_dict(), indent=2) + "\n")
    else:
        sys.stdout.write(format_sweep(result, where, written))
    return 0


def _f(x, scale=1.0, digits=2) -> str:
    return "-" if x is None else f"{x * scale:.{digits}f}"


def format_sweep(r: SweepResult, where: str, written: list[Path]) -> str:
    """The table of ``pulsectl sweep``: one line a point (a summary for large sweeps)."""
    keys = " x ".join(f"{v.key} ({len(v.written)})" for v in r.variations)
    lines = [
        f"{r.scenario.name}  ({r.scenario.source})",
        f"sweep of {keys}: {len(r.rows)} points ({where})",
        "",
    ]
    rows = [(idx, row) for idx, row in zip(r.points, r.rows, strict=True) if row is not None]
    if len(rows) <= MAX_PRINTED_ROWS:
        head = "  ".join(f"{v.key:>18}" for v in r.variations)
        lines.append(
            f"{head}  {'region':>8} {'A_gap m²':>9} {'v_st,gap':>9} {'v_gap':>7} {'ṁ_I':>7} {'ṁ_II':>7}"
            f" {'t_op s':>8} {'t_idle s':>8} {'kg/s':>7} {'Ψ ramps':>7}"
        )
        for idx, row in rows:
            vals = "  ".join(f"{v.written[i]!s:>18}" for v, i in zip(r.variations, idx, strict=True))
            lines.append(
                f"{vals}  {row['region']:>8} {row['gap_area_m2']:>9.4f} {_f(row['gap_velocity_m_s'], 1e3):>9}"
                f" {_f(row['realised_gap_velocity_m_s'], 1e3):>7} {_f(row['gap_mass_flow_kg_s'], 1, 3):>7}"
                f" {_f(row['outlet_mass_flow_kg_s'], 1, 3):>7} {_f(row['t_op_s'], 1, 1):>8}"
                f" {_f(row['t_idle_s'], 1, 1):>8} {_f(row['mean_throughput_kg_s'], 1, 3):>7}"
                f" {_f(row['schedule_max_psi'], 1, 3):>7}"
            )
        lines.append(
            "(velocities in mm/s; v_gap is the realised gap velocity, ṁ_II/(ρ_b·A_gap) in region II;"
        )
        lines.append(" Ψ ramps: max Ψ of the schedule with the drive's ramps, every cycle from start-up)")
    else:
        regions = {name: sum(row["region"] == name for _, row in rows) for name in ("bridging", "I", "II")}
        lines.append(f"regions: bridging {regions['bridging']}, I {regions['I']}, II {regions['II']} points")
        best = max(rows, key=lambda x: x[1]["mean_throughput_kg_s"])
        at = ", ".join(f"{v.key} = {v.written[i]}" for v, i in zip(r.variations, best[0], strict=True))
        lines.append(f"highest mean throughput {best[1]['mean_throughput_kg_s']:.3f} kg/s at {at}")
    if written:
        lines.append("")
        lines.append("wrote " + ", ".join(os.fspath(p) for p in written))
    return "\n".join(lines) + "\n"


__all__ = ["add_parser", "format_sweep", "run"]
