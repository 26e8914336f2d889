"""The kinds of calibration data: one class per kind, and the registry :data:`KINDS`.

A kind declares its columns (required, measured, optional), checks its rows, gives the model's
value of each measured column, its weighted residuals, its misfit in the measured unit and what
a plot shows. A new kind is one class and one entry in :data:`KINDS`; nothing else names it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pulsectl import units
from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.model import row_model, trace_model
from pulsectl.analysis.calibration.uncertainty import scatter_sigma
from pulsectl.errors import ScenarioError
from pulsectl.scenario.settings import Scenario

#: τ of the bridging penalty, in m, where the file gives no ``gap_width_m_sigma``.
BRIDGING_SCALE_M = 0.005
#: Relative σ of the first stage where a file gives none (only the weights between files).
FIRST_STAGE_RELATIVE_SIGMA = 0.01
#: Where a σ comes from: the file, the data's own scatter, the residuals, or a penalty's scale.
NOISE_SOURCES = ("stated", "scatter", "residuals", "penalty")
STEADY_MEASURED = ("gap_velocity_m_s", "outlet_mass_flow_kg_s", "throughput_kg_s")


@dataclass(frozen=True)
class Column:
    """What a column may hold: its unit, its physical lower bound and a plausible magnitude.

    ``high`` is far above any rig (a gap of 10 m, a flow of 10 t/s): a value beyond it is a value
    in another unit (a gap in mm in a column of metres) or a logger's garbage (1e308).
    """

    what: str
    unit: str
    low: float
    high: float
    #: True: the value must be > low (a width, a cycle time); False: >= low (a mass, a flow).
    strict: bool = False
    #: Only 0 and 1 (a flag).
    flag: bool = False

    def violation(self, values: np.ndarray) -> tuple[int, str] | None:
        """The first row that breaks the rule and the rule it breaks, or None."""
        if self.flag:
            bad = (values != 0) & (values != 1)
            return (int(np.argmax(bad)), "must be 0 or 1") if bad.any() else None
        below = values <= self.low if self.strict else values < self.low
        above = values > self.high
        first = np.flatnonzero(below | above)
        if first.size == 0:
            return None
        i = int(first[0])
        if below[i] and self.unit:
            op = ">" if self.strict else ">="
            return i, f"must be {op} {self.low:g} ({self.what}{self.in_unit})"
        if not self.unit:
            return i, f"must be in [{self.low:g}, {self.high:g}] ({self.what})"
        return (
            i,
            f"must be at most {self.high:g} {self.unit} (a plausible {self.what}: is it in {self.unit}?)",
        )

    @property
    def in_unit(self) -> str:
        return f" in {self.unit}" if self.unit else ""


#: Every column a kind reads, with its rule (``<column>_sigma``: > 0 and the column's magnitude).
COLUMNS: dict[str, Column] = {
    "t_s": Column("time", "s", 0.0, 1e8),
    # A tared load cell reads its own noise around an empty silo: a few kg below 0 are data, not faults.
    "load_cell_mass_kg": Column("mass", "kg", -5.0, 1e6),
    "level_psi": Column("level Ψ", "", 0.0, 1.0),
    "drive_on": Column("drive state", "", 0.0, 1.0, flag=True),
    "bridged": Column("bridging flag", "", 0.0, 1.0, flag=True),
    "gap_width_m": Column("width", "m", 0.0, 10.0, strict=True),
    "outlet_width_m": Column("width", "m", 0.0, 10.0, strict=True),
    "frequency_hz": Column("frequency", "Hz", 0.0, 1e4, strict=True),
    "amplitude_m": Column("amplitude", "m", 0.0, 1.0, strict=True),
    "gap_velocity_m_s": Column("velocity", "m/s", 0.0, 100.0),
    "outlet_mass_flow_kg_s": Column("mass flow", "kg/s", 0.0, 1e4),
    "throughput_kg_s": Column("mass flow", "kg/s", 0.0, 1e4),
    "t_op_s": Column("cycle time", "s", 0.0, 1e6, strict=True),
    "t_idle_s": Column("cycle time", "s", 0.0, 1e6, strict=True),
}


def column_rule(name: str) -> Column:
    """The rule of a column; a ``_sigma`` column is > 0 within its measured column's magnitude."""
    if name.endswith("_sigma"):
        base = COLUMNS[name.removesuffix("_sigma")]
        return Column(f"standard deviation of a {base.what}", base.unit, 0.0, base.high, strict=True)
    return COLUMNS[name]


