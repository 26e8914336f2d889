"""What the benchmarks share: a goal whose verdict is computed from the very number it prints.

A verdict line once read "goal >= 10x: met" beside a measured 6.7x, because the verdict tested
one number and the line showed another. Here a :class:`Goal` holds the measured value, its limit
and the digits it is shown with; :meth:`Goal.line` prints the value and decides "met" from the
value *as printed*, so the two can never disagree. Benchmarks keep their numbers in one list of
goals and print :func:`report` at the end.

Timings on a shared machine are noisy: :func:`paired_rounds` runs the contenders interleaved,
round by round, so that each round's ratio compares runs made under the same load, and
:class:`Spread` prints min, median and spread of each (``spread`` = max/min); :func:`load_line`
gives the load average to print beside them.

>>> g = Goal("codec encode+receive", 6.7, 10.0, unit="x the CAN limit", digits=1)
>>> g.line()
'goal codec encode+receive: 6.7x the CAN limit, needs >= 10x the CAN limit: NOT met'
>>> Goal("p99", 2.0004, 2.0, unit=" ms", digits=2, higher_is_better=False).met
True
>>> Spread((2.0, 1.0, 4.0)).text(" s", 1)
'min 1.0 s, median 2.0 s, spread 4.00x (n=3)'
>>> paired_ratio(Spread((2.0, 6.0)), Spread((1.0, 2.0))).values
(2.0, 3.0)
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Goal:
    """A measured value against its limit: ``value >= limit`` (or ``<=``), judged as printed."""

    name: str
    value: float
    limit: float
    unit: str = ""
    digits: int = 1
    higher_is_better: bool = True

    @property
    def shown(self) -> str:
        return f"{self.value:,.{self.digits}f}"

    @property
    def met(self) -> bool:
        value = float(self.shown.replace(",", ""))
        return value >= self.limit if self.higher_is_better else value <= self.limit

    def line(self) -> str:
        op = ">=" if self.higher_is_better else "<="
        verdict = "met" if self.met else "NOT met"
        return f"goal {self.name}: {self.shown}{self.unit}, needs {op} {self.limit:g}{self.unit}: {verdict}"


def report(goals: Iterable[Goal]) -> tuple[str, bool]:
    """The verdict lines of all goals and whether every one is met."""
    goals = list(goals)
    if not goals:
        return "goals: none in these parts", True
    return "\n".join(g.line() for g in goals), all(g.met for g in goals)


# --------------------------------------------------------------------------- paired rounds


@dataclass(frozen=True)
class Spread:
    """Min, median and spread (max/min) of repeated measurements (times, or paired ratios)."""

    values: tuple[float, ...]

    @property
    def min(self) -> float:
        return min(self.values)

    @property
    def median(self) -> float:
        return statistics.median(self.values)

    @property
    def spread(self) -> float:
        """max/min: 1.0 for equal values; a paired ratio's spread says how far the load moved it."""
        low = min(self.values)
        return max(self.values) / low if low > 0 else float("inf")

    def text(self, unit: str = " s", digits: int = 3) -> str:
        """``min 0.101 s, median 0.110 s, spread 1.21x (n=5)``."""
        return (
            f"min {self.min:.{digits}f}{unit}, median {self.median:.{digits}f}{unit}, "
            f"spread {self.spread:.2f}x (n={len(self.values)})"
        )


def paired_rounds(contenders: Mapping[str, Callable[[], float]], rounds: int) -> dict[str, Spread]:
    """Call every contender once per round, interleaved (the order turns each round), ``rounds`` times.

    Each contender returns its own measurement (a time in s, usually): the i-th of one and the
    i-th of another were made under the same load, so :func:`paired_ratio` of them is fair where
    the min of each taken apart is not.
    """
    names = list(contenders)
    got: dict[str, list[float]] = {name: [] for name in names}
    for r in range(rounds):
        shift = r % len(names)
        for name in names[shift:] + names[:shift]:
            got[name].append(float(contenders[name]()))
    return {name: Spread(tuple(values)) for name, values in got.items()}


def paired_ratio(numerator: Spread, denominator: Spread) -> Spread:
    """The ratio of two contenders round by round (both from one :func:`paired_rounds`)."""
    return Spread(tuple(a / b for a, b in zip(numerator.values, denominator.values, strict=True)))


def load_line() -> str:
    """``load average 1.52, 1.80, 2.01 (1, 5, 15 min) on 2 cores``: to print beside every timing."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} (1, 5, 15 min) on {os.cpu_count()} cores"


def child_times(argv: Sequence[str], **kwargs) -> tuple[float, float, subprocess.CompletedProcess]:
    """Run a child process to its end: (wall s, CPU s of the child: user + system, the process)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(list(argv), capture_output=True, text=True, check=True, **kwargs)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done
