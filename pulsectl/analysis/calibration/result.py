"""The result of a fit: values, standard errors, correlation, residuals, warnings, status."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pulsectl.analysis.calibration.keys import FitKey
from pulsectl.scenario.settings import Scenario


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
    #: What the fit did beyond one start, and what widened the error bars (not warnings).
    notes: list[str] = field(default_factory=list)
    #: Per key: a 95 % interval {"low", "high", "method": "±2 SE" or "profile likelihood"} (SI).
    intervals: list[dict[str, Any]] | None = None
    #: How the standard errors were made.
    error_bars: str | None = None

    def bound_of(self, i: int) -> str | None:
        """``"upper bound 4e-05 m"`` where key ``i`` ended at a bound, else None."""
        side = 0 if self.at_bound is None else int(self.at_bound[i])
        return bound_text(self.keys[i], side) if side else None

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
                "interval": None if self.intervals is None else self.intervals[i],
            }
        corr = None if self.correlation is None else [[_finite(x) for x in row] for row in self.correlation]
        return {
            "parameters": params,
            "correlation": corr,
            "residuals": self.residuals,
            "identifiable": self.identifiable,
            "warnings": list(self.warnings),
            "calibrated_scenario": calibrated_scenario,
            "notes": list(self.notes),
            "error_bars": self.error_bars,
        }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def bound_text(k: FitKey, side: int) -> str:
    """``"upper bound 4e-05 m"``: the bound a key ended at (side +1 upper, -1 lower), in SI as the JSON."""
    value = k.high if side > 0 else k.low
    return f"{'upper' if side > 0 else 'lower'} bound {value:.6g} {k.unit}".rstrip()


__all__ = ["CalibrationResult", "bound_text"]
