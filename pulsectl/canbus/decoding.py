"""The DBC profile's log decoder: every frame judged as a receiver judges it, with the DBC's signals.

:func:`decode_frames` gives one record a frame (time, message, signals with the DBC's units and
value names, the E2E verdict); :func:`format_record` is its line in ``pulsectl decode``.
:func:`dbc_decoder` adds the hint that a log of CANopen frames only is likely a CiA 402 log.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Iterator
from typing import Any

import can

from pulsectl.canbus.canopen.network import is_connection_set_frame
from pulsectl.canbus.codec import MessageCodec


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


def dbc_hints(canopen: Counter[bool]):
    """The warnings of a DBC decode after its last frame: the CiA 402 hint where it applies."""

    def hints(verdicts: Counter[str]) -> list[str]:
        if verdicts["unknown_id"] == canopen[True] > 0 and not canopen[False]:
            return [_CANOPEN_HINT]
        return []

    return hints


def dbc_decoder(frames: Iterable[can.Message]):
    """The DBC profile's decoder: (records, line format, verdicts, hints after the last frame)."""
    from pulsectl.canbus.codec import REJECTIONS

    canopen: Counter[bool] = Counter()  # frames of CANopen's connection set (True) and others
    return decode_frames(_noting_canopen(frames, canopen)), format_record, REJECTIONS, dbc_hints(canopen)
