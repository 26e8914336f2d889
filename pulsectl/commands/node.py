"""``pulsectl plant`` and ``pulsectl controller``: one end of the loop as a real-time CAN node."""

from __future__ import annotations

import argparse
import sys

from pulsectl.canbus.bus import open_bus
from pulsectl.canbus.faults import split_faults
from pulsectl.canbus.logs import open_log
from pulsectl.canbus.options import add_bus_arguments
from pulsectl.canbus.profiles import add_profile_arguments, chosen
from pulsectl.commands import summary
from pulsectl.commands.options import (
    EXIT_FAULT_STOP,
    EXIT_INTERRUPTED,
    load_checked,
    signals_held,
    time_option,
    with_plant_faults,
)
from pulsectl.errors import OptionError
from pulsectl.files import dumps_json

#: Each node command: its help, and the DBC nodes it plays (whose messages its --fault may name).
NODES = {
    "plant": (
        summary("plant"),
        ("VibratorDrive", "HopperSensors"),
    ),
    "controller": (summary("controller"), ("PulseController",)),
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
    where = f"pulsectl {args.node} --fault"
    plant_faults, faults = split_faults(args.fault, where=where, sent_by=NODES[args.node][1])
    if plant_faults and args.node != "plant":
        raise OptionError(f"{where}: {plant_faults[0].target} is the plant's; give it to pulsectl plant")
    scenario = with_plant_faults(scenario, plant_faults, where)
    profile, options = chosen(args, args.node)
    import_deferred_libraries()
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
    if stats["status"] == "interrupted":
        return EXIT_INTERRUPTED
    why = fault_stop(stats)
    if why is not None:
        print(f"pulsectl {args.node}: safe stop: {why} (exit {EXIT_FAULT_STOP})", file=sys.stderr)
        return EXIT_FAULT_STOP
    return 0


#: Alarms after which the controller keeps pulsing: reported, no safe stop.
_PULSING_ALARMS = frozenset({"none", "discharge_falling"})


def import_deferred_libraries() -> None:
    """Import now what the model imports on first use (scipy's root finder, interpolator, integrator).

    ``pulsectl design`` starts fast because plant_model defers scipy to the functions that call it;
    a node on a real bus must not meet that first import mid-run. The plant's event times are roots
    (brentq): its first one imported scipy.optimize during the run, which under load took longer
    than the peer's 1 s sensor timeout, and the adaptive controller stopped on stale sensors (the
    two-process test of the adaptive mode). A node pays it before its bus opens, where nothing is
    timed yet.
    """
    import scipy.integrate
    import scipy.interpolate
    import scipy.optimize  # noqa: F401


def fault_stop(stats: dict) -> str | None:
    """Why a node's run ended in a safe stop, from its statistics; None where it did not.

    >>> fault_stop({"stop_reason_name": "drive_silent", "alarm": "none"})
    'stop reason drive_silent'
    >>> fault_stop({"drive_faults": [{"t_s": 1.5, "code": 1}]})
    'the drive tripped 1 time(s), first at 1.500 s (code 0x0001)'
    >>> fault_stop({"stop_reason_name": "none", "alarm": "discharge_falling", "drive_faults": []}) is None
    True
    """
    reason = stats.get("stop_reason_name")
    if reason not in (None, "none", "operator"):
        return f"stop reason {reason}"
    alarm = stats.get("alarm")
    if alarm is not None and alarm not in _PULSING_ALARMS:
        return f"alarm {alarm}"
    trips = stats.get("drive_faults") or []
    if trips:
        first = trips[0]
        when, code = first["t_s"], int(first["code"])
        return f"the drive tripped {len(trips)} time(s), first at {when:.3f} s (code 0x{code:04X})"
    if stats.get("power_state") == "fault":
        return f"the drive is in fault (error code 0x{int(stats.get('error_code') or 0):04X})"
    return None
