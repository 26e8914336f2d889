"""``pulsectl eds``: print the EDS of the simulated drive, what a CANopen master (PLC) imports."""

from __future__ import annotations

import argparse
import sys

from pulsectl.canbus.canopen import eds_text
from pulsectl.commands import summary


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eds",
        help=summary("eds"),
        description="Print the electronic data sheet (CiA 306) of the simulated vibrator drive, a CiA 402 "
        "frequency converter in velocity mode (vl) with the hopper sensors in TPDO2, as "
        "`pulsectl plant SCENARIO --profile cia402` plays it. Velocities in rpm (vibration frequency × 60).",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    sys.stdout.write(eds_text())
    return 0
