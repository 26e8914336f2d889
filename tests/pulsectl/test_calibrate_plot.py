"""``calibration.png``: axes in an engineer's units, and tick labels that can be read on a panel of one point.

Oracles: the series' SI values and the unit factors (a gap width in mm is its metres × 1e3);
the drawn tick labels' bounding boxes, which overlap where labels run together.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pulsectl.analysis import calibration as cal


def result_of(series):
    """A fit's result holding only what the figure reads: its series, no keys at a bound."""
    return cal.CalibrationResult(
        keys=(),
        initial=np.array([]),
        values=np.array([]),
        std_errors=None,
        correlation=None,
        residuals=[],
        identifiable=True,
        warnings=[],
        status="ok",
        scenario=None,
        evaluations=0,
        series=series,
    )


#: The paper's rig A pulse times: one row, at the 160 mm gap (scenarios/data/paper/rig_a_cycle_times.csv).
ONE_POINT = {"file": "one.csv", "kind": "cycle_times", "column": "t_op_s", "x": [0.16], "measured": [25.0]}
FLOWS = {
    "file": "flows.csv",
    "kind": "steady_flows",
    "column": "gap_velocity_m_s",
    "x": [0.06, 0.10, 0.16],
    "measured": [0.0066, 0.0090, 0.0120],
}


def drawn(*series):
    full = [{**s, "fitted": list(np.asarray(s["measured"]) * 1.02)} for s in series]
    fig = cal.calibration_figure(result_of(full))
    fig.canvas.draw()
    return fig, np.asarray(fig.axes).reshape(2, len(series))


def test_every_axis_names_its_unit_and_plots_in_it():
    _, axes = drawn(ONE_POINT, FLOWS)
    top_t, top_v = axes[0]
    assert top_t.get_ylabel() == "t_op (s)" and top_v.get_ylabel() == "gap_velocity (mm/s)"
    assert axes[1][1].get_ylabel() == "fitted − measured (mm/s)"
    assert all(ax.get_xlabel() == "gap width (mm)" for ax in axes.flat)
    x, y = top_v.lines[0].get_data()  # measured
    assert np.allclose(x, np.asarray(FLOWS["x"]) * 1e3) and np.allclose(
        y, np.asarray(FLOWS["measured"]) * 1e3
    )
    _, residual = axes[1][1].lines[0].get_data()
    assert np.allclose(residual, np.asarray(FLOWS["measured"]) * 0.02 * 1e3)


@pytest.mark.parametrize("row", [0, 1])
def test_a_panel_of_one_point_has_tick_labels_that_do_not_run_together(row):
    fig, axes = drawn(ONE_POINT, FLOWS, ONE_POINT)
    ax = axes[row][0]
    renderer = fig.canvas.get_renderer()
    lo, hi = ax.get_xlim()
    labels = [t for t in ax.get_xticklabels() if t.get_text() and lo <= t.get_position()[0] <= hi]
    boxes = [t.get_window_extent(renderer) for t in labels]
    assert len(boxes) >= 2
    space = 0.5 * labels[0].get_fontsize() * fig.dpi / 72.0  # half an em, in pixels
    for a, b in itertools.pairwise(boxes):
        # Before: "0.1525" to "0.1675" in steps of 0.0025 m, 1.2 px apart (−0.7 px beside two panels).
        assert b.x0 - a.x1 >= space, [t.get_text() for t in labels]
    assert lo < 160.0 < hi and hi - lo >= 10.0  # the point, in mm, with room around it
