"""``pulsectl plant`` and ``pulsectl controller``: one end of the loop as a real-time CAN node."""

from __future__ import annotations

import argparse
import json
import sys

from pulsectl import units
from pulsectl.bus import add_bus_arguments, open_bus, open_log, sigterm_as_interrupt
from pulsectl.errors import OptionError
from pulsectl.faults import parse_fault
from pulsectl.realtime import run_controller_node, run_plant_node
from pulsectl.scenario import load_scenario

NODES = {
    "plant": (run_plant_node, "the simulated vibrator drive and hopper sensors, in real time"),
    "controller": (run_controller_node, "the pulse controller, in real time"),
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    for name, (_, help_text) in NODES.items():
        p = sub.add_parser(name, help=help_text, description=f"Run {help_text} on a CAN bus.")
        p.add_argument("scenario", help="scenario file (TOML)")
        add_bus_arguments(p)
        p.add_argument("--duration", help='stop after this long, e.g. "10 min" (default: until Ctrl-C)')
        p.add_argument(
            "--fault",
            action="append",
            default=[],
            metavar="SPEC",
            help="inject a fault into what this node sends: MESSAGE:KIND[=VALUE][@START[-END]]",
        )
        p.add_argument("--report-every", default="5 s", help="period of the status lines on stderr (-v)")
        p.add_argument("--json", action="store_true", help="print the node's statistics as JSON at the end")
        p.set_defaults(run=run, node=name)


def _time(text: str | None, flag: str) -> float | None:
    if text is None:
        return None
    try:
        value = units.parse_quantity(text, "time")
    except ValueError as exc:
        raise OptionError(f'{flag} must be a time such as "10 min", got {text!r} ({exc})') from exc
    if not value > 0.0:
        raise OptionError(f"{flag} must be > 0 s, got {text!r}")
    return value


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    duration = _time(args.duration, "--duration")
    report_every = _time(args.report_every, "--report-every")
    faults = [parse_fault(f) for f in args.fault]
    runner = NODES[args.node][0]
    logger = open_log(args.can_log)
    bus = open_bus(args)
    try:
        with sigterm_as_interrupt():
            stats = runner(
                scenario,
                bus,
                duration_s=duration,
                faults=faults,
                on_frame=logger,
                report_every_s=report_every or 0.0,
            )
    finally:
        bus.shutdown()
        if logger is not None:
            logger.stop()
    if args.json:
        json.dump(stats, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        rejected = sum(stats["rejected"].values())
        print(
            f"{args.node}: {stats['status']} after {stats['duration_s']:.1f} s; "
            f"sent {sum(stats['sent'].values())} frames, accepted {sum(stats['accepted'].values())}, "
            f"rejected {rejected}, late ticks {stats['late_ticks']}"
        )
    return 130 if stats["status"] == "interrupted" else 0
