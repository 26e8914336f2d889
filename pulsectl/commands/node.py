"""``pulsectl plant`` and ``pulsectl controller``: one end of the loop as a real-time CAN node."""

from __future__ import annotations

import argparse
import sys

from pulsectl.canbus.bus import add_bus_arguments, open_bus, open_log
from pulsectl.canbus.canopen.drive import run_cia402_plant_node
from pulsectl.canbus.canopen.loop import DEFAULT_DRIVE_NODE_ID
from pulsectl.canbus.canopen.master import MASTER_NODE_ID, make_master
from pulsectl.canbus.faults import split_faults
from pulsectl.canbus.realtime import run_controller_node, run_plant_node
from pulsectl.commands.options import (
    EXIT_INTERRUPTED,
    load_checked,
    node_id_option,
    signals_held,
    time_option,
    with_plant_faults,
)
from pulsectl.errors import OptionError
from pulsectl.files import dumps_json

#: Each node command: its runner, its help, and the DBC nodes it plays (whose messages it sends).
NODES = {
    "plant": (
        run_plant_node,
        "the simulated vibrator drive and hopper sensors, in real time",
        ("VibratorDrive", "HopperSensors"),
    ),
    "controller": (run_controller_node, "the pulse controller, in real time", ("PulseController",)),
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    for name, (_, help_text, _dbc_nodes) in NODES.items():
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
        if name == "plant":
            p.add_argument(
                "--profile",
                choices=("dbc", "cia402"),
                default="dbc",
                help="the message set: dbc, the DBC of `pulsectl dbc`; cia402, a CANopen CiA 402 frequency "
                "converter in velocity mode with the sensors in TPDO2 (the EDS of `pulsectl eds`)",
            )
            p.add_argument(
                "--node-id",
                metavar="N",
                help="CANopen node id of the drive with --profile cia402, 1-127 "
                f"(default: {DEFAULT_DRIVE_NODE_ID}); an error without it",
            )
        else:
            p.add_argument(
                "--profile",
                choices=("dbc", "cia402"),
                default="dbc",
                help="the message set: dbc, the DBC of `pulsectl dbc`; cia402, a CANopen master that "
                "commissions a CiA 402 drive of the EDS of `pulsectl eds` and commands its vl target "
                "velocity",
            )
            p.add_argument(
                "--drive-node-id",
                metavar="N",
                help="CANopen node id of the drive the master commands with --profile cia402, 1-127 "
                f"(default: {DEFAULT_DRIVE_NODE_ID}); an error without it",
            )
            p.add_argument(
                "--node-id",
                metavar="N",
                help="the master's own CANopen node id with --profile cia402, 1-127: its heartbeat 0x700+N, "
                f"the one it sets the drive to watch (0x1016:01) (default: {MASTER_NODE_ID}); an error "
                "without it",
            )
        p.set_defaults(run=run, node=name)


def run(args: argparse.Namespace) -> int:
    scenario = load_checked(args.scenario)
    duration = time_option("--duration", args.duration)
    report_every = time_option("--report-every", args.report_every)
    where = f"pulsectl {args.node} --fault"
    plant_faults, faults = split_faults(args.fault, where=where, sent_by=NODES[args.node][2])
    if plant_faults and args.node != "plant":
        raise OptionError(f"{where}: {plant_faults[0].target} is the plant's; give it to pulsectl plant")
    scenario = with_plant_faults(scenario, plant_faults, where)
    runner = NODES[args.node][0]
    cia402 = getattr(args, "profile", "dbc") == "cia402"
    for flag in ("--node-id", "--drive-node-id"):
        given = getattr(args, flag[2:].replace("-", "_"), None)
        if given is not None and not cia402:
            raise OptionError(
                f'{flag} applies only with --profile cia402 (a CANopen node id; the dbc profile has none), '
                f'got "{given}" with --profile dbc'
            )
    if cia402:
        if faults:
            raise OptionError("--fault on a DBC message does not apply with --profile cia402")
        if args.node == "plant":
            node_id = node_id_option(args.node_id or str(DEFAULT_DRIVE_NODE_ID))
        else:
            drive_text = args.drive_node_id or str(DEFAULT_DRIVE_NODE_ID)
            node_id = node_id_option(drive_text, "--drive-node-id")
            master_node_id = node_id_option(args.node_id or str(MASTER_NODE_ID))
            if node_id == master_node_id:
                raise OptionError(
                    f"--drive-node-id must not be the master's own node id {master_node_id} (--node-id), "
                    f'got "{drive_text}"'
                )
    # The bus first: a bus that cannot be opened leaves no --can-log file behind (an empty log
    # would read as a recording of nothing).
    bus = open_bus(args)
    try:
        logger = open_log(args.can_log)
    except BaseException:
        bus.shutdown()
        raise
    try:
        if cia402 and args.node == "plant":
            stats = run_cia402_plant_node(
                scenario,
                bus,
                node_id=node_id,
                duration_s=duration,
                on_frame=logger,
                report_every_s=report_every or 0.0,
            )
        elif cia402:
            stats = runner(
                scenario,
                bus,
                duration_s=duration,
                on_frame=logger,
                report_every_s=report_every or 0.0,
                make_node=make_master(scenario, node_id, master_node_id=master_node_id),
            )
        else:
            stats = runner(
                scenario,
                bus,
                duration_s=duration,
                faults=faults,
                on_frame=logger,
                report_every_s=report_every or 0.0,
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
