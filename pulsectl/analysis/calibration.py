"""Fit scenario keys to a rig's own measurements: weighted least squares, standard errors, identifiability.

``pulsectl calibrate SCENARIO --data FILE ... --fit KEY[,KEY...]`` reads CSV files whose
kind their columns tell (:data:`KINDS`), evaluates the model for every measured row through
the code ``design`` and ``simulate`` use, and fits the keys with
:func:`scipy.optimize.least_squares`.

The model of each kind of data:

- **steady flows** and **cycle times**: the closed form of :func:`plant_model.design.design_hopper`
  (Eqs. 6, 14, 27-28, 33-34), evaluated for all rows at once by the same broadcasting
  :mod:`plant_model` functions it calls (:func:`row_flows`; a test holds it equal to
  :func:`pulsectl.scenario.adapters.design_scenario` of each row's scenario). They are exact for
  these data: a steady flow is Eq. 14 at the row's gap, drive and outlet, and the cycle times
  of a Ψ_max schedule with instant drive edges are Eqs. 33-34.
  ``gap_velocity_m_s`` is the realised gap velocity in continuous running, min(ṁ_I, ṁ_II)/(ρ_b·A_gap)
  (what Fig. 6 measures), ``outlet_mass_flow_kg_s`` the outlet's ṁ_II with a full hopper, and
  ``throughput_kg_s`` min(ṁ_I, ṁ_II).
- **load-cell trace**: the event-driven plant (:class:`pulsectl.simulation.run.Simulation`
  with its in-memory recorder), run to the last measured instant; the load cells weigh silo
  plus the volume below the gap. With a ``drive_on`` column the measured drive edges are
  replayed (:class:`ReplayLoop`), else the scenario's own controller runs. The trace is
  needed here, not a cycle evaluator: the load cells see the whole discharge, start-up and
  silo empty included, which only the plant runs exactly.
- **bridging observations**: a smooth penalty on the margin b − b_min of the gap at the row's
  drive: ``softplus(s·(b − b_min)/τ)`` with s = +1 where the gap was seen bridged (penalising
  b > b_min) and −1 where it flowed, τ = :data:`BRIDGING_SCALE_M` (or the file's
  ``gap_width_m_sigma``). A right observation costs little (exponentially less the clearer
  the margin), a wrong one grows linearly with the margin in units of τ.

Weights and standard errors: every residual is divided by its measurement's σ, given per
row as a column ``<measured column>_sigma``; without one, each file's σ is estimated from its
own residuals at a first optimum (s_k² = RSS_k / (n_k − p·n_k/N), N the rows of all such
files) and the fit is repeated once with those weights. The covariance is then (JᵀJ)⁻¹ of
the weighted Jacobian at the optimum, which for one file is s²(JᵀJ)⁻¹ with s² the residual
variance. Parameters are fitted as log(value/initial) (every fitted quantity is positive);
the standard error of a value is value·σ_log (first order).

``identifiable`` is false, with a warning naming the parameters and what would separate
them, where cond(JᵀJ) of the log-scaled, weighted Jacobian exceeds :data:`MAX_CONDITION`,
a correlation exceeds :data:`MAX_CORRELATION` in magnitude, or a parameter's log standard
error exceeds :data:`MAX_LOG_STD_ERROR` (the data hardly depend on it: known to a factor e at best).

A key that ends at one of its bounds (``KEY=LOW:HIGH``; least_squares' ``active_mask``, or within
:data:`BOUND_RTOL` of the bound) is not estimated by the data: they want a value beyond the bound,
and the optimum is not interior, so (JᵀJ)⁻¹ is no covariance for it. Such a key gets a warning
naming it, the bound and its value, its standard error is None (null in JSON) and its
correlations too; it is held at the bound for the rest, as in a reduced (projected) problem:
the standard errors, correlations and identifiability checks of the other keys are those of a
fit with it fixed there, and it takes no degree of freedom from the residual variance.
``identifiable`` is then false. A key the data hardly depend on is reported as that, not as at
a bound. Without ``=LOW:HIGH`` a key is unbounded (log(value) is free), so no bound is hit.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import simpy
from scipy.optimize import least_squares

from plant_model.bridge import CONE, WEDGE, powder_minimum_outlet_width
from plant_model.discharge import steady_discharge_velocity
from plant_model.hopper import (
    annular_gap_area,
    frustum_volume,
    idle_time,
    mass_flow,
    operation_time,
    outlet_area,
)
from plant_model.plant import HopperPlant
from plant_model.vibration import peak_velocity
from pulsectl import units
from pulsectl.analysis.sweep import SweepError, parse_vary
from pulsectl.errors import PulsectlError, ScenarioError, describe_value, one_line
from pulsectl.files import dumps_toml, new_figure, save_png
from pulsectl.scenario.load import (
    _parse_section,  # the loader's own parse of one section
    apply_overrides,
    parse_scenario,
)
from pulsectl.scenario.schema import NUMBER
from pulsectl.scenario.sections import SECTIONS
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.run import Simulation

#: cond(JᵀJ) above which the data cannot tell the fitted parameters apart (cond(J) > 1e5).
MAX_CONDITION = 1e10
#: |correlation| above which two parameters are reported as not separable.
MAX_CORRELATION = 0.95
#: A log-space standard error above this: the value is not determined even to a factor e.
MAX_LOG_STD_ERROR = 1.0
#: A fitted value within this relative distance of a bound is at it (least_squares' trf stops strictly
#: inside; its own ``active_mask`` uses 1e-8 of the log value). Far below any statistical resolution.
BOUND_RTOL = 1e-6
#: τ of the bridging penalty, in m, where the file gives no ``gap_width_m_sigma``.
BRIDGING_SCALE_M = 0.005
#: The losses of least_squares offered by ``--loss`` (linear is plain least squares).
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
#: Scale of the log parameters for least_squares (``x_scale``): its first trust region is this wide,
#: a change of about 35 %. With 1 (a factor e) the first step of a trace fit with a level probe
#: could leap into a hopper that runs full, where Ψ hardly depends on the volume, and stall there.
FIRST_STEP_LOG = 0.3
#: Relative σ of the first stage where a file gives none (only the weights between files).
FIRST_STAGE_RELATIVE_SIGMA = 0.01

STEADY_MEASURED = ("gap_velocity_m_s", "outlet_mass_flow_kg_s", "throughput_kg_s")
#: The data kinds: their required columns, the measured columns, the optional columns.
KINDS: dict[str, dict[str, tuple[str, ...]]] = {
    "load_cell_trace": {
        "required": ("t_s", "load_cell_mass_kg"),
        "measured": ("load_cell_mass_kg", "level_psi"),
        "optional": ("drive_on", "level_psi"),
    },
    "bridging": {
        "required": ("gap_width_m", "frequency_hz", "amplitude_m", "bridged"),
        "measured": ("bridged",),
        "optional": ("outlet_width_m",),
    },
    "steady_flows": {
        "required": ("gap_width_m", "frequency_hz", "amplitude_m"),
        "measured": STEADY_MEASURED,
        "optional": ("outlet_width_m",),
    },
    "cycle_times": {
        "required": ("gap_width_m", "t_op_s", "t_idle_s"),
        "measured": ("t_op_s", "t_idle_s"),
        "optional": ("frequency_hz", "amplitude_m", "outlet_width_m"),
    },
}
KIND_NAMES = {
    "load_cell_trace": "a load-cell trace",
    "bridging": "bridging observations",
    "steady_flows": "steady flows",
    "cycle_times": "cycle times",
}
#: What separates a parameter from the others, for the identifiability warning.
SEPARATED_BY = {
    "hopper.volume_below_gap": (
        "the silo load cells see only ṁ_II: add measured cycle times (t_op_s, t_idle_s), "
        "a weighed vibrating hopper or a level probe (level_psi, with drive_on)"
    ),
    "powder.permeation_size": "add steady flows (gap velocity or outlet mass flow) at several widths",
    "powder.porosity": "add a measured bulk porosity, or flows in both laminar and turbulent permeation",
    "powder.tensile_strength": "add bridging observations at rest and at several drive settings",
    "vibration.k_inf": "add bridging observations (the smallest gap that flows) at several peak velocities",
    "vibration.v_c": "add bridging observations (the smallest gap that flows) at several peak velocities",
    "drive.amplitude": "add an accelerometer on the hopper",
}


class CalibrationError(PulsectlError, ValueError):
    """Bad ``--fit``, ``--data`` or a fit that cannot go on; one line naming the file or option."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


