"""Sweep scenario keys over ranges and evaluate the closed-form design at every point.

``pulsectl sweep SCENARIO --vary hopper.gap_width=40mm:290mm:26`` varies any
key of the scenario schema; several ``--vary`` give their grid (the first
varies slowest). A variation is ``KEY=START:STOP:COUNT`` (numbers, or
quantities with units; the values are spaced evenly in the unit of START) or
``KEY=V1,V2,...`` (any kind, choices too). Every point is the scenario with
its SI values set by :meth:`~pulsectl.scenario.settings.Scenario.with_values` (the loader's
rules on the values, no text parsed again), so a bad value gets the loader's one-line error
before anything runs. Each point is evaluated by
:func:`pulsectl.scenario.adapters.design_scenario` (the numbers of ``pulsectl design``),
plus its pulse schedule (``[control]`` t_op/t_idle, else Eqs. 33-34) through the
cycle evaluator with the drive's ramps (:class:`pulsectl.analysis.cycles.RampCycleMap`).

Regions of Fig. 6 (Tomas & Kache 2012), per point: ``bridging`` (the gap
holds, v = 0), ``I`` (ṁ_I <= ṁ_II, gap-limited: the realised gap velocity is
v_st,gap) and ``II`` (ṁ_I > ṁ_II, outlet-limited: realised v_gap =
ṁ_II/(ρ_b·A_gap), the gap throttled by the full volume below it).
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from pulsectl import units
from pulsectl.analysis.cycles import EvaluationError, RampCycleMap
from pulsectl.analysis.parallel import Interrupted, Runner, SerialRunner, split
from pulsectl.errors import PulsectlError, QuantityError, describe_value
from pulsectl.scenario.adapters import design_scenario, plant_inputs, schedule_times
from pulsectl.scenario.load import apply_overrides
from pulsectl.scenario.schema import INTEGER, NUMBER
from pulsectl.scenario.sections import SECTIONS
from pulsectl.scenario.settings import Scenario

__all__ = [
    "ROW_COLUMNS",
    "SweepError",
    "SweepResult",
    "Variation",
    "parse_vary",
    "points_of",
    "sweep",
    "sweep_chunk",
    "sweep_row",
]

#: Most points a sweep may have.
MAX_POINTS = 1_000_000
_RANGE = re.compile(r"^(?P<start>[^:]+):(?P<stop>[^:]+):(?P<count>[^:]+)$")


class SweepError(PulsectlError, ValueError):
    """A ``--vary`` that cannot be read."""


@dataclass(frozen=True)
class Variation:
    """One ``--vary``: the dotted key, the values as written into the scenario, and their SI values.

    ``si`` holds None for values that are not numbers (choices, text); ``unit``
    is the SI unit of the key's dimension ("" for numbers and text).
    """

    key: str
    written: tuple[Any, ...]
    si: tuple[float | None, ...]
    unit: str

    def value(self, i: int) -> Any:
        """Value ``i`` as :meth:`Scenario.with_values` takes it: SI for a number, else as written."""
        x = self.si[i]
        if x is None:
            return self.written[i]
        return self.written[i] if isinstance(self.written[i], int) else x

    @property
    def si_column(self) -> str:
        """The CSV column of the SI values: ``hopper.gap_width_m``, ``powder.porosity``."""
        return (
            f"{self.key}_{self.unit.replace('^', '').replace('/', '_').replace('*', '')}"
            if self.unit
            else self.key
        )


def parse_vary(text: str) -> Variation:
    """Read one ``KEY=START:STOP:COUNT`` or ``KEY=V1,V2,...``.

    Examples
    --------
    >>> v = parse_vary("hopper.gap_width=40mm:300mm:27")
    >>> v.written[:3], v.si[1], len(v.si), v.unit
    (('40 mm', '50 mm', '60 mm'), 0.05, 27, 'm')
    >>> parse_vary("control.mode=schedule,continuous").written
    ('schedule', 'continuous')
    """
    key, sep, spec = text.partition("=")
    key, spec = key.strip(), spec.strip()
    usage = "must be KEY=START:STOP:COUNT or KEY=V1,V2,... such as hopper.gap_width=40mm:290mm:26"
    if not sep or not key or not spec:
        raise SweepError(f"--vary {usage}, got {describe_value(text)}")
    section, _, name = key.rpartition(".")
    if not section:
        raise SweepError(f"--vary {key}: give the section too, such as hopper.gap_width")
    apply_overrides({}, {key: None}, source="--vary")  # unknown section or key: the loader's message
    spec_key = SECTIONS[section].keys[name]
    if spec_key.many:
        raise SweepError(f"--vary {key}: lists cannot be swept")
    kind = spec_key.kind
    unit = units.DIMENSIONS[kind].si_unit if kind in units.DIMENSIONS else ""
    match = _RANGE.match(spec)
    if match:
        return _range(key, kind, unit, match, text)
    if ":" in spec:  # a range that does not match START:STOP:COUNT (no count, or one part too many)
        parts = spec.split(":")
        missing = "no COUNT" if len(parts) == 2 else f"{len(parts)} parts"
        raise SweepError(
            f"--vary {key}: a range is START:STOP:COUNT such as {key}=40mm:290mm:26, "
            f"got {describe_value(spec)} ({missing})"
        )
    items = [s.strip() for s in spec.split(",")]
    if any(not s for s in items):
        raise SweepError(f"--vary {key}: empty value in {describe_value(spec)}")
    written, si = [], []
    for item in items:
        w, x = _value(key, kind, item)
        written.append(w)
        si.append(x)
    return Variation(key, tuple(written), tuple(si), unit)


def _value(key: str, kind: str, item: str) -> tuple[Any, float | None]:
    """One listed value as it goes into the scenario, and its SI value."""
    if kind in units.DIMENSIONS:
        try:
            return item, units.parse(item, kind).si
        except QuantityError as exc:
            raise SweepError(f"--vary {key} {exc.reason}") from None
    if kind in (NUMBER, INTEGER):
        try:
            x = float(item) if kind == NUMBER else int(item)
        except ValueError:
            raise SweepError(f"--vary {key} values must be {kind}s, got {describe_value(item)}") from None
        return x, float(x)
    return item, None


def _range(key: str, kind: str, unit: str, match: re.Match, text: str) -> Variation:
    start, stop, count_text = (match.group(g).strip() for g in ("start", "stop", "count"))
    try:
        count = int(count_text)
    except ValueError:
        raise SweepError(
            f"--vary {key}: COUNT must be an integer >= 1, got {describe_value(count_text)}"
        ) from None
    if not 1 <= count <= MAX_POINTS:
        raise SweepError(f"--vary {key}: COUNT must be in [1, {MAX_POINTS}], got {count}")
    if kind in units.DIMENSIONS:
        try:
            q0, q1 = units.parse(start, kind), units.parse(stop, kind)
        except QuantityError as exc:
            raise SweepError(f"--vary {key} {exc.reason}") from None
        factor = units.parse(f"1 {q0.unit}", kind).si
        numbers = np.linspace(q0.si / factor, q1.si / factor, count)
        written = tuple(f"{x:.12g} {q0.unit}" for x in numbers)
        return Variation(key, written, tuple(units.parse(w, kind).si for w in written), unit)
    if kind not in (NUMBER, INTEGER):
        raise SweepError(
            f"--vary {key}: a range needs numbers or quantities; list the values instead, V1,V2,..."
        )
    try:
        a, b = float(start), float(stop)
    except ValueError:
        raise SweepError(
            f"--vary {key}: START and STOP must be numbers, got {describe_value(text)}"
        ) from None
    numbers = np.linspace(a, b, count)
    if kind == INTEGER:
        if not np.all(numbers == np.round(numbers)):
            raise SweepError(
                f"--vary {key} is an integer key: the range {start}:{stop}:{count} gives non-integers"
            )
        values = tuple(int(x) for x in numbers)
        return Variation(key, values, tuple(float(x) for x in values), unit)
    return Variation(key, tuple(float(x) for x in numbers), tuple(float(x) for x in numbers), unit)


#: The columns of a sweep row after the varied keys, in order.
ROW_COLUMNS = (
    "region",
    "limiting",
    "peak_velocity_m_s",
    "b_min_rest_wedge_m",
    "gap_width_m",
    "gap_area_m2",
    "gap_b_min_m",
    "gap_bridges",
    "gap_velocity_m_s",
    "realised_gap_velocity_m_s",
    "gap_mass_flow_kg_s",
    "outlet_width_m",
    "outlet_area_m2",
    "outlet_b_min_m",
    "outlet_bridges",
    "outlet_velocity_m_s",
    "outlet_mass_flow_kg_s",
    "hopper_volume_m3",
    "t_op_s",
    "t_idle_s",
    "duty_cycle",
    "mean_throughput_kg_s",
    "silo_discharge_time_s",
    "schedule_t_op_s",
    "schedule_t_idle_s",
    "schedule_max_psi",
    "schedule_throughput_kg_s",
    "schedule_status",
)


def sweep_row(scenario: Scenario) -> dict[str, Any]:
    """One point: its closed-form design, its Fig. 6 region, and its schedule through the cycle map."""
    d = design_scenario(scenario)
    m1, m2 = d.gap.mass_flow_kg_s, d.outlet.mass_flow_kg_s
    region = "bridging" if d.gap.bridges or m1 == 0.0 else ("I" if m1 <= m2 else "II")
    rho = scenario.powder.bulk_density_kg_m3
    row: dict[str, Any] = {
        "region": region,
        "limiting": d.limiting,
        "peak_velocity_m_s": d.peak_velocity_m_s,
        "b_min_rest_wedge_m": d.b_min_rest_wedge_m,
        "hopper_volume_m3": d.hopper_volume_m3,
        "realised_gap_velocity_m_s": min(m1, m2) / (rho * d.gap.area_m2),
        "t_op_s": d.t_op_s,
        "t_idle_s": d.t_idle_s,
        "duty_cycle": d.duty_cycle,
        "mean_throughput_kg_s": d.mean_throughput_kg_s,
        "silo_discharge_time_s": d.silo_discharge_time_s,
    }
    for name, neck in (("gap", d.gap), ("outlet", d.outlet)):
        row[f"{name}_width_m"] = neck.width_m
        row[f"{name}_area_m2"] = neck.area_m2
        row[f"{name}_b_min_m"] = neck.b_min_m
        row[f"{name}_bridges"] = neck.bridges
        row[f"{name}_velocity_m_s"] = neck.velocity_m_s
        row[f"{name}_mass_flow_kg_s"] = neck.mass_flow_kg_s
    t_op, t_idle = schedule_times(scenario, d)
    row.update(
        schedule_t_op_s=t_op,
        schedule_t_idle_s=t_idle,
        schedule_max_psi=None,
        schedule_throughput_kg_s=None,
        schedule_status=None,
    )
    if region != "bridging" and t_op is not None and t_idle is not None and math.isfinite(t_idle):
        try:
            r = RampCycleMap([plant_inputs(scenario)]).evaluate(
                t_op, t_idle, psi_max=scenario.control.psi_max
            )
        except EvaluationError:
            pass
        else:
            row.update(
                schedule_max_psi=float(r.max_psi[0]),
                schedule_throughput_kg_s=float(r.mean_throughput_kg_s[0]),
                schedule_status=str(r.status[0]),
            )
    return {k: row[k] for k in ROW_COLUMNS}


def sweep_chunk(scenarios: list[Scenario]) -> list[dict[str, Any]]:
    """A task: the rows of some points."""
    return [sweep_row(s) for s in scenarios]


@dataclass(frozen=True)
class SweepResult:
    """The points of a sweep, their rows (None where not evaluated) and ``status`` ok or interrupted."""

    scenario: Scenario
    variations: tuple[Variation, ...]
    points: tuple[tuple[int, ...], ...]
    rows: tuple[dict[str, Any] | None, ...]
    status: str

    @property
    def columns(self) -> tuple[str, ...]:
        keys: list[str] = []
        for v in self.variations:
            keys.append(v.key)
            if v.si_column != v.key:
                keys.append(v.si_column)
        return (*keys, *ROW_COLUMNS)

    def csv_rows(self) -> list[list[Any]]:
        """Rows of the evaluated points, varied keys first (as written, then SI)."""
        out = []
        for idx, row in zip(self.points, self.rows, strict=True):
            if row is None:
                continue
            head: list[Any] = []
            for v, i in zip(self.variations, idx, strict=True):
                head.append(v.written[i])
                if v.si_column != v.key:
                    head.append(v.si[i])
            out.append(head + [row[k] for k in ROW_COLUMNS])
        return out

    @property
    def done(self) -> int:
        return sum(r is not None for r in self.rows)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.name,
            "source": self.scenario.source,
            "status": self.status,
            "variations": [
                {"key": v.key, "values": list(v.written), "si": list(v.si)} for v in self.variations
            ],
            "columns": list(self.columns),
            "rows": self.csv_rows(),
        }


def points_of(
    scenario: Scenario, variations: tuple[Variation, ...]
) -> tuple[list[tuple[int, ...]], list[Scenario]]:
    """Every point of the grid, parsed: (indices into each variation's values, the scenario)."""
    keys = [v.key for v in variations]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--vary names a key twice: {', '.join(keys)}")
    total = math.prod(len(v.written) for v in variations)
    if total > MAX_POINTS:
        raise SweepError(f"a sweep may have at most {MAX_POINTS} points, got {total}")
    indices = list(itertools.product(*(range(len(v.written)) for v in variations)))
    scenarios = []
    for idx in indices:
        shown = ", ".join(f"{v.key} = {v.written[i]}" for v, i in zip(variations, idx, strict=True))
        values = {v.key: v.value(i) for v, i in zip(variations, idx, strict=True)}
        scenarios.append(scenario.with_values(values, source=f"{scenario.source} with {shown}"))
    return indices, scenarios


def sweep(
    scenario: Scenario,
    variations: list[Variation] | tuple[Variation, ...],
    *,
    runner: Runner | None = None,
    chunk_points: int | None = None,
    parsed: tuple[list[tuple[int, ...]], list[Scenario]] | None = None,
) -> SweepResult:
    """Evaluate every point of the variations' grid (see the module); Ctrl-C keeps the points done.

    ``parsed`` is :func:`points_of` of the same arguments, where the caller has it already.

    Raises
    ------
    SweepError, ScenarioError
        One line, before anything is evaluated, for a bad ``--vary`` or a point
        the loader rejects.
    """
    if not variations:
        raise SweepError("a sweep needs at least one --vary KEY=START:STOP:COUNT")
    variations = tuple(variations)
    indices, scenarios = parsed if parsed is not None else points_of(scenario, variations)
    runner = runner or SerialRunner()
    n = len(scenarios)
    per = chunk_points or max(1, min(64, math.ceil(n / (4 * runner.workers))))
    parts = split(n, math.ceil(n / per))
    tasks = [(scenarios[p],) for p in parts]
    status = "ok"
    try:
        chunks = runner.map(sweep_chunk, tasks, desc="sweep")
        done = [True] * len(tasks)
    except Interrupted as exc:
        chunks, done, status = exc.results, exc.done, "interrupted"
    rows: list[dict[str, Any] | None] = [None] * n
    for p, chunk, ok in zip(parts, chunks, done, strict=True):
        if ok:
            rows[p] = chunk
    return SweepResult(scenario, variations, tuple(indices), tuple(rows), status)
