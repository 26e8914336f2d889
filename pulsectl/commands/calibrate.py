"""``pulsectl calibrate SCENARIO --data FILE ... --fit KEY[,KEY...]``: fit the model to measurements."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from pulsectl import units
from pulsectl.analysis.calibration import (
    KINDS,
    LOSSES,
    CalibrationResult,
    calibrate,
    calibrated_toml,
    calibration_figure,
    parse_fit,
    read_data,
    trace_data,
)
from pulsectl.canbus.trace import read_sensor_trace
from pulsectl.commands import summary
from pulsectl.commands.options import EXIT_INTERRUPTED, load_checked, out_dir_option, signals_held
from pulsectl.files import FileSet, dumps_json, save_png

#: Files written into --out.
FILE_NAMES = {"scenario": "calibrated.toml", "result": "calibration.json", "plot": "calibration.png"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help=summary("calibrate"),
        description=(
            "Fit scenario keys (as pulsectl sweep --vary names them) to measured data by weighted least "
            "squares: steady flows, cycle times and bridging observations through the closed form, a "
            "load-cell trace through the event-driven plant. Data files are CSV with a header; their "
            "columns tell their kind (scenarios/README.md, Calibrating); a CAN log (--can-log) is read "
            "as a load-cell trace. Prints the fitted values, "
            "standard errors, correlation and whether the data can tell the keys apart. A key that ends "
            "at a bound of KEY=LOW:HIGH is shown 'at bound' with no standard error (null in --json), a "
            "warning names it and the bound, and identifiable is false; the exit status stays 0."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML) to start from, e.g. scenarios/rig_a_gap160.toml")
    p.add_argument("--data", action="append", default=[], metavar="FILE", help="a CSV data file (repeatable)")
    p.add_argument(
        "--can-log",
        action="append",
        default=[],
        metavar="FILE.blf|.asc",
        help=(
            "a CAN log of the project's DBC, read as a load-cell trace: HopperSensors (load cells, level) "
            "and DriveStatus (drive on); frames a receiver rejects are skipped and counted (repeatable)"
        ),
    )
    p.add_argument(
        "--fit",
        action="append",
        required=True,
        metavar="KEY[,KEY...]",
        help=(
            "keys to fit, optionally KEY=LOW:HIGH in the key's unit, e.g. powder.permeation_size=10um:100um; "
            "a fit that ends at a bound says so (the data want a value beyond it)"
        ),
    )
    p.add_argument("--loss", choices=LOSSES, default="linear", help="least_squares loss; soft_l1 is robust")
    p.add_argument(
        "--out", metavar="DIR", help="write calibrated.toml, calibration.json, calibration.png here"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar on stderr (drawn only where stderr is a terminal, never on stdout)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_checked(args.scenario)
    keys = parse_fit(args.fit)
    datasets = [read_data(path, scenario) for path in args.data]
    notes = []
    for path in args.can_log:
        trace = read_sensor_trace(path)
        datasets.append(trace_data(path, trace.columns, scenario, drive_edges=trace.drive_edges))
        if trace.rejected:
            notes.append(f"{path}: skipped {trace.rejection_text()} that a receiver rejects")
        notes += [f"{path}: {note}" for note in trace.notes]
    out = out_dir_option(args.out)
    bar = ProgressBar() if not args.no_progress and sys.stderr.isatty() else None
    try:
        step = None if bar is None else bar.step
        result = calibrate(scenario, datasets, keys, loss=args.loss, on_progress=step)
    finally:
        if bar is not None:
            bar.close()
    result.warnings[:0] = notes
    written = None
    if out is not None:
        written = os.fspath(out / FILE_NAMES["scenario"])
        write_outputs(out, result, [*args.data, *args.can_log])
    payload = result.to_dict(written)
    if args.json:
        sys.stdout.write(dumps_json(payload, indent=2) + "\n")
    else:
        sys.stdout.write(format_calibration(result, written))
    if result.status == "interrupted":
        print("pulsectl: interrupted; kept the best point so far", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def write_outputs(out: Path, result: CalibrationResult, data_files: list[str]) -> None:
    """calibrated.toml, calibration.json and calibration.png: the three whole, or the earlier set.

    All three are made before the first is written, so a failure to make one writes none; they
    are staged beside ``--out`` and swapped in together (:class:`~pulsectl.files.FileSet`), so a
    SIGKILL or a full disk leaves the earlier set, and SIGINT/SIGTERM are held meanwhile.
    """
    scenario_text = calibrated_toml(result, data_files)
    payload = dumps_json(result.to_dict(os.fspath(out / FILE_NAMES["scenario"])), indent=2) + "\n"
    figure = calibration_figure(result)
    with FileSet(out, list(FILE_NAMES.values())) as files, signals_held():
        files.write_text(FILE_NAMES["scenario"], scenario_text)
        files.write_text(FILE_NAMES["result"], payload)
        files.write(FILE_NAMES["plot"], lambda p: save_png(figure, p))
        files.commit()


class ProgressBar:
    """A tqdm bar on stderr for a fit: model evaluations so far and the best cost (Σ r², weighted).

    The number of evaluations a fit needs is not known ahead, so the bar counts them (tqdm
    redraws at most ten times a second); it is left off the screen when the fit ends.
    """

    def __init__(self, file=None) -> None:
        from tqdm import tqdm

        self.best = math.inf
        self.bar = tqdm(
            file=file or sys.stderr,
            desc="calibrating",
            unit=" evaluations",
            leave=False,
            bar_format="{desc}: {n} model evaluations{postfix} [{elapsed}, {rate_fmt}]",
        )

    def step(self, evaluations: int, cost: float) -> None:
        """``on_progress`` of :func:`calibrate`: one more evaluation, at ``cost``."""
        if cost < self.best:
            self.best = cost
            self.bar.set_postfix_str(f"best cost {cost:.6g}", refresh=False)
        self.bar.update(evaluations - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def format_calibration(r: CalibrationResult, written: str | None) -> str:
    """The table of ``pulsectl calibrate``: fitted keys, standard errors, residuals, warnings.

    Values are printed in an engineer's unit (:func:`pulsectl.units.shown_unit` of the key's
    dimension and its initial value: d_eff in µm, a width in mm, a volume in m³); ``--json`` and
    calibration.json keep SI.
    """
    shown = [units.shown_unit(units.dimension_of(k.unit), r.initial[i]) for i, k in enumerate(r.keys)]

    def number(x: float, i: int, spec: str = ".6g") -> str:
        return format(units.in_unit(x, shown[i]), spec)

    lines = [f"{r.scenario.source.split(' with ')[0]}: {r.evaluations} model evaluations", ""]
    lines.append(f"{'key':28} {'initial':>14} {'fitted':>14} {'std error':>12}  unit")
    for i, k in enumerate(r.keys):
        if r.bound_of(i) is not None:
            se = "at bound"
        else:
            se = "-" if r.std_errors is None else number(r.std_errors[i], i, ".4g")
        initial, fitted = number(r.initial[i], i), number(r.values[i], i)
        lines.append(f"{k.key:28} {initial:>14} {fitted:>14} {se:>12}  {shown[i]}".rstrip())
    if r.correlation is not None and len(r.keys) > 1:
        lines += ["", "correlation (in --fit order; - where a key has no standard error):"]
        lines += [
            "  " + " ".join(f"{x:+.3f}" if math.isfinite(x) else f"{'-':>6}" for x in row)
            for row in r.correlation
        ]
    profiled = [
        f"  {k.key}: [{number(iv['low'], i)}, {number(iv['high'], i)}] {shown[i]}".rstrip()
        for i, (k, iv) in enumerate(zip(r.keys, r.intervals or [], strict=False))
        if iv["method"] == "profile likelihood"
    ]
    if profiled:
        lines += [
            "",
            "95 % intervals by profile likelihood (the cost is not quadratic within ±2 SE):",
            *profiled,
        ]
    lines += ["", "residuals (fitted − measured):"]
    for res in r.residuals:
        unit = KINDS[res["kind"]].misfit_unit(res["column"])
        line = (
            f"  {res['file']}: {res['kind']}, {res['n']} rows, {res['column']} rms "
            f"{units.format_si(res['rms'], unit)}"
        )
        if res.get("noise_from") in ("stated", "scatter") and res.get("reduced_chi2") is not None:
            line += (
                f" (noise {units.format_si(res['noise'], unit)} {res['noise_from']}, "
                f"reduced χ² {res['reduced_chi2']:.3g})"
            )
        lines.append(line)
    lines += ["", f"identifiable: {'yes' if r.identifiable else 'no'}"]
    lines += [f"WARNING: {w}" for w in r.warnings]
    lines += [f"note: {n}" for n in r.notes]
    if written:
        lines += ["", f"wrote {written} and calibration.json, calibration.png beside it"]
    return "\n".join(lines) + "\n"


__all__ = ["add_parser", "format_calibration", "run", "write_outputs"]