class DataKind:
    """The contract of a kind of data (see the module); subclasses set the class attributes."""

    #: The kind's name in JSON and in :data:`KINDS`, and how a sentence names it.
    name: ClassVar[str]
    title: ClassVar[str]
    required: ClassVar[tuple[str, ...]]
    measured: ClassVar[tuple[str, ...]]
    optional: ClassVar[tuple[str, ...]] = ()
    #: The column a plot puts on its x axis, and its name there (the unit is the column's, :meth:`unit`).
    x_column: ClassVar[str] = "gap_width_m"
    x_label: ClassVar[str] = "gap width"
    #: A trace is drawn as a line, rows as points.
    line_plot: ClassVar[bool] = False
    #: Rows in time order: their residuals may be correlated (:func:`.uncertainty.autocorrelation_time`).
    ordered: ClassVar[bool] = False
    #: A penalty, not a measurement with a noise: no goodness of fit, no inflation.
    penalty: ClassVar[bool] = False

    def unit(self, column: str) -> str:
        """The unit a column's values are printed and plotted in (:func:`pulsectl.units.column_unit`
        of its SI suffix: ``gap_velocity_m_s`` in mm/s); ``""`` for a pure number."""
        return units.column_unit(column)

    def misfit_unit(self, column: str) -> str:
        """The unit a column's misfit (:meth:`misfit`, SI) is printed in: the column's own."""
        return self.unit(column)

    def axis_label(self, column: str) -> str:
        """A plot's label of a measured column: its name without the SI suffix, and its unit."""
        unit = self.unit(column)
        return f"{units.split_column(column)[0]} ({unit})" if unit else column

    def features(self, ds) -> set[str]:
        """What this data set offers an identifiability advice: its kind, and optional columns it has."""
        return {self.name} | {c for c in self.optional if c in ds.columns}

    # -- columns ---------------------------------------------------------------

    def columns(self) -> set[str]:
        """Every column this kind reads (others in a file are ignored)."""
        names = set(self.required) | set(self.optional) | set(self.measured)
        return names | {f"{m}_sigma" for m in (*self.measured, "gap_width_m")}

    def lacks(self, header: set[str]) -> list[str]:
        """The columns ``header`` lacks to be of this kind (empty: it is)."""
        return [c for c in self.required if c not in header]

    # -- rows --------------------------------------------------------------------

    def check(self, ds, scenario: Scenario) -> None:
        """Rules on the rows beyond those every kind shares; raise :class:`CalibrationError`."""

    # -- model and residuals -------------------------------------------------------

    def model(self, scenario: Scenario, ds) -> dict[str, np.ndarray]:
        """The model's value of every measured column of ``ds``."""
        raise NotImplementedError

    def sigma(self, ds, column: str) -> tuple[np.ndarray, str]:
        """Each row's σ of ``column`` and where it comes from (:data:`NOISE_SOURCES`).

        ``stated``: the file's ``<column>_sigma``; ``scatter``: the data's own scatter (a trace);
        ``residuals``: a first-stage guess, estimated from the residuals at a first optimum.
        """
        s = ds.sigma(column)
        if s is not None:
            return s, "stated"
        scale = float(np.sqrt(np.mean(ds.columns[column] ** 2))) or 1.0
        return np.full(ds.n, FIRST_STAGE_RELATIVE_SIGMA * scale), "residuals"

    def misfit(self, ds, column: str, model: dict[str, np.ndarray]) -> np.ndarray:
        """Fitted − measured, in the measured unit."""
        return model[column] - ds.columns[column]

    def residuals(self, ds, column: str, model: dict[str, np.ndarray], sigma: np.ndarray) -> np.ndarray:
        """The weighted residuals least squares sees."""
        return self.misfit(ds, column, model) / sigma

    def fitted(self, ds, column: str, model: dict[str, np.ndarray]) -> np.ndarray:
        """What a plot shows as the fitted value of ``column``."""
        return model[column]


