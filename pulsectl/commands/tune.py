"""``pulsectl tune SCENARIO``: the pulse timing of highest throughput with Ψ <= psi_max in every cycle."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from pulsectl.analysis.figures import plot_tune_heatmap
from pulsectl.analysis.parallel import Interrupted, SerialRunner, make_runner
from pulsectl.analysis.tuning import DEFAULT_GRID, DEFAULT_SPAN, GridResult, TuneResult, tune_schedule
from pulsectl.analysis.uncertainty import sample_parameters
from pulsectl.commands import summary
from pulsectl.commands.options import (
    interrupted,
    load_checked,
    out_dir_option,
    signals_held,
    time_option,
)
from pulsectl.errors import OptionError
from pulsectl.files import FileSet, dumps_json, write_csv

#: Files written into --out.
FILE_NAMES = {"grid": "tune_grid.csv", "heatmap": "tune_heatmap.png", "result": "tune.json"}
#: Below this many schedule x sample evaluations on the grid, the default runs in this process
#: (a pool's start-up would cost more than it saves); --workers N always uses N processes.
SMALL_WORK = 200_000
EXIT_INFEASIBLE = 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tune",
        help=summary("tune"),
        description=(
            "Search operation and idle times around the Eqs. 33-34 schedule for the highest steady mean "
            "throughput that keeps Ψ <= psi_max in every cycle from start-up, with the drive's ramps; with "
            "an [uncertainty] section, for the requested share of the sampled powders. Prints the "
            "recommended schedule, its margin and the comparison with Eqs. 33-34; with --out writes a "
            "heatmap PNG, the grid as CSV and the result as JSON. Exit status 1 where no schedule is "
            "feasible."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/rig_a_gap160_ramps3s.toml")
    p.add_argument("--out", metavar="DIR", help="write tune_grid.csv, tune_heatmap.png and tune.json here")
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="URL", help="an existing Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--grid", type=int, default=DEFAULT_GRID, metavar="N", help="grid points per axis")
    p.add_argument(
        "--span",
        default=f"{DEFAULT_SPAN[0]:g}:{DEFAULT_SPAN[1]:g}",
        metavar="LOW:HIGH",
        help="searched range as factors of t_op,33 and t_idle,34",
    )
    p.add_argument(
        "--method",
        default="auto",
        choices=("auto", "instant", "ramp-map", "plant"),
        help="cycle evaluator: auto (instant for 0 s ramps, else ramp-map), or plant (event-driven; slow)",
    )
    p.add_argument(
        "--resolution",
        default="0.1 s",
        metavar="TIME",
        help='timer resolution t_op and t_idle are rounded to, a time with its unit ("0 s": none)',
    )
    p.add_argument("--samples", type=int, metavar="N", help="override [uncertainty] samples")
    p.add_argument("--no-verify", action="store_true", help="skip the check on the event-driven plant")
    p.set_defaults(run=run)


def _span(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise OptionError(f'--span must be LOW:HIGH such as 0.3:2, got "{text}"') from None
    if not 0.0 < lo < hi:
        raise OptionError(f'--span must have 0 < LOW < HIGH, got "{text}"')
    return lo, hi


def run(args: argparse.Namespace) -> int:
    scenario = load_checked(args.scenario)
    resolution = time_option("--resolution", args.resolution, allow_zero=True)
    span = _span(args.span)
    if args.grid < 2:
        raise OptionError(f"--grid must be >= 2, got {args.grid}")
    if args.samples is not None and args.samples < 1:
        raise OptionError(f"--samples must be >= 1, got {args.samples}")
    draws = sample_parameters(scenario, samples=args.samples)
    work = args.grid**2 * (1 + (len(draws) if draws is not None else 0))
    small = args.method != "plant" and work < SMALL_WORK
    out = out_dir_option(args.out)
    runner = SerialRunner() if (small and args.workers is None and not args.scheduler) else None
    runner = runner or make_runner(args.workers, args.scheduler)
    # The set of this tuning, staged beside --out and swapped in whole (a SIGKILL leaves the old set).
    files = FileSet(out, list(FILE_NAMES.values())) if out is not None else None
    with files if files is not None else contextlib.nullcontext(), runner:

        def write_grid(grid: GridResult) -> None:
            if files is not None:
                files.write(FILE_NAMES["grid"], lambda p: write_csv(p, GridResult.CSV_COLUMNS, grid.rows()))

        try:
            result = tune_schedule(
                scenario,
                runner=runner,
                method=args.method,
                grid=args.grid,
                span=span,
                resolution_s=resolution,
                samples=args.samples,
                verify=not args.no_verify,
                on_grid=write_grid,
            )
        except Interrupted as exc:
            grid = exc.results[0]
            if files is not None and isinstance(grid, GridResult):
                with signals_held():
                    write_grid(grid)
                    files.commit()
                done = int(grid.done.sum())
                return interrupted((done, grid.done.size, "grid points", out / FILE_NAMES["grid"]))
            return interrupted()
        if files is not None:
            with signals_held():  # the heatmap and JSON of this tuning, or a Ctrl-C before them
                if result.grid is not None:
                    files.write(FILE_NAMES["heatmap"], lambda p: plot_tune_heatmap(p, result))
                files.write_text(FILE_NAMES["result"], dumps_json(result.to_dict(), indent=2) + "\n")
                files.commit()
    written = [] if files is None else files.written
    if args.json:
        sys.stdout.write(dumps_json(result.to_dict(), indent=2) + "\n")
    else:
        sys.stdout.write(format_tune(result, runner.describe(), sorted(set(written))))
    return EXIT_INFEASIBLE if result.status == "infeasible" else 0


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.0%}"


def format_tune(r: TuneResult, runner: str, written: list[Path]) -> str:
    """The human-readable answer of ``pulsectl tune``."""
    lines = [f"{r.scenario_name}  ({r.source})", ""]
    method = {
        "instant": "closed form, instant switching",
        "ramp-map": "ramp cycle map with the drive's ramps",
        "plant": "event-driven plant",
    }[r.method]
    lines.append(f"evaluated        {method}, every cycle from start-up to steady cycling ({runner})")
    if r.samples:
        lines.append(
            f"uncertainty      {r.samples} sampled parameter sets; Ψ <= {r.psi_max:g} needed for "
            f"{r.share:.0%} of them"
        )
    lines.append("")
    if r.status == "continuous":
        lines.append(f"run continuously: {r.message}")
        lines.append(f"mean throughput  {r.recommended.mean_throughput_kg_s:.3f} kg/s")
        return "\n".join(lines) + "\n"
    rec, base = r.recommended, r.baseline

    def row(label: str, fmt, get) -> str:
        a = "-" if rec is None else fmt(get(rec))
        b = "-" if base is None else fmt(get(base))
        return f"{label:26}{a:>14}{b:>14}"

    lines.append(f"{'':26}{'recommended':>14}{'Eqs. 33-34':>14}")
    lines += [
        row("t_op", lambda x: f"{x:.1f} s", lambda s: s.t_op_s),
        row("t_idle", lambda x: f"{x:.1f} s", lambda s: s.t_idle_s),
        row("max Ψ, all cycles", lambda x: f"{x:.4f}", lambda s: s.max_psi),
        row(f"margin {r.psi_max:g} − max Ψ", lambda x: f"{x:+.4f}", lambda s: s.margin),
        row("mean throughput", lambda x: f"{x:.4f} kg/s", lambda s: s.mean_throughput_kg_s),
        row("cycles to steady", str, lambda s: s.cycles),
    ]
    if r.samples:
        lines += [
            row("feasible share", _pct, lambda s: s.feasible_share),
            row(f"max Ψ, {r.share:.0%} quantile", lambda x: f"{x:.4f}", lambda s: s.max_psi_quantile),
            row("throughput mean", lambda x: f"{x:.4f} kg/s", lambda s: s.throughput_mean_kg_s),
            row("throughput std", lambda x: f"{x:.4f} kg/s", lambda s: s.throughput_std_kg_s),
            row(
                "throughput p5-p95",
                lambda x: x,
                lambda s: f"{s.throughput_p5_kg_s:.3f}-{s.throughput_p95_kg_s:.3f}",
            ),
        ]
    lines.append("")
    lines.append(f"outlet limit ṁ_II {r.outlet_flow_kg_s:.4f} kg/s (gap ṁ_I {r.gap_flow_kg_s:.4f} kg/s)")
    if r.status == "infeasible":
        lines.append(f"NO FEASIBLE SCHEDULE: {r.message}")
        lines.append(f"why: {r.reason}")
    else:
        gain = rec.throughput_mean_kg_s / base.throughput_mean_kg_s - 1.0
        what = "mean throughput of the samples" if r.samples else "mean throughput"
        lines.append(
            f"comparison       {gain:+.2%} {what} against the Eqs. 33-34 schedule, evaluated the same way"
        )
        if r.optimum_unrounded and r.resolution_s > 0:
            t, i = r.optimum_unrounded
            lines.append(
                f"before rounding  t_op {t:.3f} s, t_idle {i:.3f} s (timer resolution {r.resolution_s:g} s)"
            )
    if r.verification:
        v = r.verification
        lines.append(
            "event-driven plant: recommended max Ψ {:.4f}, {:.4f} kg/s; "
            "Eqs. 33-34 max Ψ {:.4f}, {:.4f} kg/s".format(
                v["recommended"]["max_psi"],
                v["recommended"]["mean_throughput_kg_s"] or float("nan"),
                v["baseline"]["max_psi"],
                v["baseline"]["mean_throughput_kg_s"] or float("nan"),
            )
        )
    lines += [f"warning: {w}" for w in r.warnings if w not in r.schedule_reasons]
    if written:
        lines.append("wrote            " + ", ".join(os.fspath(p) for p in written))
    return "\n".join(lines) + "\n"


__all__ = ["add_parser", "format_tune", "run"]
