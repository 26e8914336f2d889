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
from typing import Any

from pulsectl.canbus.codec import REJECTIONS
from pulsectl.canbus.decoding import decode_frames, format_record
from pulsectl.canbus.logs import read_log
from pulsectl.canbus.profiles import add_profile_arguments, chosen
from pulsectl.commands import summary
from pulsectl.commands.options import time_option
from pulsectl.files import dumps_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "decode",
        help=summary("decode"),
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
    p.add_argument(
        "--frames",
        action="store_true",
        help="print every frame on a terminal too (without it, and without --id/--from/--until, a terminal "
        "gets the summary only: frames per message, verdicts, first and last time; a pipe or file always "
        "gets every frame)",
    )
    p.add_argument(
        "--id",
        action="append",
        metavar="ID",
        dest="ids",
        help="only frames of this identifier (0x101, 257) or message name (DriveStatus, TPDO1); repeatable",
    )
    p.add_argument("--from", dest="t_from", metavar="TIME", help='only frames at or after TIME, e.g. "2 min"')
    p.add_argument("--until", dest="t_until", metavar="TIME", help='only frames up to TIME, e.g. "3 h"')
    p.set_defaults(run=run)


def _selector(args: argparse.Namespace):
    """The frames ``--id``, ``--from`` and ``--until`` keep, as a predicate on a record (None: all)."""
    t_from = time_option("--from", args.t_from, allow_zero=True)
    t_until = time_option("--until", args.t_until, allow_zero=True)
    ids: set[int] = set()
    names: set[str] = set()
    for text in args.ids or ():
        try:
            ids.add(int(text, 0))
        except ValueError:
            names.add(text)
    if t_from is None and t_until is None and not ids and not names:
        return None

    def keep(r: dict[str, Any]) -> bool:
        if t_from is not None and r["t_s"] < t_from:
            return False
        if t_until is not None and r["t_s"] > t_until:
            return False
        return not (ids or names) or r["id"] in ids or str(r.get("message")) in names

    return keep


class _Summary:
    """Frames per message with their verdicts and their first and last times, for a terminal."""

    def __init__(self) -> None:
        self.rows: dict[str, list[Any]] = {}

    def add(self, r: dict[str, Any]) -> None:
        name = str(r["message"]) if r.get("message") is not None else f"0x{r['id']:X}"
        row = self.rows.setdefault(name, [0, r["t_s"], r["t_s"], Counter()])
        row[0] += 1
        row[1], row[2] = min(row[1], r["t_s"]), max(row[2], r["t_s"])
        row[3][r["e2e"]] += 1

    def lines(self) -> list[str]:
        out = [f"{'message':<20} {'frames':>9} {'first (s)':>13} {'last (s)':>13}  verdicts"]
        for name, (n, first, last, v) in self.rows.items():
            verdicts = ", ".join(f"{k} {c}" for k, c in v.most_common())
            out.append(f"{name:<20} {n:>9} {first:>13.6f} {last:>13.6f}  {verdicts}")
        return out


_NOT_SHOWN = (
    "(frames not shown on a terminal: --frames shows them all; --id, --from, --until select; "
    "a pipe or a file gets every frame)"
)


def run(args: argparse.Namespace) -> int:
    profile, options = chosen(args, "decode")
    keep = _selector(args)
    # On a terminal a log of 10^5 frames would scroll for half a minute: the summary, unless asked.
    summary = (
        _Summary() if not args.json and not args.frames and keep is None and sys.stdout.isatty() else None
    )
    shown = 0
    verdicts: Counter[str] = Counter()
    incomplete: list[str] = []  # filled by read_log after the last frame
    records, fmt, reasons, hints = profile.decode(read_log(args.log, incomplete), options)
    for record in records:
        verdicts[record["e2e"]] += 1
        if summary is not None:
            summary.add(record)
            continue
        if keep is not None and not keep(record):
            continue
        shown += 1
        line = dumps_json(record) if args.json else fmt(record)
        sys.stdout.write(line + "\n")
    if summary is not None:
        sys.stdout.write("\n".join(summary.lines()) + "\n")
    if not args.json:
        total = sum(verdicts.values())
        rejected = ", ".join(f"{verdicts[r]} {r}" for r in reasons if verdicts[r])
        sys.stdout.write(
            f"{total} frames: {verdicts['ok']} ok"
            + (f", rejected {rejected}" if rejected else "")
            + (f"; {shown} shown (--id, --from, --until)" if keep is not None else "")
            + "\n"
        )
        if summary is not None and total:
            sys.stdout.write(_NOT_SHOWN + "\n")
    incomplete[:0] = hints(verdicts)
    warnings = [f"{args.log}: {text}" for text in incomplete]
    if warnings and args.json:
        sys.stdout.write(dumps_json({"warnings": warnings}) + "\n")
    for text in warnings:
        print(f"pulsectl: warning: {text}", file=sys.stderr)
    return 0


__all__ = ["add_parser", "decode_frames", "format_record", "run"]