class LoadCellTrace(DataKind):
    """The silo's load cells over time (and a level probe, and the drive's state), by the plant."""

    name = "load_cell_trace"
    title = "a load-cell trace"
    required = ("t_s", "load_cell_mass_kg")
    measured = ("load_cell_mass_kg", "level_psi")
    optional = ("drive_on", "level_psi")
    x_column = "t_s"
    x_label = "t"
    line_plot = True
    ordered = True

    def sigma(self, ds, column: str) -> tuple[np.ndarray, str]:
        """Stated, else the trace's own scatter (:func:`.uncertainty.scatter_sigma`), else from residuals."""
        s = ds.sigma(column)
        per_point = 1.0 if ds.counts is None else 1.0 / np.sqrt(ds.counts)  # a bin's mean: σ/√n
        if s is not None:
            return s * per_point, "stated"
        scatter = scatter_sigma(ds.columns[column]) if ds.scatter is None else ds.scatter.get(column, 0.0)
        if scatter > 0:
            return np.full(ds.n, scatter) * per_point, "scatter"
        sigma, source = super().sigma(ds, column)
        return sigma * per_point, source

    def check(self, ds, scenario: Scenario) -> None:
        t = ds.columns["t_s"]
        back = np.flatnonzero(np.diff(t) <= 0)
        if t[0] < 0 or back.size:
            i = int(back[0]) + 1 if t[0] >= 0 else 0
            got = f"{t[i]:g} after {t[i - 1]:g}" if i else f"{t[0]:g}"
            raise CalibrationError(
                f"{ds.path}: {ds.where(i)} column t_s must start at >= 0 s and increase strictly, got {got}"
            )

    def model(self, scenario: Scenario, ds) -> dict[str, np.ndarray]:
        return trace_model(scenario, ds)


class _Rows(DataKind):
    """Rows at a gap width (and optionally an outlet width and a drive): the closed form per row."""

    def check(self, ds, scenario: Scenario) -> None:
        """Each row's scenario loads: the gap, the outlet and the drive within the loader's rules."""
        c = ds.columns
        drive = ("frequency_hz", "amplitude_m")
        for i in range(ds.n):
            changes: dict[str, object] = {"hopper.gap_width": float(c["gap_width_m"][i])}
            if "outlet_width_m" in c:
                changes["hopper.outlet_width"] = float(c["outlet_width_m"][i])
            if all(d in c for d in drive):
                changes["drive.frequency"] = float(c["frequency_hz"][i])
                changes["drive.amplitude"] = float(c["amplitude_m"][i])
                changes["drive.static_moment"] = None
            where = f"{ds.path}: {ds.where(i)}"
            try:
                scenario.with_values(changes, source=where)
            except ScenarioError as exc:
                raise CalibrationError(str(exc)) from None

    def model(self, scenario: Scenario, ds) -> dict[str, np.ndarray]:
        return row_model(scenario, ds.columns)