# --------------------------------------------------------------------------- --fit


@dataclass(frozen=True)
class FitKey:
    """One fitted key: its SI unit, and bounds in SI (None: unbounded)."""

    key: str
    unit: str
    low: float | None = None
    high: float | None = None


def parse_fit(texts: Sequence[str]) -> tuple[FitKey, ...]:
    """``--fit KEY[,KEY...]`` (repeatable), each optionally ``KEY=LOW:HIGH`` in the key's unit.

    Bounds are parsed as ``pulsectl sweep --vary KEY=LOW,HIGH`` parses values.

    >>> k = parse_fit(["powder.permeation_size=10um:100um,hopper.volume_below_gap"])
    >>> [(x.key, x.unit) for x in k], round(k[0].low * 1e6, 9), round(k[0].high * 1e6, 9), k[1].low
    ([('powder.permeation_size', 'm'), ('hopper.volume_below_gap', 'm^3')], 10.0, 100.0, None)
    """
    keys: list[FitKey] = []
    for text in texts:
        for item in (s.strip() for s in text.split(",")):
            if not item:
                raise CalibrationError(f"--fit has an empty key in {describe_value(text)}")
            key, sep, bounds = (s.strip() for s in item.partition("="))
            low = high = None
            try:
                if sep:
                    lo, colon, hi = (s.strip() for s in bounds.partition(":"))
                    if not colon or not lo or not hi:
                        raise CalibrationError(
                            f"--fit {key}: bounds must be LOW:HIGH in the key's unit, "
                            f"got {describe_value(bounds)}"
                        )
                    v = parse_vary(f"{key}={lo},{hi}")
                else:
                    v = None
                    _check_key(key)
            except SweepError as exc:
                raise CalibrationError(str(exc).replace("--vary", "--fit", 1)) from None
            except ScenarioError as exc:
                raise CalibrationError(str(exc).replace("--vary:", "--fit:", 1)) from None
            spec = SECTIONS[key.rpartition(".")[0]].keys[key.rpartition(".")[2]]
            if spec.kind not in units.DIMENSIONS and spec.kind != NUMBER:
                raise CalibrationError(
                    f"--fit {key}: only quantities and numbers can be fitted, it is a {spec.kind}"
                )
            unit = units.DIMENSIONS[spec.kind].si_unit if spec.kind in units.DIMENSIONS else ""
            if sep and v is not None:
                low, high = v.si
                if not (low is not None and high is not None and 0.0 < low < high):
                    raise CalibrationError(
                        f"--fit {key}: bounds must be 0 < LOW < HIGH, got {describe_value(bounds)}"
                    )
            keys.append(FitKey(key, unit, low, high))
    names = [k.key for k in keys]
    if not keys:
        raise CalibrationError("--fit needs at least one key, such as powder.permeation_size")
    if len(set(names)) != len(names):
        raise CalibrationError(f"--fit names a key twice: {', '.join(names)}")
    return tuple(keys)


def _check_key(key: str) -> None:
    """A key the schema knows, with its section (else the loader's one-line message)."""
    if not key.rpartition(".")[0]:
        raise CalibrationError(f"--fit {key}: give the section too, such as powder.permeation_size")
    apply_overrides({}, {key: None}, source="--fit")


