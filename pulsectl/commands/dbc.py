"""``pulsectl dbc``: print the DBC file, the wire contract of the message set."""

from __future__ import annotations

import argparse
import sys

from pulsectl.canbus.codec import dbc_text
from pulsectl.commands import summary


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dbc",
        help=summary("dbc"),
        description="Print the DBC file of the message set: ids, lengths, cycle times, signals with "
        "scales, units, ranges and named values (HS_Level's not_available: a hopper without a level "
        "probe), DriveCommand, DriveStatus, HopperSensors, HopperWeight (a weighed hopper only) and "
        "ControllerStatus. Every message is protected by a CRC-8 SAE J1850 and an alive counter.",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    sys.stdout.write(dbc_text())
    return 0
