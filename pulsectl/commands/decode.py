"""``pulsectl decode LOG [--json]``: a CAN log (BLF, ASC) decoded with the DBC, one line a frame.

Reads the log with python-can's ``can.LogReader`` (:func:`pulsectl.canbus.bus.read_log`) and judges
every frame in order with the project's codec, as a receiver would: each line gives the time,
the message, its signals with the DBC's units and the E2E verdict (``ok``, or the reason it
would be rejected: ``bad_crc``, ``counter_repeated``, ``counter_jump``, ``counter_resync``,
``wrong_length``, ``out_of_range``, ``unknown_id``, ``wrong_format``). A rejected frame still
shows its signals where the DBC can decode it. ``--json`` prints one JSON object a line instead, for scripts.

A log cut short or never closed (a logger killed, a disk full, a copy cut off) is decoded up to
where it stops, and then says so: one line ``pulsectl: warning: FILE: incomplete BLF log, N frames
read: ...`` on stderr and, with ``--json``, a last line ``{"warnings": [...]}`` (the only line
without ``t_s``); a file that is no log at all is a one-line error (:func:`~pulsectl.canbus.bus.read_log`).
A log decoded with the DBC of which no frame is in the DBC and every frame has a CANopen COB-ID
(:func:`~pulsectl.canbus.canopen.network.is_connection_set_frame`) is likely a CiA 402 log: a warning
line (and a ``{"warnings": [...]}`` line with ``--json``) suggests ``--profile cia402``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from collections.abc import Iterable, Iterator
from typing import Any

import can

from pulsectl.canbus.bus import read_log
from pulsectl.canbus.canopen.network import is_connection_set_frame
from pulsectl.canbus.canopen.traffic import VERDICTS, decode_cia402_frames, format_cia402_record
from pulsectl.canbus.codec import REJECTIONS, MessageCodec
from pulsectl.commands import summary
from pulsectl.commands.options import node_id_option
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
    p.add_argument(
        "--profile",
        choices=("dbc", "cia402"),
        default="dbc",
        help="dbc: the DBC of `pulsectl dbc`; cia402: CANopen (NMT, heartbeats, SDO, PDOs, EMCY) with the "
        "EDS of `pulsectl eds`, e2e then being the frame's verdict (ok, wrong_length, wrong_format, "
        "unknown_id)",
    )
    p.add_argument(
        "--node-id",
        default="5",
        metavar="N",
        help="with --profile cia402: the drive's CANopen node id, 1-127",
    )
    p.set_defaults(run=run)


def decode_frames(frames: Iterable[can.Message]) -> Iterator[dict[str, Any]]:
    """Each frame as a record: ``t_s``, ``id``, ``message``, ``signals``, ``units``, ``labels``, ``e2e``,
    ``data`` (the payload in hex).

    ``message`` is None for an identifier the DBC does not have; ``signals`` is empty where
    the frame cannot be decoded (unknown id, wrong length). ``labels`` names the values of the
    signals the DBC gives names to (``DS_State`` 2 is ``running``). ``e2e`` is "ok" or the reason.
    """
    codec = MessageCodec()
    for frame in frames:
        data = bytes(frame.data)
        verdict = codec.receive(
            frame.arbitration_id,
            data,
            timestamp=frame.timestamp,
            is_remote=frame.is_remote_frame,
            is_error=frame.is_error_frame,
            is_extended_id=frame.is_extended_id,
            is_fd=frame.is_fd,
        )
        shown = verdict if verdict.accepted else codec.decode_unchecked(frame.arbitration_id, data)
        yield {
            "t_s": float(frame.timestamp),
            "id": frame.arbitration_id,
            "message": None if shown is None else shown.name,
            "signals": {} if shown is None else shown.signals,
            "units": {} if shown is None else codec.units(shown.name),
            "labels": {} if shown is None else _labels(codec, shown.name, shown.signals),
            "e2e": "ok" if verdict.accepted else verdict.reason,
            "data": data.hex(),
        }


def _labels(codec: MessageCodec, message: str, signals: dict[str, float]) -> dict[str, str]:
    """The DBC's names of the raw values of ``signals`` (HS_Level 6.5535 is raw 0xFFFF: not_available)."""
    out = {}
    for name, named in codec.choices(message).items():
        sig = codec.signal(message, name)
        raw = (float(signals[name]) - sig.offset) / sig.scale
        if round(raw) in named and math.isclose(raw, round(raw), abs_tol=1e-6):
            out[name] = named[round(raw)]
    return out


def _value(r: dict[str, Any], name: str) -> str:
    unit = r["units"][name]
    label = r["labels"].get(name)
    return f"{name}={r['signals'][name]:g}" + (f" {unit}" if unit else "") + (f" ({label})" if label else "")


def format_record(r: dict[str, Any]) -> str:
    """One line of ``pulsectl decode``: time, message, signals with units (the CRC left out), verdict."""
    if r["message"] is None:
        frame_id = f"0x{r['id']:X}"
        what = f"{frame_id:<17} data {r['data'] or '-'}"
    else:
        values = " ".join(_value(r, name) for name in r["signals"] if not name.endswith("_CRC"))
        what = f"{r['message']:<17} {values}" if values else f"{r['message']:<17} data {r['data']}"
    return f"{r['t_s']:14.6f}  {what}  e2e {r['e2e']}"


_CANOPEN_HINT = (
    "no frame is in the DBC and every one has a CANopen COB-ID (NMT, heartbeat, PDO, SDO, EMCY): "
    "a CiA 402 log? decode it with --profile cia402 (--node-id N if the drive is not node 5)"
)


def _noting_canopen(frames: Iterable[can.Message], counts: Counter[bool]) -> Iterator[can.Message]:
    """``frames`` as they are; counts those of CANopen's connection set (True) and the others."""
    for frame in frames:
        counts[is_connection_set_frame(frame)] += 1
        yield frame


def run(args: argparse.Namespace) -> int:
    verdicts: Counter[str] = Counter()
    canopen: Counter[bool] = Counter()  # frames of CANopen's connection set (True) and others, with the DBC
    incomplete: list[str] = []  # filled by read_log after the last frame
    frames = read_log(args.log, incomplete)
    if args.profile == "cia402":
        records = decode_cia402_frames(frames, node_id_option(args.node_id))
        fmt, reasons = format_cia402_record, VERDICTS
    else:
        frames = _noting_canopen(frames, canopen)
        records, fmt, reasons = decode_frames(frames), format_record, REJECTIONS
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
    if args.profile == "dbc" and verdicts["unknown_id"] == canopen[True] > 0 and not canopen[False]:
        incomplete.insert(0, _CANOPEN_HINT)
    warnings = [f"{args.log}: {text}" for text in incomplete]
    if warnings and args.json:
        sys.stdout.write(dumps_json({"warnings": warnings}) + "\n")
    for text in warnings:
        print(f"pulsectl: warning: {text}", file=sys.stderr)
    return 0


__all__ = ["add_parser", "decode_frames", "format_record", "run"]
