"""What a fit writes: the calibrated scenario as TOML with a comment block, and its figure."""

from __future__ import annotations

import datetime
import math
import os
from collections.abc import Sequence

import numpy as np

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
        line, xlabel = kind.line_plot, kind.x_label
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


__all__ = ["calibrated_toml", "calibration_figure", "plot_calibration"]
