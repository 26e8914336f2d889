"""``pulsectl fmu SCENARIO [-o FILE.fmu] [--input-csv FILE]``: the plant as an FMI 2.0 co-simulation FMU."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pulsectl.commands import summary
from pulsectl.commands.options import load_checked
from pulsectl.errors import OptionError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fmu",
        help=summary("fmu"),
        description=(
            "Build an FMI 2.0 co-simulation FMU of the scenario's plant (pythonfmu): inputs drive.run, "
            "drive.frequency_setpoint (Hz) and drive.fault_reset; outputs Ψ, the masses, ṁ_I, ṁ_II, the "
            "drive's frequency and state, the gap's bridged flag and the scenario's sensors; the tunable "
            "keys as parameters. The scenario file goes inside; running the FMU needs a Python with "
            "pulsectl installed. Needs pythonfmu to build: pip install 'pulsectl[fmu]'."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/rig_a_gap160.toml")
    p.add_argument("-o", "--output", help="the FMU file to write (default: pulsectl_<scenario>.fmu here)")
    p.add_argument(
        "--input-csv",
        metavar="FILE",
        help="also write the drive commands of the scenario's own in-process run (its controller, as "
        "`pulsectl simulate` runs it) as an input file for `fmpy simulate --input-file`",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pulsectl.fmu.build import build_fmu, model_identifier
    from pulsectl.fmu.interface import interface_of

    scenario = load_checked(args.scenario)
    output = Path(args.output) if args.output else Path(f"{model_identifier(args.scenario)}.fmu")
    if args.input_csv is not None and not args.input_csv:
        raise OptionError("--input-csv must name a file, got the empty string")
    path = build_fmu(args.scenario, output)
    fmu = interface_of(scenario)
    print(
        f"wrote {path}: FMI 2.0 co-simulation, {len(fmu.parameters)} parameters, {len(fmu.inputs)} inputs, "
        f"{len(fmu.outputs)} outputs"
    )
    if args.input_csv:
        from pulsectl.fmu.signals import controller_signal, write_signal

        signal, duration_s = controller_signal(scenario)
        write_signal(args.input_csv, signal)
        print(f"wrote {args.input_csv}: the drive's commands over {duration_s:.6g} s (--stop-time)")
    sys.stdout.flush()
    return 0