def key_value(scenario: Scenario, key: str) -> float:
    """The SI value a scenario uses for ``key`` (its default or derived value where not written)."""
    derived: dict[str, Callable[[Scenario], float]] = {
        "hopper.volume_below_gap": lambda s: s.hopper.hopper_volume_m3,
        "hopper.gap_width": lambda s: s.hopper.gap_width_m,
        "hopper.outlet_width": lambda s: s.hopper.outlet_width_m,
        "hopper.diameter": lambda s: s.hopper.diameter_m,
        "hopper.half_angle": lambda s: s.hopper.half_angle_rad,
        "drive.amplitude": lambda s: s.drive.amplitude_m,
        "drive.frequency": lambda s: s.drive.frequency_hz,
        "silo.fill_volume": lambda s: s.fill_volume_m3,
        "control.psi_max": lambda s: s.control.psi_max,
    }
    if key in derived:
        return float(derived[key](scenario))
    section, _, name = key.rpartition(".")
    value = _parse_section(scenario.source, section, SECTIONS[section], scenario.raw.get(section))[name]
    if value is None:
        raise CalibrationError(
            f"--fit {key}: {scenario.source} does not give it and it has no default value; "
            "write one to start from"
        )
    return float(value)


def written(fit: FitKey, si: float) -> Any:
    """An SI value as it goes into a scenario file: ``"3.3e-05 m"``, or a bare number."""
    return f"{si:.12g} {fit.unit}" if fit.unit else float(f"{si:.12g}")


def with_values(
    scenario: Scenario, keys: Sequence[FitKey], values: Sequence[float], *, source: str
) -> Scenario:
    """The scenario with the keys set to ``values`` (SI), parsed again: the loader's rules hold."""
    overrides = {k.key: written(k, v) for k, v in zip(keys, values, strict=True)}
    return parse_scenario(apply_overrides(scenario.raw, overrides, source=source), source=source)


# --------------------------------------------------------------------------- data files


@dataclass
class DataSet:
    """One data file: its kind, its columns (float arrays) and what is measured in it."""

    path: str
    kind: str
    columns: dict[str, np.ndarray]
    measured: tuple[str, ...]
    #: A load-cell trace's drive edges (t_s, on) where they are known finer than its rows (a CAN log's
    #: DriveStatus); None: from the ``drive_on`` column.
    drive_edges: list[tuple[float, bool]] | None = None

    @property
    def n(self) -> int:
        return len(next(iter(self.columns.values())))

    def sigma(self, name: str) -> np.ndarray | None:
        return self.columns.get(f"{name}_sigma")


def read_data(path: str | os.PathLike[str], scenario: Scenario) -> DataSet:
    """Read one CSV data file; its kind from its columns; every row checked against the loader's rules."""
    source = os.fspath(path)
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = list(csv.reader(line for line in f if not line.lstrip().startswith("#")))
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise CalibrationError(f"{source}: cannot read the data file ({reason})") from exc
    except csv.Error as exc:
        raise CalibrationError(f"{source}: not a CSV file ({exc})") from exc
    if not rows:
        raise CalibrationError(f"{source}: the data file is empty, a header line is needed")
    header = [h.strip() for h in rows[0]]
    kind = _kind_of(source, set(header))
    spec = KINDS[kind]
    wanted = set(spec["required"]) | set(spec["optional"]) | set(spec["measured"])
    wanted |= {f"{m}_sigma" for m in (*spec["measured"], "gap_width_m")}
    data: dict[str, list[float]] = {h: [] for h in header if h in wanted}
    for line_no, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise CalibrationError(f"{source}: line {line_no} has {len(row)} cells, the header {len(header)}")
        for h, cell in zip(header, row, strict=True):
            if h in data:
                try:
                    x = float(cell)
                except ValueError:
                    raise CalibrationError(
                        f"{source}: line {line_no} column {h} must be a number, "
                        f"got {describe_value(cell.strip())}"
                    ) from None
                if not math.isfinite(x):
                    raise CalibrationError(
                        f"{source}: line {line_no} column {h} must be finite, got {cell.strip()}"
                    )
                data[h].append(x)
    columns = {h: np.array(v, dtype=float) for h, v in data.items()}
    n = len(columns[spec["required"][0]])
    if n == 0:
        raise CalibrationError(f"{source}: the data file has a header but no rows")
    measured = tuple(m for m in spec["measured"] if m in columns)
    ds = DataSet(source, kind, columns, measured)
    _check_rows(ds, scenario)
    return ds


def trace_data(
    source: str,
    columns: dict[str, np.ndarray],
    scenario: Scenario,
    *,
    drive_edges: Sequence[tuple[float, bool]] | None = None,
) -> DataSet:
    """A load-cell trace from columns read elsewhere (a CAN log), checked as a CSV trace's rows are."""
    spec = KINDS["load_cell_trace"]
    missing = [c for c in spec["required"] if c not in columns]
    if missing:
        raise CalibrationError(f"{source}: a load-cell trace needs {', '.join(missing)}")
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    for name, col in cols.items():
        if not np.all(np.isfinite(col)):
            raise CalibrationError(f"{source}: {name} must be finite")
    measured = tuple(m for m in spec["measured"] if m in cols)
    edges = None if drive_edges is None else [(float(t), bool(on)) for t, on in drive_edges]
    ds = DataSet(source, "load_cell_trace", cols, measured, edges)
    _check_rows(ds, scenario)
    return ds


def _kind_of(source: str, header: set[str]) -> str:
    for kind, spec in KINDS.items():
        if set(spec["required"]) <= header and (kind != "steady_flows" or header & set(STEADY_MEASURED)):
            return kind
    lacks = []
    for kind, spec in KINDS.items():
        missing = [c for c in spec["required"] if c not in header]
        if kind == "steady_flows" and not header & set(STEADY_MEASURED):
            missing.append(" or ".join(STEADY_MEASURED))
        lacks.append(f"as {KIND_NAMES[kind]} it lacks {', '.join(missing)}")
    got = ", ".join(sorted(header)) or "none"
    raise CalibrationError(f"{source}: its columns ({got}) fit no kind of data: {'; '.join(lacks)}")