class Bridging(_Rows):
    """Whether the gap was seen bridged at a drive: a smooth penalty on the margin b − b_min.

    ``softplus(s·(b − b_min)/τ)`` with s = +1 where the gap was seen bridged (penalising
    b > b_min) and −1 where it flowed, τ = :data:`BRIDGING_SCALE_M` (or the file's
    ``gap_width_m_sigma``): a right observation costs little, a wrong one grows linearly with
    the margin in units of τ.
    """

    name = "bridging"
    title = "bridging observations"
    required = ("gap_width_m", "frequency_hz", "amplitude_m", "bridged")
    measured = ("bridged",)
    optional = ("outlet_width_m",)

    def model(self, scenario: Scenario, ds) -> dict[str, np.ndarray]:
        return {"bridged": ds.columns["gap_width_m"] - row_model(scenario, ds.columns)["gap_b_min_m"]}

    penalty = True

    def sigma(self, ds, column: str) -> tuple[np.ndarray, str]:
        s = ds.sigma("gap_width_m")
        return (s if s is not None else np.full(ds.n, BRIDGING_SCALE_M)), "penalty"

    def misfit_unit(self, column: str) -> str:
        """A length: the misfit is the margin on the wrong side of b_min (:meth:`misfit`), not 0/1."""
        return units.column_unit("gap_width_m")

    def axis_label(self, column: str) -> str:
        return "bridged (1 yes, 0 no)"

    def _sign(self, ds) -> np.ndarray:
        return np.where(ds.columns["bridged"] == 1, 1.0, -1.0)

    def misfit(self, ds, column: str, model: dict[str, np.ndarray]) -> np.ndarray:
        """Metres on the wrong side of b_min."""
        return np.maximum(self._sign(ds) * model["bridged"], 0.0)

    def residuals(self, ds, column: str, model: dict[str, np.ndarray], sigma: np.ndarray) -> np.ndarray:
        return np.logaddexp(0.0, self._sign(ds) * model["bridged"] / sigma)

    def fitted(self, ds, column: str, model: dict[str, np.ndarray]) -> np.ndarray:
        return (model["bridged"] <= 0).astype(float)


class SteadyFlows(_Rows):
    """Continuous running: the realised gap velocity, the outlet's ṁ_II, the throughput (Eq. 14)."""

    name = "steady_flows"
    title = "steady flows"
    required = ("gap_width_m", "frequency_hz", "amplitude_m")
    measured = STEADY_MEASURED
    optional = ("outlet_width_m",)

    def lacks(self, header: set[str]) -> list[str]:
        missing = super().lacks(header)
        if not header & set(STEADY_MEASURED):
            missing.append(" or ".join(STEADY_MEASURED))
        return missing


class CycleTimes(_Rows):
    """t_op and t_idle of a Ψ_max schedule with instant drive edges (Eqs. 33-34)."""

    name = "cycle_times"
    title = "cycle times"
    required = ("gap_width_m", "t_op_s", "t_idle_s")
    measured = ("t_op_s", "t_idle_s")
    optional = ("frequency_hz", "amplitude_m", "outlet_width_m")


#: The data kinds, in the order a file's header is matched against them.
KINDS: dict[str, DataKind] = {k.name: k for k in (LoadCellTrace(), Bridging(), SteadyFlows(), CycleTimes())}


def kind_of(source: str, header: set[str]) -> DataKind:
    """The first kind whose columns ``header`` has; else one line on what each kind lacks."""
    for kind in KINDS.values():
        if not kind.lacks(header):
            return kind
    lacks = [f"as {kind.title} it lacks {', '.join(kind.lacks(header))}" for kind in KINDS.values()]
    got = ", ".join(sorted(header)) or "none"
    raise CalibrationError(f"{source}: its columns ({got}) fit no kind of data: {'; '.join(lacks)}")


__all__ = [
    "BRIDGING_SCALE_M",
    "COLUMNS",
    "KINDS",
    "STEADY_MEASURED",
    "Bridging",
    "Column",
    "CycleTimes",
    "DataKind",
    "LoadCellTrace",
    "SteadyFlows",
    "column_rule",
    "kind_of",
]
