"""The bus profiles behind one registry: :data:`PROFILES` maps ``--profile NAME`` to its :class:`Profile`.

A profile is a message set and everything that speaks it: its simulated-time loop (the
``loop`` a :class:`~pulsectl.simulation.run.Simulation` takes), its plant node and its
controller end as real-time nodes, its log decoder and its own command-line options and
their checks. The commands (``simulate``, ``plant``, ``controller``, ``decode``) ask the
registry and branch on no profile's name; a new profile is one class and one entry.
"""

from __future__ import annotations

import argparse
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, Protocol

import can

from pulsectl.canbus import canopen as _canopen
from pulsectl.canbus.faults import Fault
from pulsectl.control.loop import Loop
from pulsectl.errors import OptionError

#: What a decoder gives: the records, the line format of one, the verdicts in the order they are
#: counted, and the warnings to add once every record was read (given the count of each verdict).
Decoded = tuple[
    Iterator[dict[str, Any]],
    Callable[[dict[str, Any]], str],
    Sequence[str],
    Callable[[Counter[str]], list[str]],
]


class Profile(Protocol):
    """What a bus profile gives the commands (see the module's notes)."""

    #: ``--profile`` of the commands.
    name: str

    def describe(self, command: str) -> str:
        """Its part of ``--profile``'s help in ``command`` (simulate, plant, controller, decode)."""
        ...

    def add_arguments(self, parser: argparse.ArgumentParser, command: str) -> None:
        """Its own options of ``command`` (each named in :meth:`own_flags`)."""
        ...

    def own_flags(self, command: str) -> dict[str, tuple[str, str]]:
        """Its own options of ``command``: dest -> (flag, what it is); given with another profile, refused."""
        ...

    def options(self, args: argparse.Namespace, command: str) -> dict[str, Any]:
        """Its options of ``command`` checked and parsed; a one-line OptionError where one is wrong."""
        ...

    def simulated_loop(
        self,
        buses: Sequence[can.BusABC],
        *,
        on_frame: Callable[[can.Message], None] | None,
        faults: Sequence[Fault],
        options: dict[str, Any],
    ) -> Loop:
        """The loop of a simulated-time run on two ends of one bus."""
        ...

    def run_node(
        self,
        node: str,
        scenario: Any,
        bus: can.BusABC,
        *,
        duration_s: float | None,
        faults: Sequence[Fault],
        on_frame: Callable[[can.Message], None] | None,
        report_every_s: float,
        options: dict[str, Any],
    ) -> dict[str, Any]:
        """Run ``node`` in real time (``plant``: the drive and sensors; ``controller``: its end)."""
        ...

    def decode(self, frames: Iterable[can.Message], options: dict[str, Any]) -> Decoded:
        """The records of a log's frames as this profile's receiver judges them."""
        ...


class DbcProfile:
    """The DBC's message set (``pulsectl dbc``): E2E-protected frames, the DBC's nodes."""

    name = "dbc"

    def describe(self, command: str) -> str:
        return "dbc, the DBC of `pulsectl dbc`"

    def add_arguments(self, parser: argparse.ArgumentParser, command: str) -> None:
        pass

    def own_flags(self, command: str) -> dict[str, tuple[str, str]]:
        return {}

    def options(self, args: argparse.Namespace, command: str) -> dict[str, Any]:
        return {}

    def simulated_loop(self, buses, *, on_frame, faults, options) -> Loop:
        from pulsectl.canbus.loop import CanLoop

        return CanLoop(buses, on_frame=on_frame, faults=faults)

    def run_node(self, node, scenario, bus, *, duration_s, faults, on_frame, report_every_s, options):
        from pulsectl.canbus.realtime import run_controller_node, run_plant_node

        runner = run_plant_node if node == "plant" else run_controller_node
        return runner(
            scenario,
            bus,
            duration_s=duration_s,
            faults=list(faults),
            on_frame=on_frame,
            report_every_s=report_every_s,
        )

    def decode(self, frames, options) -> Decoded:
        from pulsectl.canbus.decoding import dbc_decoder

        return dbc_decoder(frames)


