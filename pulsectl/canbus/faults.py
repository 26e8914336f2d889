"""Fault injection for hardware-in-the-loop tests: drop, re-time, delay, freeze or corrupt frames.

A fault is written ``MESSAGE:KIND[=VALUE][@START[-END]]``, on the command line
(``--fault``) or in the scenario (``[can] faults = [...]``), times in seconds
of the node's clock:

- ``DriveCommand:drop`` drop every frame; ``DriveCommand:drop=0.5`` half of them (seeded);
- ``DriveCommand:cycle=0.1`` send every 0.1 s instead of the DBC's cycle time;
- ``DriveCommand:delay=0.05`` hold each frame back 50 ms;
- ``DriveCommand:freeze_counter@10-20`` repeat the alive counter from 10 s to 20 s;
- ``DriveCommand:corrupt_crc@30`` flip the CRC from 30 s on;
- ``DriveCommand:wrong_length`` send one byte short.

The plant's own faults (a sensor that lies, a drive that does not obey: :mod:`plant_model.faults`)
have the same grammar with a target of the plant in place of MESSAGE, ``load_cells:drift=-0.333@300``,
``level_switch:stuck_off@0``, ``drive:no_stop@120``; :func:`parse_plant_fault` reads them, and
``--fault`` takes both (:func:`split_faults`: a DBC message's name, or a target of the plant).

MESSAGE is a message of the DBC (the names come from the loaded database, never re-typed);
a node's ``--fault`` must name a message that node sends. Anything else, and an unknown
KIND or a VALUE out of its range, is a one-line :class:`FaultSpecError` naming the option
or the scenario's file and key, never a fault that is silently never applied.
"""

from __future__ import annotations

import difflib
import functools
import math
import random
from collections.abc import Iterable
from dataclasses import dataclass

from plant_model import faults as plant_faults
from plant_model.errors import ModelError
from plant_model.faults import PlantFault, target_kinds
from pulsectl.errors import PulsectlError, ScenarioError

KINDS = ("drop", "cycle", "delay", "freeze_counter", "corrupt_crc", "wrong_length")
#: What each kind's VALUE is; a kind not listed takes none.
VALUES = {"drop": "a probability in [0, 1]", "cycle": "a time > 0 in s", "delay": "a time > 0 in s"}


class FaultSpecError(PulsectlError, ValueError):
    """A fault specification that cannot be read."""


@dataclass(frozen=True)
class Fault:
    message: str
    kind: str
    value: float | None = None
    start_s: float = 0.0
    end_s: float = math.inf

    def active(self, now_s: float) -> bool:
        return self.start_s <= now_s < self.end_s


@functools.cache
def dbc_senders() -> dict[str, str]:
    """Each message of the DBC by name, with the DBC node that sends it.

    Read from the loaded database, never re-typed. The import is here, not at the top, so that
    loading a scenario without faults does not load cantools.

    >>> dbc_senders()["DriveCommand"]
    'PulseController'
    """
    from pulsectl.canbus.codec import MessageCodec

    return {m.name: m.senders[0] if m.senders else "" for m in MessageCodec().db.messages}


def messages_sent_by(*dbc_nodes: str) -> tuple[str, ...]:
    """The messages the DBC has these nodes send, sorted.

    >>> messages_sent_by("VibratorDrive", "HopperSensors")
    ('DriveStatus', 'HopperSensors', 'HopperWeight')
    """
    return tuple(sorted(name for name, sender in dbc_senders().items() if sender in dbc_nodes))