def _check_rows(ds: DataSet, scenario: Scenario) -> None:
    """Rules on the rows: sigma > 0, times increasing, 0/1 flags, and each row's scenario loads."""
    c = ds.columns
    for name, col in c.items():
        if name.endswith("_sigma") and not np.all(col > 0):
            raise CalibrationError(f"{ds.path}: column {name} must be > 0, got {col[~(col > 0)][0]:g}")
    for flag in ("bridged", "drive_on"):
        if flag in c and not np.all((c[flag] == 0) | (c[flag] == 1)):
            raise CalibrationError(
                f"{ds.path}: column {flag} must be 0 or 1, "
                f"got {c[flag][(c[flag] != 0) & (c[flag] != 1)][0]:g}"
            )
    if ds.kind == "load_cell_trace":
        t = c["t_s"]
        if t[0] < 0 or np.any(np.diff(t) <= 0):
            raise CalibrationError(f"{ds.path}: column t_s must start at >= 0 s and increase strictly")
        return
    drive = ("frequency_hz", "amplitude_m")
    for i in range(ds.n):
        overrides: dict[str, object] = {"hopper.gap_width": f"{float(c['gap_width_m'][i])!r} m"}
        if "outlet_width_m" in c:
            overrides["hopper.outlet_width"] = f"{float(c['outlet_width_m'][i])!r} m"
        if all(d in c for d in drive):
            overrides["drive.frequency"] = f"{float(c['frequency_hz'][i])!r} Hz"
            overrides["drive.amplitude"] = f"{float(c['amplitude_m'][i])!r} m"
            overrides["drive.static_moment"] = None
        where = f"{ds.path}: line {i + 2}"
        try:
            parse_scenario(apply_overrides(scenario.raw, overrides, source=where), source=where)
        except ScenarioError as exc:
            raise CalibrationError(str(exc)) from None


# --------------------------------------------------------------------------- the model


def row_flows(scenario: Scenario, ds: DataSet) -> dict[str, np.ndarray]:
    """The closed form of ``design_hopper`` at every row of a data set, broadcast (see the module).

    Returns ṁ_I and ṁ_II (kg/s), the realised gap velocity (m/s), the gap's b_min (m), t_op and
    t_idle (s, Eqs. 33-34 at the scenario's Ψ_max).
    """
    c, h, p, air = ds.columns, scenario.hopper, scenario.powder, scenario.air
    n = ds.n
    gap = c["gap_width_m"]
    outlet = c.get("outlet_width_m", np.full(n, h.outlet_width_m))
    f = c.get("frequency_hz", np.full(n, scenario.drive.frequency_hz))
    a = c.get("amplitude_m", np.full(n, scenario.drive.amplitude_m))
    v_peak = peak_velocity(f, a)
    rest = powder_minimum_outlet_width([WEDGE, CONE], half_angle_rad=h.half_angle_rad, powder=p)
    b_min_gap = scenario.vibration.b_min(v_peak, shape=WEDGE, b_min_rest_wedge_m=rest[0])
    b_min_out = scenario.vibration.b_min(v_peak, shape=CONE, b_min_rest_wedge_m=rest[0])
    common = dict(
        half_angle_rad=h.half_angle_rad,
        bulk_density_kg_m3=p.bulk_density_kg_m3,
        porosity=p.porosity,
        permeation_size_m=p.permeation_size_m,
        fluid_density_kg_m3=air.density_kg_m3,
        viscosity_pa_s=air.viscosity_pa_s,
    )
    widths = np.concatenate([gap, outlet])
    b_mins = np.concatenate([b_min_gap, b_min_out])
    shapes = np.concatenate([np.full(n, WEDGE), np.full(n, CONE)])
    v = steady_discharge_velocity(widths, b_mins, shape=shapes, **common)
    a_gap = annular_gap_area(h.diameter_m, gap)
    m1 = mass_flow(p.bulk_density_kg_m3, a_gap, v[:n])
    m2 = mass_flow(p.bulk_density_kg_m3, outlet_area(outlet), v[n:])
    rho, psi = p.bulk_density_kg_m3, scenario.control.psi_max
    volume = (
        np.full(n, h.volume_below_gap_m3)
        if h.volume_below_gap_m3 is not None
        else frustum_volume(h.diameter_m, outlet, h.half_angle_rad)
    )
    # Finite where the model says "continuous" or "never": the fit needs finite residuals.
    excess = np.maximum(m1 - m2, 1e-9 * np.maximum(m2, 1e-12))
    return {
        "gap_mass_flow_kg_s": m1,
        "outlet_mass_flow_kg_s": m2,
        "throughput_kg_s": np.minimum(m1, m2),
        "gap_velocity_m_s": np.minimum(m1, m2) / (rho * a_gap),
        "gap_b_min_m": b_min_gap,
        "t_op_s": operation_time(psi, rho, volume, m2 + excess, m2),
        "t_idle_s": idle_time(psi, rho, volume, np.maximum(m2, 1e-12)),
    }


class ReplayLoop:
    """A run's loop that replays measured drive edges instead of a controller (``drive_on`` column)."""

    name = "replay"

    def __init__(self, t_s: np.ndarray, drive_on: np.ndarray) -> None:
        on = drive_on.astype(bool)
        change = np.flatnonzero(np.r_[True, on[1:] != on[:-1]])
        self.edges = [(float(t_s[i]), bool(on[i])) for i in change]
        self.cycle_starts_s: list[float] = []

    @classmethod
    def from_edges(cls, edges: Sequence[tuple[float, bool]]) -> ReplayLoop:
        """The loop of known drive edges (t_s, on), in time order."""
        loop = cls.__new__(cls)
        loop.edges = [(float(t), bool(on)) for t, on in edges]
        loop.cycle_starts_s = []
        return loop

    def start(self, env: simpy.Environment, plant: HopperPlant, controller: Any, scenario: Scenario) -> None:
        frequency = scenario.drive.frequency_hz

        def replay():
            for t, run in self.edges:
                yield env.timeout(max(t - env.now, 0.0))
                if run:
                    self.cycle_starts_s.append(env.now)
                plant.command(run, frequency)

        env.process(replay())

    def summary(self) -> dict[str, Any]:
        return {}


