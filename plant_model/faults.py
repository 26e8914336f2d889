"""Faults of the plant's own sensors and drive: what a controller's diagnostics are tested against.

A fault names what it acts on (``target``), what goes wrong (``kind``), a ``value`` where the kind
takes one, and when: from ``start_s`` to ``end_s`` (simulated seconds from the run's start). The
plant (:class:`plant_model.plant.HopperPlant`) applies them where the sensors and the drive live,
so every loop that runs on it (in process, the DBC and the CiA 402 loops over a simulated bus, the
real-time plant node) sees the same faulty plant.

Targets and kinds (values in SI units):

- ``load_cells`` (the silo's, silo plus the volume below the gap) and ``hopper_load_cells`` (a
  weighed vibrating hopper): ``stuck`` (the reading freezes at its first value from the start on),
  ``offset=KG`` (adds KG), ``gain=FACTOR`` (multiplies the true mass, > 0), ``drift=KG_PER_S``
  (adds KG_PER_S·(t − start)), ``noise=KG`` (Gaussian noise of that standard deviation, on top of
  the sensor's own), ``spikes=KG`` (one reading in :data:`SPIKES_PER_READING`'s inverse is off by
  ±KG, the sign drawn);
- ``level_switch`` (every point level switch) or ``level_switch_N`` (the N-th of
  ``[sensors] level_switches``, from 1): ``stuck_on`` (reads covered), ``stuck_off`` (reads free),
  ``flicker=PERIOD`` (reads covered and free by turns, each for PERIOD s, whatever the level;
  default :data:`DEFAULT_FLICKER_S`);
- ``drive``: ``no_stop`` (a stop, or a slower frequency, is not obeyed: it keeps the speed it was
  set to), ``no_start`` (a run command leaves it at rest; once stopped it never starts again),
  ``slow_ramp=FACTOR`` (its ramps take FACTOR times as long as set, > 1). The drive reports what it
  actually does (its state and frequency); only its latched faults (trips) still stop it.

Random draws (noise, spikes) come from a stream of their own, seeded by ``[sensors] seed``: a run
with faults is deterministic, and a run without any draws what it drew before.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from plant_model.errors import ModelError

LOAD_CELL_KINDS = ("stuck", "offset", "gain", "drift", "noise", "spikes")
SWITCH_KINDS = ("stuck_on", "stuck_off", "flicker")
DRIVE_KINDS = ("no_stop", "no_start", "slow_ramp")
#: What each target may suffer; ``level_switch_N`` has the kinds of ``level_switch``.
KINDS = {
    "load_cells": LOAD_CELL_KINDS,
    "hopper_load_cells": LOAD_CELL_KINDS,
    "level_switch": SWITCH_KINDS,
    "drive": DRIVE_KINDS,
}
#: What each kind's value is; a kind not listed takes none. A kind in REQUIRED must have one.
VALUES = {
    "offset": "a mass in kg",
    "gain": "a factor > 0",
    "drift": "a rate in kg/s",
    "noise": "a standard deviation > 0 in kg",
    "spikes": "a height > 0 in kg",
    "flicker": "a period > 0 in s",
    "slow_ramp": "a factor > 1",
}
REQUIRED = ("offset", "gain", "drift", "noise", "spikes", "slow_ramp")
#: ``flicker`` without a value: covered 1 s, free 1 s.
DEFAULT_FLICKER_S = 1.0
#: Share of a load cell's readings that a ``spikes`` fault throws off.
SPIKES_PER_READING = 0.05
_SWITCH = re.compile(r"^level_switch_(?P<n>[1-9]\d*)$")
#: The grammar of every fault, the plant's and the CAN nodes' (:mod:`pulsectl.canbus.faults`):
#: ``NAME:KIND[=VALUE][@START[-END]]``, NAME a target of the plant or a message of the DBC.
FAULT_PATTERN = re.compile(
    r"^(?P<name>[A-Za-z_]\w*):(?P<kind>[a-z_]+)(?:=(?P<value>[^@]+))?"
    r"(?:@(?P<start>[0-9.eE+]+)(?:-(?P<end>[0-9.eE+]+))?)?$"
)


@dataclass(frozen=True)
class FaultText:
    """A fault as written, cut by :func:`split` along the grammar; what NAME and KIND may be is the reader's.

    ``value``, ``start`` and ``end`` are as written (None where absent); :meth:`numbers` reads them.
    """

    text: str
    name: str
    kind: str
    value: str | None
    start: str | None
    end: str | None

    def numbers(self, units: str = "SI, times in s") -> tuple[float | None, float, float]:
        """The value (None where not given), the start (0) and the end (infinity), as floats.

        :class:`ModelError` naming ``units`` and the text where one is not a number.
        """
        try:
            value = float(self.value) if self.value is not None else None
            start = float(self.start) if self.start else 0.0
            end = float(self.end) if self.end else math.inf
        except ValueError:
            raise ModelError(f"fault value and times must be numbers ({units}), got {self.text!r}") from None
        return value, start, end


def split(text: str, *, name: str = "TARGET") -> FaultText:
    """``NAME:KIND[=VALUE][@START[-END]]`` cut into its parts; :class:`ModelError` where it is not that.

    ``name`` is what NAME stands for in the message (``TARGET`` of the plant, a CAN ``MESSAGE``).
    The one reader of the grammar: :func:`parse` (the plant's faults) and
    :func:`pulsectl.canbus.faults.parse_fault` (the CAN nodes') check what it gives, each its own way.

    >>> t = split("DriveCommand:drop=0.5@10-20")
    >>> (t.name, t.kind, t.value, t.start, t.end), t.numbers()
    (('DriveCommand', 'drop', '0.5', '10', '20'), (0.5, 10.0, 20.0))
    >>> split("drive no_stop", name="TARGET")
    Traceback (most recent call last):
    ...
    plant_model.errors.ModelError: a fault is TARGET:KIND[=VALUE][@START[-END]], got 'drive no_stop'
    """
    m = FAULT_PATTERN.match(text.strip())
    if m is None:
        raise ModelError(f"a fault is {name}:KIND[=VALUE][@START[-END]], got {text!r}")
    return FaultText(text, m["name"], m["kind"], m["value"], m["start"], m["end"])


def target_kinds(target: str) -> tuple[str, ...] | None:
    """The kinds a target may suffer; None for a name that is no target of the plant.

    >>> target_kinds("level_switch_2")
    ('stuck_on', 'stuck_off', 'flicker')
    >>> target_kinds("DriveCommand") is None
    True
    """
    if _SWITCH.match(target):
        return SWITCH_KINDS
    return KINDS.get(target)


@dataclass(frozen=True)
class PlantFault:
    """One fault of the plant (see the module); checked on construction (:class:`ModelError`)."""

    target: str
    kind: str
    value: float | None = None
    start_s: float = 0.0
    end_s: float = math.inf

    def __post_init__(self) -> None:
        kinds = target_kinds(self.target)
        if kinds is None:
            raise ModelError(f"the target must be one of {', '.join(targets())}, got {self.target!r}")
        if self.kind not in kinds:
            raise ModelError(f"{self.target} faults are {', '.join(kinds)}, got {self.kind!r}")
        v = self.value
        if v is not None and self.kind not in VALUES:
            raise ModelError(f"{self.kind} takes no value, got {v!r}")
        if v is None and self.kind in REQUIRED:
            raise ModelError(f"{self.kind} needs {VALUES[self.kind]}")
        if v is not None:
            ok = math.isfinite(v) and {
                "gain": v > 0.0,
                "noise": v > 0.0,
                "spikes": v > 0.0,
                "flicker": v > 0.0,
                "slow_ramp": v > 1.0,
            }.get(self.kind, True)
            if not ok:
                raise ModelError(f"{self.kind} takes {VALUES[self.kind]}, got {v!r}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ModelError(f"a fault's start must be a time >= 0 s, got {self.start_s!r}")
        if not self.end_s > self.start_s:
            raise ModelError(f"a fault's end must be after its start, got {self.end_s!r}")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def switch_index(self) -> int | None:
        """The switch a ``level_switch_N`` fault acts on (0-based); None for every switch."""
        m = _SWITCH.match(self.target)
        return None if m is None else int(m["n"]) - 1

    @property
    def period_s(self) -> float:
        """A flicker's period (each state lasts this long)."""
        return DEFAULT_FLICKER_S if self.value is None else float(self.value)

    def edges_after(self, t_s: float) -> float:
        """The first instant after ``t_s`` where this fault changes what the plant does or reads.

        Its start, each turn of a flicker, its end; infinity where none follows.
        """
        if t_s < self.start_s:
            return self.start_s
        if self.kind == "flicker" and t_s < self.end_s:
            k = math.floor((t_s - self.start_s) / self.period_s) + 1
            return min(self.start_s + k * self.period_s, self.end_s)
        return self.end_s if t_s < self.end_s else math.inf


def parse(text: str) -> PlantFault:
    """``TARGET:KIND[=VALUE][@START[-END]]`` as a :class:`PlantFault`; :class:`ModelError` saying the rule.

    >>> parse("load_cells:drift=-0.333@300")
    PlantFault(target='load_cells', kind='drift', value=-0.333, start_s=300.0, end_s=inf)
    >>> parse("drive:no_stop=2")
    Traceback (most recent call last):
    ...
    plant_model.errors.ModelError: no_stop takes no value, got 2.0; in 'drive:no_stop=2'
    """
    written = split(text)
    if target_kinds(written.name) is None:
        raise ModelError(f"the target must be one of {', '.join(targets())}, got {text!r}")
    value, start, end = written.numbers()
    try:
        return PlantFault(written.name, written.kind, value, start, end)
    except ModelError as exc:
        raise ModelError(f"{exc}; in {text!r}") from None


def targets() -> tuple[str, ...]:
    """The target names, ``level_switch_N`` spelt so."""
    return (*KINDS, "level_switch_N")