class Cia402Profile:
    """CANopen: the drive as a CiA 402 frequency converter of the shipped EDS, the controller its master."""

    name = "cia402"

    def describe(self, command: str) -> str:
        if command == "controller":
            return (
                "cia402, a CANopen master that commissions a CiA 402 drive of the EDS of `pulsectl eds` "
                "and commands its vl target velocity"
            )
        if command == "decode":
            return (
                "cia402, CANopen (NMT, heartbeats, SDO, PDOs, EMCY) with the EDS of `pulsectl eds`, e2e then "
                "being the frame's verdict (ok, wrong_length, wrong_format, unknown_id)"
            )
        if command == "simulate":
            return (
                "cia402, the drive as a CANopen CiA 402 frequency converter (node 5, the EDS of "
                "`pulsectl eds`) commanded by the controller as its CANopen master"
            )
        return (
            "cia402, a CANopen CiA 402 frequency converter in velocity mode with the sensors in TPDO2 "
            "(the EDS of `pulsectl eds`)"
        )

    def own_flags(self, command: str) -> dict[str, tuple[str, str]]:
        node_id = ("--node-id", "a CANopen node id")
        if command == "controller":
            return {"drive_node_id": ("--drive-node-id", "a CANopen node id"), "node_id": node_id}
        if command in ("plant", "decode"):
            return {"node_id": node_id}
        return {}

    def add_arguments(self, parser: argparse.ArgumentParser, command: str) -> None:
        from pulsectl.canbus.canopen.loop import DEFAULT_DRIVE_NODE_ID
        from pulsectl.canbus.canopen.master import MASTER_NODE_ID

        drive = DEFAULT_DRIVE_NODE_ID
        if command == "plant":
            parser.add_argument(
                "--node-id",
                metavar="N",
                help=f"CANopen node id of the drive with --profile cia402, 1-127 (default: {drive}); "
                "an error without it",
            )
        elif command == "controller":
            parser.add_argument(
                "--drive-node-id",
                metavar="N",
                help="CANopen node id of the drive the master commands with --profile cia402, 1-127 "
                f"(default: {drive}); an error without it",
            )
            parser.add_argument(
                "--node-id",
                metavar="N",
                help="the master's own CANopen node id with --profile cia402, 1-127: its heartbeat 0x700+N, "
                f"the one it sets the drive to watch (0x1016:01) (default: {MASTER_NODE_ID}); an error "
                "without it",
            )
        elif command == "decode":
            parser.add_argument(
                "--node-id",
                metavar="N",
                help=f"with --profile cia402: the drive's CANopen node id, 1-127 (default: {drive})",
            )

    def options(self, args: argparse.Namespace, command: str) -> dict[str, Any]:
        from pulsectl.canbus.canopen.loop import DEFAULT_DRIVE_NODE_ID
        from pulsectl.canbus.canopen.master import MASTER_NODE_ID
        from pulsectl.canbus.faults import is_plant_target

        # The plant's own faults (a sensor, the drive) apply in every profile; a DBC message's do not.
        if any(not is_plant_target(f) for f in getattr(args, "fault", None) or ()):
            raise OptionError("--fault on a DBC message does not apply with --profile cia402")
        if command in ("plant", "decode"):
            return {"node_id": _canopen.node_id_option(args.node_id or str(DEFAULT_DRIVE_NODE_ID))}
        if command == "controller":
            drive_text = args.drive_node_id or str(DEFAULT_DRIVE_NODE_ID)
            drive = _canopen.node_id_option(drive_text, "--drive-node-id")
            master = _canopen.node_id_option(args.node_id or str(MASTER_NODE_ID))
            if drive == master:
                raise OptionError(
                    f"--drive-node-id must not be the master's own node id {master} (--node-id), "
                    f'got "{drive_text}"'
                )
            return {"node_id": drive, "master_node_id": master}
        return {}

    def simulated_loop(self, buses, *, on_frame, faults, options) -> Loop:
        from pulsectl.canbus.canopen.loop import Cia402Loop

        return Cia402Loop(buses, on_frame=on_frame)

    def run_node(self, node, scenario, bus, *, duration_s, faults, on_frame, report_every_s, options):
        if node == "plant":
            from pulsectl.canbus.canopen.drive import run_cia402_plant_node

            return run_cia402_plant_node(
                scenario,
                bus,
                node_id=options["node_id"],
                duration_s=duration_s,
                on_frame=on_frame,
                report_every_s=report_every_s,
            )
        from pulsectl.canbus.canopen.master import make_master
        from pulsectl.canbus.realtime import run_controller_node

        return run_controller_node(
            scenario,
            bus,
            duration_s=duration_s,
            on_frame=on_frame,
            report_every_s=report_every_s,
            make_node=make_master(scenario, options["node_id"], master_node_id=options["master_node_id"]),
        )

    def decode(self, frames, options) -> Decoded:
        from pulsectl.canbus.canopen.traffic import VERDICTS, decode_cia402_frames, format_cia402_record

        records = decode_cia402_frames(frames, options["node_id"])
        return records, format_cia402_record, VERDICTS, lambda verdicts: []


#: ``--profile`` name -> its profile.
PROFILES: dict[str, Profile] = {"dbc": DbcProfile(), "cia402": Cia402Profile()}
#: The profile where none is given.
DEFAULT_PROFILE = "dbc"


def register_profile(profile: Profile) -> None:
    """Add a profile: ``--profile NAME`` then runs it in every command."""
    PROFILES[profile.name] = profile


def add_profile_arguments(parser: argparse.ArgumentParser, command: str, *, prefix: str = "") -> None:
    """``--profile`` of ``command`` (its help from every profile) and each profile's own options."""
    parts = "; ".join(p.describe(command) for p in PROFILES.values())
    parser.add_argument(
        "--profile",
        choices=list(PROFILES),
        default=DEFAULT_PROFILE,
        help=f"{prefix}the message set: {parts}",
    )
    for profile in PROFILES.values():
        profile.add_arguments(parser, command)


def chosen(args: argparse.Namespace, command: str) -> tuple[Profile, dict[str, Any]]:
    """The profile ``--profile`` names and its checked options; another profile's options are refused."""
    name = getattr(args, "profile", None) or DEFAULT_PROFILE
    profile = PROFILES[name]
    own = profile.own_flags(command)
    for other in PROFILES.values():
        for dest, (flag, what) in other.own_flags(command).items():
            given = getattr(args, dest, None)
            if other is not profile and dest not in own and given is not None:
                raise OptionError(
                    f"{flag} applies only with --profile {other.name} ({what}; the {name} "
                    f'profile has none), got "{given}" with --profile {name}'
                )
    return profile, profile.options(args, command)
