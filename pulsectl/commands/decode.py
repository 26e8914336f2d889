"""``pulsectl decode LOG [--json]``: a CAN log (BLF, ASC) decoded with the DBC, one line a frame.

Reads the log with python-can's ``can.LogReader`` (:func:`pulsectl.canbus.logs.read_log`) and judges
every frame in order with the project's codec, as a receiver would: each line gives the time,
the message, its signals with the DBC's units and the E2E verdict (``ok``, or the reason it
would be rejected: ``bad_crc``, ``counter_repeated``, ``counter_jump``, ``counter_resync``,
``wrong_length``, ``out_of_range``, ``unknown_id``, ``wrong_format``). A rejected frame still
shows its signals where the DBC can decode it. ``--json`` prints one JSON object a line instead, for scripts.

A log cut short or never closed (a logger killed, a disk full, a copy cut off) is decoded up to
where it stops, and then says so: one line ``pulsectl: warning: FILE: incomplete BLF log, N frames
read: ...`` on stderr and, with ``--json``, a last line ``{"warnings": [...]}`` (the only line
without ``t_s``); a file that is no log at all is a one-line error (:func:`~pulsectl.canbus.logs.read_log`).
A log decoded with the DBC of which no frame is in the DBC and every frame has a CANopen COB-ID
(:func:`~pulsectl.canbus.canopen.network.is_connection_set_frame`) is likely a CiA 402 log: a warning
line (and a ``{"warnings": [...]}`` line with ``--json``) suggests ``--profile cia402``.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

from pulsectl.canbus.codec import REJECTIONS
from pulsectl.canbus.decoding import decode_frames, format_record
from pulsectl.canbus.logs import read_log
from pulsectl.canbus.profiles import add_profile_arguments, chosen
from pulsectl.files import dumps_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "decode",
        help="decode a CAN log (.blf, .asc) with the DBC: signals, units and E2E verdict of every frame",
        description=(
            "Decode every frame of a CAN log (BLF, ASC, or another format python-can reads, by "
            "extension) with the DBC of the message set, in order, as a receiver judges it: time, "
            "message, signals with units, and the E2E verdict (ok or the reason of rejection: "
            f"{', '.join(REJECTIONS)}). Without --json it ends with the count of each verdict. A log "
            "of which no frame is in the DBC and every frame has a CANopen COB-ID gets a warning "
            "suggesting --profile cia402."
        ),
    )
    p.add_argument("log", help="the CAN log, e.g. runs/rig_a.blf from simulate --bus virtual --can-log")
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON object a frame (t_s, id, message, signals, units, labels, e2e, data); a log cut "
        'short or never closed ends with {"warnings": [...]}',
    )
    add_profile_arguments(p, "decode", prefix="the frames' message set: ")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    profile, options = chosen(args, "decode")
    verdicts: Counter[str] = Counter()
    incomplete: list[str] = []  # filled by read_log after the last frame
    records, fmt, reasons, hints = profile.decode(read_log(args.log, incomplete), options)
    for record in records:
        verdicts[record["e2e"]] += 1
        line = dumps_json(record) if args.json else fmt(record)
        sys.stdout.write(line + "\n")
    if not args.json:
        total = sum(verdicts.values())
        rejected = ", ".join(f"{verdicts[r]} {r}" for r in reasons if verdicts[r])
        sys.stdout.write(
            f"{total} frames: {verdicts['ok']} ok" + (f", rejected {rejected}" if rejected else "") + "\n"
        )
    incomplete[:0] = hints(verdicts)
    warnings = [f"{args.log}: {text}" for text in incomplete]
    if warnings and args.json:
        sys.stdout.write(dumps_json({"warnings": warnings}) + "\n")
    for text in warnings:
        print(f"pulsectl: warning: {text}", file=sys.stderr)
    return 0


__all__ = ["add_parser", "decode_frames", "format_record", "run"]
