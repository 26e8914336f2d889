"""The one-cycle zoom of ``simulate``'s plot, and the shipped adaptive scenario.

Oracles: Eqs. 33-34 (the schedule's period is t_op + t_idle, with or without ramps), the
invariants of a pulse cycle (Ψ rises while the drive runs and falls while it idles) and
``psi_max``; none of them is the plot's own arithmetic.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from pulsectl.commands.simulate import format_summary
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.outputs import draw_plot, steady_cycle
from pulsectl.simulation.run import simulate

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ramps3s():
    return simulate(load_scenario(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml"))


def test_the_zoomed_cycle_is_one_period_of_the_schedule(ramps3s):
    s, tr = ramps3s.summary, ramps3s.trace
    t0, t1 = steady_cycle(np.asarray(tr["t_s"]), np.asarray(tr["drive_state"]))
    # A whole period of the timer (t_op + t_idle), starting where the drive starts, near half the run.
    period = s["t_op_s"] + s["t_idle_s"]
    assert t1 - t0 == pytest.approx(period, rel=1e-9)
    assert t0 <= 0.5 * s["duration_s"] < t1 + period
    inside = (tr["t_s"] >= t0) & (tr["t_s"] <= t1)
    # Within it Ψ peaks once, below psi_max (the schedule is the Eqs. 33-34 one with 3 s ramps).
    assert 0.5 < np.max(tr["psi"][inside]) <= s["psi_max"]


def test_the_plot_is_drawn_with_and_without_a_cycle(ramps3s):
    tr = {k: np.asarray(v) for k, v in ramps3s.trace.items()}
    f = io.BytesIO()
    draw_plot(f, tr, ramps3s.summary)
    assert f.getvalue().startswith(b"\x89PNG")
    # Continuous vibration has one start: no cycle to zoom on, the plain plot.
    one = {k: v[:3] for k, v in tr.items()}
    one["drive_state"] = np.array(["off", "running", "running"])
    assert steady_cycle(one["t_s"], one["drive_state"]) is None
    g = io.BytesIO()
    draw_plot(g, one, ramps3s.summary)
    assert g.getvalue().startswith(b"\x89PNG")


def test_the_shipped_adaptive_scenario_learns_and_stays_below_psi_max():
    scenario = load_scenario(ROOT / "scenarios" / "rig_a_gap160_adaptive.toml")
    assert scenario.control.mode == "adaptive"
    assert not scenario.sensors.level_probe and len(scenario.sensors.level_switches) == 1
    r = simulate(scenario, until_s=1500.0)
    s = r.summary
    assert s["adaptive"]["alarm"] == "none"
    assert s["max_psi"] <= s["psi_max"]
    # It learns the outlet's flow: the closed form's ṁ_II within the load cells' resolution over a cycle.
    assert s["adaptive"]["outlet_flow_kg_s"] == pytest.approx(r.design.outlet.mass_flow_kg_s, rel=0.02)
    # Its rising peaks (the margin settling) read as learning, not as the timer's creep past Ψ_max.
    line = next(x for x in format_summary(s).splitlines() if x.startswith("peak Ψ per cycle"))
    assert "creeps up" not in line and "CREEPS" not in line
