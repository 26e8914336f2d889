"""What a fit writes: the calibrated scenario as TOML with a comment block, and its figure."""

from __future__ import annotations

import datetime
import math
import os
from collections.abc import Sequence

import numpy as np

from pulsectl import units
from pulsectl.analysis.calibration.kinds import KINDS
from pulsectl.analysis.calibration.result import CalibrationResult
from pulsectl.files import dumps_toml, new_figure, save_png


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
        kind = KINDS[s["kind"]]
        line = kind.line_plot
        x_unit, y_unit = kind.unit(kind.x_column), kind.unit(s["column"])
        x = units.in_unit(np.asarray(s["x"], dtype=float), x_unit)
        measured = units.in_unit(np.asarray(s["measured"], dtype=float), y_unit)
        fitted = units.in_unit(np.asarray(s["fitted"], dtype=float), y_unit)
        xlabel, ylabel = _label(kind.x_label, x_unit), kind.axis_label(s["column"])
        if line:
            top.plot(x, measured, ".", ms=2, label="measured")
            top.plot(x, fitted, "-", label="fitted")
        else:
            top.plot(x, measured, "o", label="measured")
            top.plot(x, fitted, "x", label="fitted")
        top.set_title(f"{os.path.basename(s['file'])}: {s['column']}", fontsize=8)
        top.set_xlabel(xlabel)
        top.set_ylabel(ylabel)
        top.legend(fontsize=7)
        bottom.plot(x, fitted - measured, "." if line else "o", ms=3)
        bottom.axhline(0.0, color="k", lw=0.5)
        bottom.set_xlabel(xlabel)
        bottom.set_ylabel(_label("fitted − measured", y_unit))
        for ax in (top, bottom):
            _readable_ticks(ax, x)
    return fig


def _label(name: str, unit: str) -> str:
    return f"{name} ({unit})" if unit else name


def _readable_ticks(ax, x: np.ndarray) -> None:
    """Ticks whose labels do not run together: plain numbers, at most five a side, and where a panel
    has a single x value (one gap width), a window of ±10 % around it instead of matplotlib's ±1e-5."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(nbins=5))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=6))
    ax.ticklabel_format(axis="both", style="plain", useOffset=False)
    finite = x[np.isfinite(x)]
    if finite.size and np.ptp(finite) == 0.0:
        middle = float(finite[0])
        half = 0.1 * abs(middle) or 1.0
        ax.set_xlim(middle - half, middle + half)


__all__ = ["calibrated_toml", "calibration_figure", "plot_calibration"]
