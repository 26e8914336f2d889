"""``pulsectl plant`` and ``pulsectl controller``: one end of the loop as a real-time CAN node."""

from __future__ import annotations

import argparse
import sys

from pulsectl.canbus.bus import open_bus
from pulsectl.canbus.faults import parse_fault
from pulsectl.canbus.logs import open_log
from pulsectl.canbus.options import add_bus_arguments
from pulsectl.canbus.profiles import add_profile_arguments, chosen
from pulsectl.commands.options import (
    EXIT_INTERRUPTED,
    load_checked,
    signals_held,
    time_option,
)
from pulsectl.files import dumps_json

#: Each node command: its help, and the DBC nodes it plays (whose messages its --fault may name).
NODES = {
    "plant": (
        "the simulated vibrator drive and hopper sensors, in real time",
        ("VibratorDrive", "HopperSensors"),
    ),
    "controller": ("the pulse controller, in real time", ("PulseController",)),
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    for name, (help_text, _dbc_nodes) in NODES.items():
        p = sub.add_parser(name, help=help_text, description=f"Run {help_text} on a CAN bus.")
        p.add_argument("scenario", help="scenario file (TOML)")
        add_bus_arguments(p)
        p.add_argument(
            "--duration", metavar="TIME", help='stop after this long, e.g. "10 min" (default: until Ctrl-C)'
        )
        p.add_argument(
            "--fault",
            action="append",
            default=[],
            metavar="SPEC",
            help="inject a fault into what this node sends: MESSAGE:KIND[=VALUE][@START[-END]]",
        )
        p.add_argument(
            "--report-every",
            default="5 s",
            metavar="TIME",
            help='period of the status lines on stderr (with -v), a time with its unit, e.g. "1 min"',
        )
        p.add_argument("--json", action="store_true", help="print the node's statistics as JSON at the end")
        add_profile_arguments(p, name)
        p.set_defaults(run=run, node=name)


def run(args: argparse.Namespace) -> int:
    scenario = load_checked(args.scenario)
    duration = time_option("--duration", args.duration)
    report_every = time_option("--report-every", args.report_every)
    faults = [
        parse_fault(f, where=f"pulsectl {args.node} --fault", sent_by=NODES[args.node][1]) for f in args.fault
    ]
    profile, options = chosen(args, args.node)
    # The bus first: a bus that cannot be opened leaves no --can-log file behind (an empty log
    # would read as a recording of nothing).
    bus = open_bus(args)
    try:
        logger = open_log(args.can_log)
    except BaseException:
        bus.shutdown()
        raise
    try:
        stats = profile.run_node(
            args.node,
            scenario,
            bus,
            duration_s=duration,
            faults=faults,
            on_frame=logger,
            report_every_s=report_every or 0.0,
            options=options,
        )
    finally:
        # A first Ctrl-C or SIGTERM that comes now (the run ended on --duration) waits until the
        # log is flushed and closed; later ones are let go by cli's stop_on_signal anyway.
        with signals_held():
            bus.shutdown()
            if logger is not None:
                logger.stop()
    if args.json:
        sys.stdout.write(dumps_json(stats, indent=2) + "\n")
    else:
        rejected = sum(stats["rejected"].values())
        print(
            f"{args.node}: {stats['status']} after {stats['duration_s']:.1f} s; "
            f"sent {sum(stats['sent'].values())} frames, accepted {sum(stats['accepted'].values())}, "
            f"rejected {rejected}, late ticks {stats['late_ticks']}"
        )
    return EXIT_INTERRUPTED if stats["status"] == "interrupted" else 0