def trace_model(scenario: Scenario, ds: DataSet) -> dict[str, np.ndarray]:
    """The load cells (silo + volume below the gap, kg) and Ψ at the measured instants, by the plant.

    The plant of the model is the nominal scenario, the one whose keys are fitted: a ``[truth]``
    (the simulated plant's own values) takes no part in a fit.
    """
    scenario = dataclasses.replace(scenario, truth=None)
    t = ds.columns["t_s"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else max(float(t[0]), 1.0)
    if ds.drive_edges is not None:
        loop = ReplayLoop.from_edges(ds.drive_edges)
    elif "drive_on" in ds.columns:
        loop = ReplayLoop(t, ds.columns["drive_on"])
    else:
        loop = None
    result = Simulation(scenario, until_s=max(float(t[-1]), dt), sample_interval_s=dt, loop=loop).run()
    if result.status == "interrupted":
        # A Ctrl-C inside the plant's run ends it short of the trace: that is no evaluation of the
        # model, so the fit stops and keeps its best point, as on a Ctrl-C anywhere else in it.
        raise KeyboardInterrupt
    tr = result.trace
    assert tr is not None  # the in-memory recorder keeps the trace
    ts = tr["t_s"]
    keep = np.r_[ts[1:] > ts[:-1], True]  # the last row of each instant
    load = tr["silo_mass_kg"][keep] + tr["hopper_mass_kg"][keep]
    return {
        "load_cell_mass_kg": np.interp(t, ts[keep], load),
        "level_psi": np.interp(t, ts[keep], tr["psi"][keep]),
    }


def model_of(scenario: Scenario, ds: DataSet) -> dict[str, np.ndarray]:
    """The model's values of every measured column of ``ds`` (bridging: the margin b − b_min, m)."""
    if ds.kind == "load_cell_trace":
        return trace_model(scenario, ds)
    flows = row_flows(scenario, ds)
    if ds.kind == "bridging":
        return {"bridged": ds.columns["gap_width_m"] - flows["gap_b_min_m"]}
    return flows


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


@dataclass
class _Group:
    """One measured column of one file: its residuals' σ (per row) and whether it was given."""

    ds: DataSet
    column: str
    sigma: np.ndarray
    given: bool


def _groups(datasets: Sequence[DataSet]) -> list[_Group]:
    groups = []
    for ds in datasets:
        for m in ds.measured:
            if ds.kind == "bridging":
                s = ds.sigma("gap_width_m")
                groups.append(_Group(ds, m, s if s is not None else np.full(ds.n, BRIDGING_SCALE_M), True))
                continue
            s = ds.sigma(m)
            if s is not None:
                groups.append(_Group(ds, m, s, True))
            else:
                scale = float(np.sqrt(np.mean(ds.columns[m] ** 2))) or 1.0
                groups.append(_Group(ds, m, np.full(ds.n, FIRST_STAGE_RELATIVE_SIGMA * scale), False))
    return groups


def _group_residuals(g: _Group, model: dict[str, np.ndarray]) -> np.ndarray:
    """Weighted residuals of one group (bridging: the softplus penalty, in units of τ)."""
    if g.ds.kind == "bridging":
        sign = np.where(g.ds.columns["bridged"] == 1, 1.0, -1.0)
        return _softplus(sign * model["bridged"] / g.sigma)
    return (model[g.column] - g.ds.columns[g.column]) / g.sigma


# --------------------------------------------------------------------------- the fit


@dataclass
class CalibrationResult:
    """The fitted keys, their standard errors and correlation, the residuals per file, and warnings."""

    keys: tuple[FitKey, ...]
    initial: np.ndarray
    values: np.ndarray
    std_errors: np.ndarray | None
    correlation: np.ndarray | None
    residuals: list[dict[str, Any]]
    identifiable: bool
    warnings: list[str]
    status: str
    scenario: Scenario
    evaluations: int
    series: list[dict[str, Any]] = field(default_factory=list)
    #: Per key: -1 at its lower bound, +1 at its upper bound, 0 inside (or unbounded).
    at_bound: np.ndarray | None = None

    def bound_of(self, i: int) -> str | None:
        """``"upper bound 4e-05 m"`` where key ``i`` ended at a bound, else None."""
        side = 0 if self.at_bound is None else int(self.at_bound[i])
        return _bound_text(self.keys[i], side) if side else None

    def to_dict(self, calibrated_scenario: str | None) -> dict[str, Any]:
        """The JSON of ``pulsectl calibrate --json`` (SI units)."""
        params = {}
        for i, k in enumerate(self.keys):
            se = None if self.std_errors is None else float(self.std_errors[i])
            params[k.key] = {
                "value": float(self.values[i]),
                "std_error": se if se is not None and math.isfinite(se) else None,
                "initial": float(self.initial[i]),
                "unit": k.unit,
            }
        corr = None if self.correlation is None else [[_finite(x) for x in row] for row in self.correlation]
        return {
            "parameters": params,
            "correlation": corr,
            "residuals": self.residuals,
            "identifiable": self.identifiable,
            "warnings": list(self.warnings),
            "calibrated_scenario": calibrated_scenario,
        }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class _Objective:
    """The weighted residuals at log-scaled parameters; keeps the best point (for Ctrl-C)."""

    def __init__(self, scenario, keys, datasets, groups, on_progress) -> None:
        self.scenario, self.keys, self.datasets, self.groups = scenario, keys, datasets, groups
        self.initial = np.array([key_value(scenario, k.key) for k in keys])
        for k, x0 in zip(keys, self.initial, strict=True):
            if not x0 > 0:
                raise CalibrationError(
                    f"--fit {k.key}: the scenario's value must be > 0 to fit it, got {x0:g}"
                )
        self.on_progress = on_progress
        self.evaluations = 0
        self.best: tuple[float, np.ndarray] | None = None

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.initial * np.exp(x)

    def scenario_at(self, x: np.ndarray) -> Scenario:
        vals = self.values(x)
        shown = ", ".join(f"{k.key} = {written(k, v)}" for k, v in zip(self.keys, vals, strict=True))
        source = f"{self.scenario.source} with {shown}"
        try:
            return with_values(self.scenario, self.keys, vals, source=source)
        except ScenarioError as exc:
            raise CalibrationError(
                f"the fit went where the loader refuses: {exc}; give bounds KEY=LOW:HIGH in --fit"
            ) from None

    def models(self, x: np.ndarray) -> list[dict[str, np.ndarray]]:
        sc = self.scenario_at(x)
        return [model_of(sc, ds) for ds in self.datasets]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        models = dict(zip((id(d) for d in self.datasets), self.models(x), strict=True))
        r = np.concatenate([_group_residuals(g, models[id(g.ds)]) for g in self.groups])
        self.evaluations += 1
        if not np.all(np.isfinite(r)):
            raise CalibrationError(
                "the model gave a non-finite value at " + self._at(x) + "; give tighter bounds"
            )
        cost = float(r @ r)
        if self.best is None or cost < self.best[0]:
            self.best = (cost, x.copy())
        if self.on_progress is not None:
            self.on_progress(self.evaluations, cost)
        return r

    def _at(self, x):
        return ", ".join(f"{k.key} = {written(k, v)}" for k, v in zip(self.keys, self.values(x), strict=True))


class _Jacobian:
    """Forward differences of the weighted residuals in the log parameters (backward at an upper bound).

    Our own rather than least_squares' ``2-point``: with a bounded parameter beside an unbounded
    one (method trf) that returned a zero column for the bounded one, so the fit never moved it.
    """

    #: Step in log(value): a relative change of 1e-5, far above the model's rounding, below its curvature.
    STEP = 1e-5

    def __init__(self, objective: _Objective, lb: np.ndarray, ub: np.ndarray) -> None:
        self.objective, self.lb, self.ub = objective, lb, ub

    def __call__(self, x: np.ndarray) -> np.ndarray:
        f0 = self.objective(x)
        cols = []
        for j in range(len(x)):
            h = self.STEP if x[j] + self.STEP <= self.ub[j] else -self.STEP
            xj = x.copy()
            xj[j] += h
            cols.append((self.objective(xj) - f0) / h)
        return np.column_stack(cols)


def calibrate(
    scenario: Scenario,
    datasets: Sequence[DataSet],
    keys: Sequence[FitKey],
    *,
    loss: str = "linear",
    on_progress: Callable[[int, float], None] | None = None,
) -> CalibrationResult:
    """Fit ``keys`` of ``scenario`` to ``datasets`` (see the module); Ctrl-C keeps the best point so far."""
    if loss not in LOSSES:
        raise CalibrationError(f"--loss must be one of {', '.join(LOSSES)}, got {describe_value(loss)}")
    if not datasets:
        raise CalibrationError("calibrate needs at least one --data FILE or --can-log FILE")
    keys = tuple(keys)
    groups = _groups(datasets)
    obj = _Objective(scenario, keys, datasets, groups, on_progress)
    p = len(keys)
    n_rows = sum(len(g.sigma) for g in groups)
    if n_rows < p:
        raise CalibrationError(f"{n_rows} measured values cannot determine {p} parameters")
    lb = np.array(
        [-np.inf if k.low is None else math.log(k.low / x0) for k, x0 in zip(keys, obj.initial, strict=True)]
    )
    ub = np.array(
        [np.inf if k.high is None else math.log(k.high / x0) for k, x0 in zip(keys, obj.initial, strict=True)]
    )
    x0 = np.clip(np.zeros(p), lb + 1e-9 * (np.isfinite(lb)), ub - 1e-9 * (np.isfinite(ub)))
    warnings: list[str] = []
    status = "ok"
    jac = _Jacobian(obj, lb, ub)
    try:
        fit = least_squares(
            obj, x0, jac=jac, bounds=(lb, ub), method="trf", loss="linear", x_scale=FIRST_STEP_LOG
        )
        estimated = [g for g in groups if not g.given]
        if estimated:
            # A key held at its bound takes no degree of freedom from the residual variance.
            pinned = np.count_nonzero(_bound_sides(fit.x, lb, ub, fit.active_mask))
            _reweight(groups, estimated, fit.fun, p - pinned)
        # One file of unknown σ under plain least squares: its weights scale uniformly, the optimum
        # stays where it is (only the Jacobian below sees the new σ).
        uniform = len(estimated) == len(groups) == 1 and loss == "linear"
        if (estimated and not uniform) or loss != "linear":
            fit = least_squares(
                obj, fit.x, jac=jac, bounds=(lb, ub), method="trf", loss=loss, x_scale=FIRST_STEP_LOG
            )
        x = fit.x
        if not fit.success:
            warnings.append(f"the fit did not converge: {fit.message}")
        # Standard errors from the Jacobian of the weighted residuals at the optimum (with a robust
        # loss too: the covariance of the weighted least-squares estimate at that point).
        j = jac(x)
        flat = _hardly_depend(j)
        left = "its initial value"
        if flat.any() and abs(x[flat]).max() > 0:
            # Where the data do not depend on a key, the optimizer's last step is noise: keep its
            # initial value (the others barely move, their Jacobian columns do not see it).
            x = np.where(flat, np.clip(0.0, lb, ub), x)
            if np.any(np.clip(0.0, lb, ub)[flat] != 0.0):
                left = "its initial value, or the bound nearest it"
            j = jac(x)
            flat = _hardly_depend(j)
        # A key the data hardly depend on is reported as that, whatever bound the optimizer left it at.
        sides = np.where(flat, 0, _bound_sides(x, lb, ub, fit.active_mask))
        if sides.any():
            # On the bound itself, not 1e-9 inside it where trf stopped: the value written is the bound.
            snapped = _on_bounds(x, sides, lb, ub)
            if np.any(snapped != x):
                x = snapped
                j = jac(x)
        se_log, corr, ident, why = _uncertainty(j, keys, fixed=sides != 0)
        why = [w + f" (left at {left})" if "hardly depend on" in w else w for w in why]
        warnings += [_bound_warning(k, side) for k, side in zip(keys, sides, strict=True) if side] + why
    except KeyboardInterrupt:
        status = "interrupted"
        warnings.append("interrupted (Ctrl-C): the values are the best point so far, without standard errors")
        x = obj.best[1] if obj.best is not None else x0
        se_log, corr, ident = None, None, False
        sides = _bound_sides(x, lb, ub)
        x = _on_bounds(x, sides, lb, ub)
        warnings += [
            _bound_warning(k, side, with_errors=False) for k, side in zip(keys, sides, strict=True) if side
        ]
    values = obj.values(x)
    fitted = obj.scenario_at(x)
    models = [model_of(fitted, ds) for ds in datasets]
    residuals, series = _residual_summary(datasets, models, groups)
    std = None if se_log is None else values * se_log
    return CalibrationResult(
        keys=keys,
        initial=obj.initial,
        values=values,
        std_errors=std,
        correlation=corr,
        residuals=residuals,
        identifiable=ident,
        warnings=warnings,
        status=status,
        scenario=fitted,
        evaluations=obj.evaluations,
        series=series,
        at_bound=sides,
    )


def _bound_sides(
    x: np.ndarray, lb: np.ndarray, ub: np.ndarray, active_mask: np.ndarray | None = None
) -> np.ndarray:
    """Per log parameter: -1 at its lower bound, +1 at its upper, 0 inside.

    At a bound: least_squares says so (``active_mask``), or the value is within :data:`BOUND_RTOL`
    of it (x is log(value/initial), so a relative distance in the value is a distance in x).
    """
    sides = np.zeros(len(x), dtype=int) if active_mask is None else np.asarray(active_mask, dtype=int)
    with np.errstate(invalid="ignore"):
        sides = np.where(np.isfinite(lb) & (x - lb <= BOUND_RTOL), -1, sides)
        sides = np.where(np.isfinite(ub) & (ub - x <= BOUND_RTOL), 1, sides)
    return sides


def _on_bounds(x: np.ndarray, sides: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``x`` with each key at a bound (``sides`` of :func:`_bound_sides`) put on it exactly."""
    return np.where(sides < 0, lb, np.where(sides > 0, ub, x))


def _bound_text(k: FitKey, side: int) -> str:
    """``"upper bound 4e-05 m"``: the bound a key ended at (side +1 upper, -1 lower), in SI as the JSON."""
    value = k.high if side > 0 else k.low
    return f"{'upper' if side > 0 else 'lower'} bound {value:.6g} {k.unit}".rstrip()


def _bound_warning(k: FitKey, side: int, *, with_errors: bool = True) -> str:
    """One line: the key, the bound and its value, what it means (and what its standard error is)."""
    text = (
        f"at bound: {k.key} ended at its {_bound_text(k, side)}: the data want a value "
        f"{'above' if side > 0 else 'below'} it; widen the bound (--fit {k.key}=LOW:HIGH), or the model "
        "or the data are off"
    )
    if with_errors:
        text += (
            "; it is not identified by the data, so it has no standard error, and the other keys' "
            "standard errors are those with it held at this bound"
        )
    return text


def _reweight(groups: list[_Group], estimated: list[_Group], r: np.ndarray, p: int) -> None:
    """Each file's σ from its own residuals at the first optimum: s_k² = RSS_k / (n_k − p·n_k/N)."""
    offsets = np.cumsum([0] + [len(g.sigma) for g in groups])
    total = sum(len(g.sigma) for g in estimated)
    for i, g in enumerate(groups):
        if g.given:
            continue
        res = r[offsets[i] : offsets[i + 1]] * g.sigma  # back to the measured unit
        n = len(res)
        dof = n - p * n / total
        s = math.sqrt(float(res @ res) / dof) if dof > 0 else 0.0
        if not s > 0:
            s = float(g.sigma[0]) * 1e-6 or 1e-12  # an exact fit: any small σ
        g.sigma = np.full(n, s)


def _hardly_depend(jac: np.ndarray) -> np.ndarray:
    """Per key: the data hardly depend on it, even alone (the others held) it is not known to a factor e."""
    with np.errstate(divide="ignore"):
        alone = 1.0 / np.sqrt(np.einsum("ij,ij->j", jac, jac))
    return ~(alone <= MAX_LOG_STD_ERROR)


def _uncertainty(
    jac: np.ndarray, keys: Sequence[FitKey], *, fixed: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, bool, list[str]]:
    """:func:`_free_uncertainty` of the keys not ``fixed`` (at a bound); NaN (null) for the fixed ones.

    A fixed key is held where it is, as in the reduced problem of a bound-constrained fit: the
    others' covariance is (J_freeᵀJ_free)⁻¹, their correlations with it NaN (its diagonal 1), and
    ``identifiable`` is false (a key at its bound is not identified by the data).
    """
    p = len(keys)
    fixed = np.zeros(p, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    free = np.flatnonzero(~fixed)
    se = np.full(p, np.nan)
    corr = np.full((p, p), np.nan)
    np.fill_diagonal(corr, 1.0)
    if free.size == 0:
        return se, corr, False, []
    se_free, corr_free, ident, why = _free_uncertainty(jac[:, free], [keys[i] for i in free])
    se[free] = se_free
    corr[np.ix_(free, free)] = corr_free
    return se, corr, ident and not fixed.any(), why


def _free_uncertainty(
    jac: np.ndarray, keys: Sequence[FitKey]
) -> tuple[np.ndarray, np.ndarray, bool, list[str]]:
    """Log-space standard errors and the correlation from (JᵀJ)⁻¹; whether the data tell the keys apart."""
    names = [k.key for k in keys]
    jtj = jac.T @ jac
    eig = np.linalg.eigvalsh(jtj)
    cond = math.inf if eig[0] <= 0 else float(eig[-1] / eig[0])
    cov = np.linalg.pinv(jtj)
    with np.errstate(invalid="ignore", divide="ignore"):
        diag = np.diag(cov).copy()
        diag[np.diag(jtj) <= 0] = np.inf
        se = np.sqrt(np.where(diag >= 0, diag, np.inf))
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = np.nan
    corr[~np.isfinite(se), :] = corr[:, ~np.isfinite(se)] = np.nan
    np.fill_diagonal(corr, 1.0)
    warnings: list[str] = []
    flat = [n for n, f in zip(names, _hardly_depend(jac), strict=True) if f]
    se[[n in flat for n in names]] = np.inf
    corr[~np.isfinite(se), :] = corr[:, ~np.isfinite(se)] = np.nan
    np.fill_diagonal(corr, 1.0)
    for n in flat:
        warnings.append(
            f"not identifiable: the data hardly depend on {n} (its value is not known even to a factor e); "
            f"{SEPARATED_BY.get(n, 'add a measurement that depends on it')}"
        )
    pairs = [
        (names[i], names[j], corr[i, j])
        for i in range(len(names))
        for j in range(i + 1, len(names))
        if math.isfinite(corr[i, j])
        and abs(corr[i, j]) > MAX_CORRELATION
        and names[i] not in flat
        and names[j] not in flat
    ]
    for a, b, c in pairs:
        hint = SEPARATED_BY.get(b, SEPARATED_BY.get(a, "add a measurement that depends on one only"))
        warnings.append(
            f"not identifiable: the data cannot tell {a} and {b} apart (correlation {c:+.3f}); "
            f"to separate them, {hint}"
        )
    if cond > MAX_CONDITION and not flat and not pairs:
        warnings.append(
            f"not identifiable: JᵀJ is singular (condition number {cond:.3g} > {MAX_CONDITION:.0e}) for "
            f"{', '.join(names)}; add measurements that depend on each of them differently"
        )
    return se, corr, not warnings, warnings


def _residual_summary(datasets, models, groups) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per file and measured column: kind, n, rms of fitted − measured in the column's unit.

    A file that measures two quantities (a gap velocity and an outlet mass flow, say) has one
    entry for each, named by ``column``: their units differ, so one rms of both would mean
    nothing. Bridging observations: the rms of the margins on the wrong side of b_min, in m.
    """
    out, series = [], []
    for ds, model in zip(datasets, models, strict=True):
        x = ds.columns["t_s"] if ds.kind == "load_cell_trace" else ds.columns["gap_width_m"]
        for m in ds.measured:
            if ds.kind == "bridging":
                sign = np.where(ds.columns["bridged"] == 1, 1.0, -1.0)
                r = np.maximum(sign * model["bridged"], 0.0)  # metres on the wrong side of b_min
                fitted = (model["bridged"] <= 0).astype(float)
            else:
                r = model[m] - ds.columns[m]
                fitted = model[m]
            series.append(
                {
                    "file": ds.path,
                    "kind": ds.kind,
                    "column": m,
                    "x": x,
                    "measured": ds.columns[m],
                    "fitted": fitted,
                }
            )
            rms = math.sqrt(float(r @ r) / len(r))
            out.append({"file": ds.path, "kind": ds.kind, "n": ds.n, "rms": rms, "column": m})
    return out, series


# --------------------------------------------------------------------------- outputs


def calibrated_toml(
    result: CalibrationResult,
    data_files: Sequence[str],
    *,
    when: datetime.datetime | None = None,
    dated: bool = True,
    source: str | None = None,
) -> str:
    """The scenario with the fitted values, as TOML, headed by a comment block on the fit.

    ``dated=False`` leaves the date out (a generated file that should not change from run to run);
    ``source`` names the scenario fitted from (default: the path it was read from).
    """
    when = when or datetime.datetime.now(datetime.UTC)
    lines = [
        f"# Calibrated by pulsectl calibrate on {when.strftime('%Y-%m-%d %H:%M UTC')}"
        if dated
        else "# Calibrated by pulsectl calibrate",
        f"# from {source or result.scenario.source.split(' with ')[0]}",
        f"# data: {', '.join(os.path.basename(os.fspath(f)) for f in data_files)}",
    ]
    for i, k in enumerate(result.keys):
        se = None if result.std_errors is None else result.std_errors[i]
        bound = result.bound_of(i)
        if bound is not None:
            err = f" (at its {bound}: no standard error)"
        elif se is not None and math.isfinite(se):
            err = f" ± {se:.3g} {k.unit}".rstrip()
        else:
            err = " (no standard error)"
        lines.append(
            f"# {k.key} = {result.values[i]:.6g} {k.unit}{err} (was {result.initial[i]:.6g} {k.unit})"
        )
    lines.append(f"# identifiable: {'yes' if result.identifiable else 'no'}")
    lines += [f"# warning: {w}" for w in result.warnings]
    return "\n".join(lines) + "\n" + dumps_toml(result.scenario.raw)


def plot_calibration(path: str | os.PathLike[str], result: CalibrationResult) -> None:
    """Write :func:`calibration_figure` as a PNG, whole or not at all."""
    save_png(calibration_figure(result), path)


def calibration_figure(result: CalibrationResult):
    """Measured against fitted (top) and residuals (bottom), one column per measured column of each file.

    Where a key ended at a bound, the figure's title says so: the fitted curve is then the best the
    bounds allow, not the data's optimum.
    """
    n = max(1, len(result.series))
    fig = new_figure((4.2 * n, 6.0))
    axes = fig.subplots(2, n, squeeze=False)
    at = [f"{k.key} at its {result.bound_of(i)}" for i, k in enumerate(result.keys) if result.bound_of(i)]
    if at:
        fig.suptitle("fit ended at a bound: " + "; ".join(at), fontsize=8, color="tab:red")
    for j, s in enumerate(result.series):
        top, bottom = axes[0][j], axes[1][j]
        line = s["kind"] == "load_cell_trace"
        xlabel = "t (s)" if line else "gap width (m)"
        if line:
            top.plot(s["x"], s["measured"], ".", ms=2, label="measured")
            top.plot(s["x"], s["fitted"], "-", label="fitted")
        else:
            top.plot(s["x"], s["measured"], "o", label="measured")
            top.plot(s["x"], s["fitted"], "x", label="fitted")
        top.set_title(f"{os.path.basename(s['file'])}: {s['column']}", fontsize=8)
        top.set_xlabel(xlabel)
        top.legend(fontsize=7)
        bottom.plot(s["x"], np.asarray(s["fitted"]) - np.asarray(s["measured"]), "." if line else "o", ms=3)
        bottom.axhline(0.0, color="k", lw=0.5)
        bottom.set_xlabel(xlabel)
        bottom.set_ylabel("fitted − measured")
    return fig


__all__ = [
    "BOUND_RTOL",
    "BRIDGING_SCALE_M",
    "KINDS",
    "LOSSES",
    "MAX_CONDITION",
    "MAX_CORRELATION",
    "CalibrationError",
    "CalibrationResult",
    "DataSet",
    "FitKey",
    "calibrate",
    "calibrated_toml",
    "calibration_figure",
    "key_value",
    "model_of",
    "parse_fit",
    "plot_calibration",
    "read_data",
    "row_flows",
    "trace_data",
    "with_values",
]
