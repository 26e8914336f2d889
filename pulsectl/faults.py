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
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import dataclass

from pulsectl.errors import PulsectlError

KINDS = ("drop", "cycle", "delay", "freeze_counter", "corrupt_crc", "wrong_length")
_PATTERN = re.compile(
    r"^(?P<message>[A-Za-z_]\w*):(?P<kind>[a-z_]+)(?:=(?P<value>[^@]+))?"
    r"(?:@(?P<start>[0-9.eE+]+)(?:-(?P<end>[0-9.eE+]+))?)?$"
)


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


def parse_fault(text: str, *, where: str = "--fault") -> Fault:
    """Read ``MESSAGE:KIND[=VALUE][@START[-END]]``; one-line error naming ``where`` otherwise."""
    m = _PATTERN.match(text.strip())
    if m is None:
        raise FaultSpecError(f"{where}: a fault is MESSAGE:KIND[=VALUE][@START[-END]], got {text!r}")
    kind = m["kind"]
    if kind not in KINDS:
        raise FaultSpecError(
            f"{where}: fault kind must be one of {', '.join(KINDS)}, got {kind!r} in {text!r}"
        )
    try:
        value = float(m["value"]) if m["value"] is not None else None
        start = float(m["start"]) if m["start"] else 0.0
        end = float(m["end"]) if m["end"] else math.inf
    except ValueError:
        raise FaultSpecError(f"{where}: fault value and times must be numbers (s), got {text!r}") from None
    if kind in ("cycle", "delay") and (value is None or not value > 0.0):
        raise FaultSpecError(f"{where}: {kind} needs a value > 0 in seconds, got {text!r}")
    if kind == "drop" and value is not None and not 0.0 <= value <= 1.0:
        raise FaultSpecError(f"{where}: drop takes a probability in [0, 1], got {text!r}")
    if not end > start:
        raise FaultSpecError(f"{where}: fault end must be after its start, got {text!r}")
    return Fault(m["message"], kind, value, start, end)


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
