"""``pulsectl report SCENARIO --out DIR``: a one-page, self-contained HTML design report to hand on.

See :mod:`pulsectl.report.engineer` for what it holds. ``report.html`` is written whole or not at
all; the figures are inside it, so the directory holds that one file.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from pulsectl.commands import summary
from pulsectl.commands.options import load_checked

FILE_NAME = "report.html"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help=summary("report"),
        description=(
            "Write DIR/report.html: the inputs with units and sources (scenario file, shear test, "
            "calibration), b_min at rest and vibrated, both bottlenecks, the pulse schedule, the "
            "throughput and the time to empty (closed form and simulated with the drive's ramps), "
            "every warning in words, the validity checks and a plot of one steady cycle; with --tune "
            "and --calibration also the tune heatmap and the calibration's fit. One file, the figures "
            "embedded, no network: it opens offline in any browser."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/rig_a_gap160.toml")
    p.add_argument("--out", required=True, metavar="DIR", help=f"write {FILE_NAME} here (made if missing)")
    p.add_argument("--tune", metavar="DIR", help="a `pulsectl tune --out` directory: embed its heatmap")
    p.add_argument(
        "--calibration", metavar="DIR", help="a `pulsectl calibrate --out` directory: embed its fit"
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pulsectl.commands.design import design_json
    from pulsectl.files import atomic_write
    from pulsectl.report.engineer import ReportError, build_report
    from pulsectl.scenario.adapters import design_scenario
    from pulsectl.simulation.run import simulate

    scenario = load_checked(args.scenario)
    folders = {}
    for option in ("tune", "calibration"):
        value = getattr(args, option)
        if value is not None:
            folder = Path(value)
            if not folder.is_dir():
                raise ReportError(f"--{option} {value}: not a directory")
            folders[option] = folder
    design = design_json(scenario, design_scenario(scenario))
    result = simulate(scenario)
    page = build_report(
        scenario,
        design,
        result,
        tune_dir=folders.get("tune"),
        calibration_dir=folders.get("calibration"),
        scenario_text=Path(args.scenario).read_text(encoding="utf-8"),
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / FILE_NAME) as f:
        f.write(page)
    print(f"wrote {os.fspath(out / FILE_NAME)}")
    return 0