def _unknown(what: str, got: str, valid: Iterable[str]) -> str:
    valid = sorted(valid)
    close = difflib.get_close_matches(got, valid, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"{what} must be one of {', '.join(valid)}, got {got!r}{hint}"


def parse_fault(text: str, *, where: str = "--fault", sent_by: tuple[str, ...] | None = None) -> Fault:
    """Read ``MESSAGE:KIND[=VALUE][@START[-END]]``; a one-line :class:`FaultSpecError` naming ``where``.

    MESSAGE must be a message of the DBC, and with ``sent_by`` (DBC node names) one that those
    nodes send: a fault on a message the node does not send would never apply. KIND is one of
    :data:`KINDS`; only ``drop``, ``cycle`` and ``delay`` take a VALUE (:data:`VALUES`).

    >>> parse_fault("DriveCommand:drop=0.5@10-20")
    Fault(message='DriveCommand', kind='drop', value=0.5, start_s=10.0, end_s=20.0)
    >>> parse_fault("DriveComand:drop")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    pulsectl.canbus.faults.FaultSpecError: --fault: the message must be one of ..., got 'DriveComand' \
(did you mean DriveCommand?) in 'DriveComand:drop'
    """
    try:
        written = plant_faults.split(text, name="MESSAGE")  # the one reader of the grammar
    except ModelError as exc:
        raise FaultSpecError(f"{where}: {exc}") from None
    message = written.name
    if message not in dbc_senders():
        raise FaultSpecError(f"{where}: {_unknown('the message', message, dbc_senders())} in {text!r}")
    if sent_by is not None and dbc_senders()[message] not in sent_by:
        sent = ", ".join(messages_sent_by(*sent_by))
        raise FaultSpecError(
            f"{where}: this node sends {sent}, not {message}; a fault on it would never apply, got {text!r}"
        )
    kind = written.kind
    if kind not in KINDS:
        raise FaultSpecError(f"{where}: {_unknown('the fault kind', kind, KINDS)} in {text!r}")
    if written.value is not None and kind not in VALUES:
        raise FaultSpecError(f"{where}: {kind} takes no value, got {text!r}")
    try:
        value, start, end = written.numbers("s")
    except ModelError as exc:
        raise FaultSpecError(f"{where}: {exc}") from None
    if kind in ("cycle", "delay") and (value is None or not 0.0 < value < math.inf):
        raise FaultSpecError(f"{where}: {kind} needs {VALUES[kind]}, got {text!r}")
    if kind == "drop" and value is not None and not 0.0 <= value <= 1.0:
        raise FaultSpecError(f"{where}: drop takes {VALUES['drop']}, got {text!r}")
    if not math.isfinite(start):
        raise FaultSpecError(f"{where}: fault start must be a finite time in s, got {text!r}")
    if not end > start:
        raise FaultSpecError(f"{where}: fault end must be after its start, got {text!r}")
    return Fault(message, kind, value, start, end)


def parse_plant_fault(text: str, *, where: str = "--fault") -> PlantFault:
    """Read ``TARGET:KIND[=VALUE][@START[-END]]``, a fault of the plant (:func:`plant_model.faults.parse`).

    A one-line :class:`FaultSpecError` naming ``where``, the rule broken and the text.

    >>> parse_plant_fault("drive:slow_ramp=1", where="-f")
    Traceback (most recent call last):
    ...
    pulsectl.canbus.faults.FaultSpecError: -f: slow_ramp takes a factor > 1, got 1.0; in 'drive:slow_ramp=1'
    """
    try:
        return plant_faults.parse(text)
    except ModelError as exc:
        raise FaultSpecError(f"{where}: {exc}") from None


def is_plant_target(text: str) -> bool:
    """Whether a fault's text names a target of the plant rather than a DBC message."""
    return target_kinds(text.strip().partition(":")[0]) is not None


def split_faults(
    texts: Iterable[str], *, where: str = "--fault", sent_by: tuple[str, ...] | None = None
) -> tuple[list[PlantFault], list[Fault]]:
    """``--fault`` texts as (the plant's faults, the CAN faults), each parsed by its grammar."""
    plant, can = [], []
    for text in texts:
        if is_plant_target(text):
            plant.append(parse_plant_fault(text, where=where))
        else:
            can.append(parse_fault(text, where=where, sent_by=sent_by))
    return plant, can


def scenario_faults(scenario) -> list[Fault]:
    """The ``[can] faults`` of a scenario, parsed; each error names file, key and index.

    The loader takes the texts as they are (it knows no DBC); the commands check them
    here on load, and the CAN loop and the real-time nodes parse them here to apply them.
    """
    try:
        return [
            parse_fault(text, where=f"{scenario.source}: [can] faults[{i}]")
            for i, text in enumerate(scenario.can.faults)
        ]
    except FaultSpecError as exc:
        raise ScenarioError(str(exc)) from exc


class FaultInjector:
    """The faults a node applies to the frames it sends."""

    def __init__(self, faults: tuple[Fault, ...] | list[Fault] = (), *, seed: int = 0) -> None:
        self.faults = tuple(faults)
        self._rng = random.Random(seed)
        self.applied: dict[str, int] = {}

    def _find(self, message: str, kind: str, now_s: float) -> Fault | None:
        for f in self.faults:
            if f.message == message and f.kind == kind and f.active(now_s):
                return f
        return None

    def _count(self, kind: str) -> None:
        self.applied[kind] = self.applied.get(kind, 0) + 1

    def drop(self, message: str, now_s: float) -> bool:
        f = self._find(message, "drop", now_s)
        if f is None:
            return False
        hit = f.value is None or self._rng.random() < f.value
        if hit:
            self._count("drop")
        return hit

    def cycle_s(self, message: str, now_s: float, default_s: float) -> float:
        f = self._find(message, "cycle", now_s)
        return default_s if f is None else float(f.value)  # type: ignore[arg-type]

    def delay_s(self, message: str, now_s: float) -> float:
        f = self._find(message, "delay", now_s)
        if f is None:
            return 0.0
        self._count("delay")
        return float(f.value)  # type: ignore[arg-type]

    def freeze_counter(self, message: str, now_s: float) -> bool:
        hit = self._find(message, "freeze_counter", now_s) is not None
        if hit:
            self._count("freeze_counter")
        return hit

    def mangle(self, message: str, now_s: float, data: bytes) -> bytes:
        """Corrupt the CRC or cut the frame short where such a fault is active."""
        if self._find(message, "corrupt_crc", now_s) is not None:
            self._count("corrupt_crc")
            data = bytes((data[0] ^ 0xFF,)) + data[1:]
        if self._find(message, "wrong_length", now_s) is not None:
            self._count("wrong_length")
            data = data[:-1]
        return data
