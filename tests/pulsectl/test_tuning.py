"""Schedule evaluators, the optimiser, [uncertainty] sampling and ``pulsectl tune``.

Oracles: Eqs. 32-34 (the Ψ_max schedule fills to Ψ_max and empties exactly, at
the mean throughput ṁ_II), the event-driven plant as the reference of the two
fast evaluators, docs/model.md §7's knife edge of timer-only control with 3 s
ramps, and independent brute-force cycle iterations.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from pulsectl.analysis.cycles import (
    EvaluationError,
    RampCycleMap,
    evaluate_schedules,
    instant_cycles,
    plant_cycles,
    with_parameters,
)
from pulsectl.analysis.parallel import Interrupted, SerialRunner
from pulsectl.analysis.tuning import GridResult, Optimum, Tuner, tune_schedule
from pulsectl.analysis.uncertainty import nominal_value, sample_parameters
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.errors import ScenarioError
from pulsectl.scenario.adapters import design_scenario, plant_inputs
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.scenario.settings import UNCERTAIN_PARAMETERS
from pulsectl.simulation.run import simulate

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
RIG_A_RAMPS = ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml"
UNCERTAIN = {
    "uncertainty.permeation_size": "15 %",
    "uncertainty.porosity": 0.02,
    "uncertainty.k_inf": 0.01,
    "uncertainty.v_c": "10 %",
    "uncertainty.seed": 1,
}


def variant(path: Path, **overrides):
    base = load_scenario(path)
    return parse_scenario(apply_overrides(base.raw, overrides), source=f"{path.name} variant")


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(RIG_A_160)


@pytest.fixture(scope="module")
def rig_a_ramps():
    return load_scenario(RIG_A_RAMPS)


@pytest.fixture(scope="module")
def tuned_instant(rig_a):
    return tune_schedule(rig_a, grid=9, resolution_s=0.0)


@pytest.fixture(scope="module")
def tuned_ramps(rig_a_ramps):
    return tune_schedule(rig_a_ramps, grid=9)


# --------------------------------------------------------------------------- (a) closed form


def test_instant_eq33_34_fills_to_psi_max_empties_and_discharges_m2():
    """docs/model.md §7: the 30/60 s pair means ṁ_I = 3·ṁ_II, duty 1/3 and mean throughput ṁ_II."""
    m2 = 0.5
    capacity = 30.0 * (3 * m2 - m2) / 0.8  # Eq. 33 solved for ρ_b·V with t_op = 30 s
    r = instant_cycles(30.0, 60.0, gap_flow_kg_s=3 * m2, outlet_flow_kg_s=m2, capacity_kg=capacity)
    assert_allclose(r.max_psi, 0.8, rtol=1e-12)
    assert_allclose(r.mean_throughput_kg_s, m2, rtol=1e-12)
    assert r.status == "steady" and int(r.cycles) == 1 and bool(r.feasible)
    # Eq. 34: 60 s idle is exactly what the outlet needs to empty 0.8·ρ_b·V.
    assert_allclose(0.8 * capacity / m2, 60.0, rtol=1e-12)


def test_instant_broadcasts_over_schedules_and_samples():
    t_op = np.array([10.0, 20.0, 30.0])
    flows = np.array([[1.0], [1.5], [2.0]])  # three samples of ṁ_I, as a column
    r = instant_cycles(t_op, 60.0, gap_flow_kg_s=flows, outlet_flow_kg_s=0.5, capacity_kg=37.5)
    assert r.max_psi.shape == (3, 3) and r.peaks.shape[1:] == (3, 3)
    # Below the ratchet (ṁ_I − ṁ_II)·t_op <= ṁ_II·t_idle every cycle starts empty: peak = Δṁ·t_op/(ρV).
    expected = np.minimum((flows - 0.5) * t_op / 37.5, 1.0)
    ok = (flows - 0.5) * t_op <= 0.5 * 60.0
    assert_allclose(r.max_psi[ok], expected[ok], rtol=1e-12)
    assert np.all(r.max_psi[~ok] == 1.0) and np.all(r.status[~ok] == "full")


def brute_force_cycles(a: float, b: float, max_cycles: int = 100_000):
    """Independent cycle iteration of instant switching: rise a per op, fall b per idle, bounded."""
    p, peaks = 0.0, []
    for n in range(max_cycles):
        peak = min(p + a, 1.0)
        end = max(peak - b, 0.0)
        peaks.append(peak)
        if abs(end - p) <= 1e-9:
            return n + 1, peaks
        p = end
    raise AssertionError("no steady cycle")


@pytest.mark.parametrize(("a", "b"), [(0.5, 0.49), (0.7, 0.699), (0.3, 0.2999), (0.8, 0.8), (0.9, 0.95)])
def test_a_slow_ratchet_is_carried_forward_to_the_full_volume(a, b):
    """The drift shortcut counts the same cycles as simulating every one (a, b: Ψ per op and per idle)."""
    m2 = 1.0
    t_op, t_idle = a / (2.0 - m2), b / m2  # capacity 1 kg, ṁ_I = 2
    r = instant_cycles(t_op, t_idle, gap_flow_kg_s=2.0, outlet_flow_kg_s=m2, capacity_kg=1.0)
    cycles, peaks = brute_force_cycles(a, b)
    assert int(r.cycles) == cycles
    assert_allclose(float(r.max_psi), max(peaks), rtol=1e-9)
    assert_allclose(float(r.steady_max_psi), peaks[-1], rtol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    t_op=st.floats(0.5, 100.0),
    t_idle=st.floats(0.0, 200.0),
    m1=st.floats(0.01, 5.0),
    m2=st.floats(0.01, 5.0),
    capacity=st.floats(1.0, 100.0),
)
def test_instant_invariants(t_op, t_idle, m1, m2, capacity):
    """Ψ in [0, 1]; the steady throughput is at most ṁ_II·(share of time the outlet can flow) and
    at most what the gap delivers, ṁ_I·t_op/period; more idle never raises max Ψ."""
    r = instant_cycles(
        [t_op, t_op], [t_idle, t_idle + 10.0], gap_flow_kg_s=m1, outlet_flow_kg_s=m2, capacity_kg=capacity
    )
    assert np.all((r.peaks >= 0.0) & (r.peaks <= 1.0))
    period = t_op + t_idle
    thr = float(r.mean_throughput_kg_s[0])
    assert thr <= m2 * (1 + 1e-9) and thr <= m1 * t_op / period * (1 + 1e-9) + 1e-12
    assert r.max_psi[1] <= r.max_psi[0] + 1e-12


def test_bad_schedules_are_one_line_errors():
    with pytest.raises(EvaluationError, match=r"t_op must be finite and > 0 s"):
        instant_cycles(0.0, 10.0, gap_flow_kg_s=1.0, outlet_flow_kg_s=0.5, capacity_kg=1.0)
    with pytest.raises(EvaluationError, match=r"psi_max must be in \(0, 1\]"):
        instant_cycles(1.0, 1.0, gap_flow_kg_s=1.0, outlet_flow_kg_s=0.5, capacity_kg=1.0, psi_max=1.5)


# --------------------------------------------------------------------------- (a), (c) against (b), the plant


#: (t_op, t_idle): Eqs. 33-34 rounded, ratchets, an overfilling pulse, a slow and a fast idle.
INSTANT_POINTS = [(19.5, 59.8), (21.0, 59.8), (30.0, 59.8), (15.0, 40.0), (10.0, 20.0), (12.0, 90.0)]


@pytest.mark.parametrize(("t_op", "t_idle"), INSTANT_POINTS)
def test_closed_form_agrees_with_the_event_driven_plant_at_0_s_ramps(rig_a, t_op, t_idle):
    inputs = plant_inputs(rig_a)
    a = evaluate_schedules([inputs], t_op, t_idle, method="instant")
    b = plant_cycles(inputs, t_op, t_idle)
    assert str(a.status[0]) == str(b.status)
    assert int(a.cycles[0]) == int(b.cycles)
    assert_allclose(a.max_psi[0], b.max_psi, rtol=1e-9)
    assert_allclose(a.mean_throughput_kg_s[0], b.mean_throughput_kg_s, rtol=1e-9)
    if int(a.skipped_cycles[0]) == 0:
        n = b.peaks.shape[0]
        assert_allclose(a.peaks[:n, 0], b.peaks, rtol=1e-9, atol=1e-12)


#: With 3 s ramps: the knife edge of docs/model.md §7.2 (19.6 s, 21 s, 30 s), ramps cut short
#: (t_op < 3 s, t_idle < 3 s), and schedules near the tuned corner.
RAMP_POINTS = [(19.6, 59.8), (21.0, 59.8), (30.0, 59.8), (2.0, 30.0), (10.0, 1.5), (2.0, 1.0), (20.4, 60.2)]


@pytest.mark.parametrize(("t_op", "t_idle"), RAMP_POINTS)
def test_ramp_map_agrees_with_the_event_driven_plant_at_3_s_ramps(rig_a_ramps, t_op, t_idle):
    inputs = plant_inputs(rig_a_ramps)
    a = RampCycleMap([inputs]).evaluate(t_op, t_idle)
    b = plant_cycles(inputs, t_op, t_idle)
    assert str(a.status[0]) == str(b.status)
    assert int(a.cycles[0]) == int(b.cycles)
    assert_allclose(a.max_psi[0], b.max_psi, rtol=1e-9)
    assert_allclose(a.mean_throughput_kg_s[0], b.mean_throughput_kg_s, rtol=1e-9)


def test_the_plants_of_a_grid_share_one_flow_model_and_give_each_schedule_its_own_answer(
    rig_a_ramps, monkeypatch
):
    """tune --method plant: the schedules of one sample share its FlowModel (tables, memoised flows
    and balance frequencies). Oracle: each schedule on a plant of its own, with a FlowModel of its
    own, in the reverse order (so no memo filled by a neighbour is used): the same floats."""
    inputs = plant_inputs(rig_a_ramps)
    t_op, t_idle = np.array([19.6, 2.0, 21.0, 10.0]), np.array([59.8, 30.0, 59.8, 1.5])
    import plant_model.plant

    built = []
    flow_model_of = plant_model.plant.flow_model_of
    monkeypatch.setattr(plant_model.plant, "flow_model_of", lambda c: built.append(c) or flow_model_of(c))
    grid = evaluate_schedules([inputs], t_op, t_idle, method="plant")  # shape (1, 4): one sample
    assert len(built) == 1  # one FlowModel for the four schedules
    monkeypatch.undo()
    for k in reversed(range(len(t_op))):
        alone = plant_cycles(inputs, t_op[k], t_idle[k])
        assert str(grid.status[0, k]) == str(alone.status)
        assert int(grid.cycles[0, k]) == int(alone.cycles)
        assert grid.max_psi[0, k] == alone.max_psi
        np.testing.assert_array_equal(grid.mean_throughput_kg_s[0, k], alone.mean_throughput_kg_s)


def test_knife_edge_of_validation_md(rig_a_ramps):
    """3 s ramps: 19.6 s peaks near Ψ 0.77; 21 s creeps up cycle by cycle to full; 30 s fills at once."""
    inputs = plant_inputs(rig_a_ramps)
    r = RampCycleMap([inputs]).evaluate([19.6, 21.0, 30.0], 59.8)
    assert_allclose(r.max_psi[0, 0], 0.77, atol=0.01)
    assert r.max_psi[0, 1] == 1.0 and r.peaks[0, 0, 2] == 1.0
    creep = plant_cycles(inputs, 21.0, 59.8).peaks  # the plant lists every cycle
    assert creep[0] > 0.8 and np.all(np.diff(creep[:6]) > 0.02) and creep[-1] == 1.0


def test_ramp_map_with_0_s_ramps_is_the_closed_form(rig_a):
    rng = np.random.default_rng(3)
    t_op, t_idle = rng.uniform(1.0, 60.0, 50), rng.uniform(0.0, 150.0, 50)
    inputs = plant_inputs(rig_a)
    a = evaluate_schedules([inputs], t_op, t_idle, method="instant")
    c = evaluate_schedules([inputs], t_op, t_idle, method="ramp-map")
    assert_allclose(a.max_psi, c.max_psi, rtol=1e-12)
    assert_allclose(a.mean_throughput_kg_s, c.mean_throughput_kg_s, rtol=1e-12)
    assert np.array_equal(a.cycles, c.cycles)


def test_instant_method_refuses_ramps(rig_a_ramps):
    with pytest.raises(EvaluationError, match="needs 0 s drive ramps"):
        evaluate_schedules([plant_inputs(rig_a_ramps)], 20.0, 60.0, method="instant")


# --------------------------------------------------------------------------- the optimiser


def test_with_0_s_ramps_the_optimum_reaches_m2_at_the_eq33_34_schedule(tuned_instant, rig_a):
    """Instant switching: every t_op <= Eq. 33 with t_idle = t_op·(ṁ_I − ṁ_II)/ṁ_II gives ṁ_II;
    the tie-break (fewest drive starts) lands on Eqs. 33-34 themselves."""
    d = design_scenario(rig_a)
    r = tuned_instant
    assert r.status == "ok" and r.method == "instant"
    assert_allclose(r.recommended.mean_throughput_kg_s, d.outlet.mass_flow_kg_s, rtol=1e-6)
    assert r.recommended.max_psi <= 0.8 + 1e-9
    assert_allclose(r.optimum_unrounded, (d.t_op_s, d.t_idle_s), rtol=1e-4)


def test_rounded_recommendation_keeps_the_limit_and_nearly_m2(rig_a):
    r = tune_schedule(rig_a, grid=9, resolution_s=0.1, verify=False)
    rec = r.recommended
    assert rec.max_psi <= 0.8 and rec.feasible_share == 1.0
    assert rec.t_op_s * 10 == pytest.approx(round(rec.t_op_s * 10), abs=1e-6)
    assert rec.mean_throughput_kg_s == pytest.approx(r.outlet_flow_kg_s, rel=2e-3)


def test_with_3_s_ramps_tuning_keeps_psi_max_and_beats_eq33_34(tuned_ramps, rig_a_ramps):
    r, m2 = tuned_ramps, design_scenario(rig_a_ramps).outlet.mass_flow_kg_s
    rec, base = r.recommended, r.baseline
    assert r.status == "ok" and r.method == "ramp-map"
    assert rec.max_psi <= 0.8 and rec.feasible_share == 1.0
    # Eqs. 33-34 with ramps keep the limit but leave throughput unused (the outlet starves late in the idle).
    assert base.max_psi < 0.8 and base.mean_throughput_kg_s < 0.98 * m2
    assert rec.mean_throughput_kg_s >= base.mean_throughput_kg_s
    assert rec.mean_throughput_kg_s > 0.995 * m2
    # The event-driven plant confirms both.
    v = r.verification
    assert v["recommended"]["max_psi"] <= 0.8
    assert_allclose(v["recommended"]["mean_throughput_kg_s"], rec.mean_throughput_kg_s, rtol=1e-9)
    assert_allclose(v["baseline"]["max_psi"], base.max_psi, rtol=1e-9)


def test_the_recommended_schedule_keeps_its_promise_in_pulsectl_simulate(tuned_ramps, rig_a_ramps):
    rec = tuned_ramps.recommended
    s = parse_scenario(
        apply_overrides(
            rig_a_ramps.raw, {"control.t_op": f"{rec.t_op_s} s", "control.t_idle": f"{rec.t_idle_s} s"}
        ),
        source="tuned",
    )
    summary = simulate(s).summary
    assert summary["status"] == "empty"
    assert summary["max_psi"] <= 0.8
    assert summary["time_above_psi_max_vibrating_s"] == 0.0
    assert summary["t_op_s"] == rec.t_op_s


def test_grid_shape_and_csv_rows(tuned_ramps):
    g = tuned_ramps.grid
    assert g.max_psi.shape == (9, 9) and g.done.all()
    rows = g.rows()
    assert len(rows) == 81 and len(rows[0]) == len(GridResult.CSV_COLUMNS)
    # t_idle-major rows: the first nine share the shortest idle.
    assert {row[1] for row in rows[:9]} == {g.t_idle_s[0]}


def test_the_gap_that_bridges_has_nothing_to_tune():
    s = load_scenario(ROOT / "scenarios" / "rig_a_gap40.toml")
    with pytest.raises(ValueError, match=r"rig_a_gap40.toml: the gap bridges \(40.0 mm <= b_min 45.4 mm"):
        tune_schedule(s, grid=5)


def test_a_gap_limited_hopper_runs_continuously():
    s = variant(RIG_A_160, **{"hopper.gap_width": "55 mm"})
    r = tune_schedule(s, grid=5)
    assert r.status == "continuous" and r.recommended.t_op_s is None
    assert_allclose(r.recommended.mean_throughput_kg_s, design_scenario(s).gap.mass_flow_kg_s, rtol=1e-9)


class InterruptingRunner(SerialRunner):
    """Finishes ``after`` tasks, then acts as if Ctrl-C were pressed."""

    def __init__(self, after: int) -> None:
        self.after = after

    def map(self, fn, tasks, *, desc=None):
        def task(i, *args):
            if i >= self.after:
                raise KeyboardInterrupt
            return fn(*args)

        return super().map(task, [(i, *t) for i, t in enumerate(tasks)], desc=desc)


def test_ctrl_c_in_the_grid_keeps_the_points_done(rig_a):
    with pytest.raises(Interrupted) as info:
        tune_schedule(rig_a, grid=8, runner=InterruptingRunner(after=2))
    grid = info.value.results[0]
    assert isinstance(grid, GridResult)
    assert 0 < grid.done.sum() < grid.done.size
    assert len(grid.rows()) == grid.done.sum()
    assert np.all(np.isfinite(grid.max_psi[grid.done]))


# --------------------------------------------------------------------------- uncertainty


def test_samples_are_reproducible_and_independent_per_parameter(rig_a):
    s1 = parse_scenario(apply_overrides(rig_a.raw, UNCERTAIN))
    a, b = sample_parameters(s1), sample_parameters(s1)
    assert np.array_equal(a.values, b.values) and a.values.shape == (100, 4)
    other_seed = parse_scenario(apply_overrides(rig_a.raw, {**UNCERTAIN, "uncertainty.seed": 2}))
    assert not np.array_equal(a.values, sample_parameters(other_seed).values)
    # Dropping a parameter leaves the draws of the others as they were.
    fewer = {k: v for k, v in UNCERTAIN.items() if k != "uncertainty.k_inf"}
    c = sample_parameters(parse_scenario(apply_overrides(rig_a.raw, fewer)))
    assert np.array_equal(c.values[:, c.names.index("v_c")], a.values[:, a.names.index("v_c")])


def test_spreads_relative_absolute_normal_and_uniform(rig_a):
    n = {"uncertainty.samples": 4000}
    normal = sample_parameters(parse_scenario(apply_overrides(rig_a.raw, {**UNCERTAIN, **n})))
    j = normal.names.index("permeation_size")
    assert_allclose(np.std(normal.values[:, j]) / 33e-6, 0.15, rtol=0.05)
    assert_allclose(np.mean(normal.values[:, normal.names.index("porosity")]), 0.722, atol=0.002)
    uni = {**UNCERTAIN, **n, "uncertainty.distribution": "uniform"}
    u = sample_parameters(parse_scenario(apply_overrides(rig_a.raw, uni)))
    por = u.values[:, u.names.index("porosity")]
    assert por.min() >= 0.702 - 1e-12 and por.max() <= 0.742 + 1e-12
    assert_allclose(np.std(por), 0.02 / math.sqrt(3), rtol=0.05)


def test_draws_are_clipped_to_valid_ranges(rig_a):
    wild = {"uncertainty.porosity": 0.5, "uncertainty.k_inf": 2.0, "uncertainty.v_c": "300 %"}
    d = sample_parameters(parse_scenario(apply_overrides(rig_a.raw, wild)))
    por, k_inf, v_c = (d.values[:, d.names.index(k)] for k in ("porosity", "k_inf", "v_c"))
    assert por.min() > 1 - 0.95**3 and por.max() < 1.0
    assert k_inf.min() >= 0.0 and k_inf.max() <= 1.0
    assert v_c.min() == 0.25 * 0.05 and np.mean(v_c == 0.25 * 0.05) > 0.3  # [uncertainty] floor's default
    higher = sample_parameters(rig_a.with_values({**wild, "uncertainty.floor": 0.5}))
    v_c_higher = higher.values[:, higher.names.index("v_c")]
    assert v_c_higher.min() == 0.5 * 0.05  # the user's floor
    above = v_c > 0.5 * 0.05
    assert np.array_equal(v_c_higher[above], v_c[above])  # the draws above both floors are the same


def test_the_floor_is_a_share_of_the_nominal_in_0_1(rig_a):
    with pytest.raises(ScenarioError, match=r"\[uncertainty\] floor must be in \(0, 1\), got 1.0$"):
        rig_a.with_values({"uncertainty.v_c": "10 %", "uncertainty.floor": 1.0})


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"uncertainty.permeation_size": "15 kg"},
            r"\[uncertainty\] permeation_size must be a relative spread",
        ),
        ({"uncertainty.porosity": "2 %"}, r"\[uncertainty\] porosity must be a bare number"),
        ({"uncertainty.samples": 10}, r"\[uncertainty\] needs at least one parameter spread"),
        ({"uncertainty.k_inf": 0.01, "uncertainty.share": 0.0}, r"\[uncertainty\] share must be in \(0, 1\]"),
        ({"uncertainty.v_c": "1 %", "uncertainty.distribution": "gauss"}, r"distribution must be one of"),
    ],
)
def test_uncertainty_section_errors_name_file_and_key(rig_a, overrides, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(apply_overrides(rig_a.raw, overrides), source="rig.toml")


def test_k_inf_cannot_vary_a_measured_table(rig_a):
    table = {
        "vibration.table_peak_velocity": ["0 m/s", "0.2 m/s"],
        "vibration.table_wedge_b_min": ["452 mm", "40 mm"],
        "vibration.k_inf": None,
        "vibration.v_c": None,
        "uncertainty.k_inf": 0.01,
    }
    s = parse_scenario(apply_overrides(rig_a.raw, table), source="rig.toml")
    with pytest.raises(
        ScenarioError, match=r"rig.toml: \[uncertainty\] k_inf cannot vary a measured b_min table"
    ):
        sample_parameters(s)


def test_robust_tuning_meets_the_share_counted_independently():
    s = variant(RIG_A_RAMPS, **{**UNCERTAIN, "uncertainty.samples": 24, "uncertainty.share": 0.9})
    r = tune_schedule(s, grid=7, verify=False)
    assert r.status == "ok" and r.samples == 24
    rec = r.recommended
    assert rec.feasible_share >= 0.9
    # Count again, sample by sample, with the ramp map.
    draws = sample_parameters(s)
    ok = [
        bool(RampCycleMap([x]).evaluate(rec.t_op_s, rec.t_idle_s).feasible[0])
        for x in draws.inputs(plant_inputs(s))
    ]
    assert sum(ok) / len(ok) == pytest.approx(rec.feasible_share)
    assert rec.throughput_p5_kg_s <= rec.throughput_mean_kg_s <= rec.throughput_p95_kg_s
    assert rec.throughput_std_kg_s > 0.0
    # Eqs. 33-34 of the nominal powder hold for far fewer of the samples.
    assert r.baseline.feasible_share < 0.9


# --------------------------------------------------------------------------- the command


def test_tune_json_contract_and_files(tmp_path, capsys):
    out = tmp_path / "tune"
    assert main(["tune", str(RIG_A_RAMPS), "--json", "--grid", "7", "--out", str(out)]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("t_op_s", "t_idle_s", "mean_throughput_kg_s", "max_psi", "feasible_share", "baseline"):
        assert key in data
    assert set(data["baseline"]) >= {"t_op_s", "t_idle_s", "mean_throughput_kg_s", "max_psi"}
    assert data["max_psi"] <= 0.8 and data["feasible_share"] == 1.0
    assert data["mean_throughput_kg_s"] >= data["baseline"]["mean_throughput_kg_s"]
    assert (out / "tune_heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (out / "tune_grid.csv").read_text().splitlines()
    assert header[0].startswith("t_op_s,t_idle_s,max_psi") and len(header) == 1 + 49
    assert json.loads((out / "tune.json").read_text())["t_op_s"] == data["t_op_s"]
    assert not list(out.glob(".*.tmp"))


def test_tune_prints_the_schedule_margin_and_comparison(capsys):
    assert main(["tune", str(RIG_A_RAMPS), "--grid", "5", "--no-verify"]) == 0
    text = capsys.readouterr().out
    assert "recommended" in text and "Eqs. 33-34" in text and "margin 0.8 − max Ψ" in text
    assert "against the Eqs. 33-34 schedule" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--span", "2:1"], "--span must have 0 < LOW < HIGH"),
        (["--resolution", "0.1"], '--resolution must be a time such as "3 s", got "0.1" without a unit'),
        (["--resolution", "-1 s"], 'pulsectl: error: --resolution must be >= 0 s, got "-1 s"'),
        (["--resolution", "-0.5 min"], '--resolution must be >= 0 s, got "-0.5 min"'),
        (["--grid", "1"], "--grid must be >= 2"),
    ],
)
def test_tune_bad_options_are_one_line_errors(capsys, argv, message):
    assert main(["tune", str(RIG_A_160), *argv]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_tune_of_a_bridging_gap_exits_2(capsys):
    assert main(["tune", str(ROOT / "scenarios" / "rig_a_gap40.toml")]) == EXIT_ERROR
    assert "the gap bridges" in capsys.readouterr().err


def test_ctrl_c_writes_the_partial_grid(tmp_path, capsys, monkeypatch):
    import pulsectl.commands.tune as tune_command

    monkeypatch.setattr(tune_command, "SerialRunner", lambda: InterruptingRunner(after=3))
    out = tmp_path / "partial"
    out.mkdir()
    for name in ("tune.json", "tune_heatmap.png"):  # an earlier, complete run's
        (out / name).write_text("earlier")
    assert main(["tune", str(RIG_A_160), "--grid", "8", "--out", str(out)]) == 130
    assert "interrupted; wrote" in capsys.readouterr().err
    lines = (out / "tune_grid.csv").read_text().splitlines()
    assert 1 < len(lines) < 1 + 64
    assert not list(out.glob(".*.tmp"))
    # One run's set: the earlier run's result and heatmap do not stay beside this run's grid.
    assert sorted(p.name for p in out.iterdir()) == ["tune_grid.csv"]


# --------------------------------------------------------------------------- the Tuner's steps


@pytest.fixture(scope="module")
def ramps_tuner(rig_a_ramps):
    return Tuner.for_scenario(rig_a_ramps, grid=5, resolution_s=0.1, verify=False)


def test_the_edge_is_the_shortest_feasible_idle(ramps_tuner, rig_a_ramps):
    """At edge(t_op) every cycle keeps psi_max on the plant's ramp map; 1 % shorter does not."""
    t_op = np.array([0.8, 0.9, 1.0]) * ramps_tuner.eqs_33_34[0]
    need = ramps_tuner.edge(t_op)
    assert np.isfinite(need).all()
    inputs = [plant_inputs(rig_a_ramps)]
    psi_max = rig_a_ramps.control.psi_max
    at = evaluate_schedules(inputs, t_op, need, method="ramp-map", psi_max=psi_max)
    short = evaluate_schedules(inputs, t_op, 0.99 * need, method="ramp-map", psi_max=psi_max)
    assert at.feasible.all() and not short.feasible.any()


def test_round_keeps_the_schedule_feasible_on_the_timer_grid(ramps_tuner, rig_a_ramps):
    """t_op rounded down and t_idle up to 0.1 s, and the rounded schedule still keeps psi_max."""
    t_op = 0.97 * ramps_tuner.eqs_33_34[0]
    optimum = Optimum(t_op_s=t_op, t_idle_s=float(ramps_tuner.edge(np.array([t_op]))[0]))
    t_op_r, t_idle_r = ramps_tuner.round(optimum)
    assert t_op_r <= optimum.t_op_s < t_op_r + 0.1
    assert_allclose([t_op_r * 10, t_idle_r * 10], np.round([t_op_r * 10, t_idle_r * 10]), atol=1e-6)
    r = evaluate_schedules([plant_inputs(rig_a_ramps)], t_op_r, t_idle_r, psi_max=rig_a_ramps.control.psi_max)
    assert r.feasible.all()


def test_the_tuner_gives_what_tune_schedule_gives(ramps_tuner, rig_a_ramps):
    """Also after the tuner's steps were used on their own: a run counts its own evaluations."""
    ramps_tuner.edge(np.array([ramps_tuner.eqs_33_34[0]]))
    a = ramps_tuner.run()
    b = tune_schedule(rig_a_ramps, grid=5, resolution_s=0.1, verify=False)
    assert a.to_dict() == b.to_dict()


def test_check_is_skipped_without_verify(ramps_tuner):
    assert ramps_tuner.check({"baseline": ramps_tuner.eqs_33_34}) is None


@pytest.mark.parametrize("name", list(UNCERTAIN_PARAMETERS))
def test_every_uncertain_parameter_is_read_and_set_in_the_same_place(rig_a, name):
    """The one table: the nominal value read from the scenario is the plant inputs' value, and
    with_parameters sets exactly that value (10 % up) and nothing else of its object."""
    parameter = UNCERTAIN_PARAMETERS[name]
    base = plant_inputs(rig_a)
    nominal = nominal_value(rig_a, name)
    read = parameter.nominal or parameter.field
    assert_allclose(getattr(getattr(base, parameter.section), read), nominal, rtol=1e-15)
    changed = with_parameters(base, **{name: 1.1 * nominal})
    assert_allclose(getattr(getattr(changed, parameter.section), read), 1.1 * nominal, rtol=1e-12)
    before, after = getattr(base, parameter.section), getattr(changed, parameter.section)
    others = [f for f in vars(before) if f != parameter.field]
    assert all(getattr(before, f) == getattr(after, f) for f in others)


def _children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to see the pool's workers")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_tune_and_its_pool_workers(tmp_path, signum):
    """``tune --method plant`` on two workers, signalled while they evaluate: status 130, one line,
    no worker left running (before, Ctrl-C waited for their running tasks and SIGTERM left them
    orphaned), and of the output only the partial grid, whole."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "pulsectl", "tune", str(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml")]
    argv += ["--method", "plant", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(
        argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        workers: set[int] = set()
        for _ in range(1200):  # the imports and the pool's start, on a loaded machine
            workers = _children(proc.pid)
            if len(workers) >= 2 or proc.poll() is not None:
                break
            time.sleep(0.05)
        assert proc.poll() is None and len(workers) >= 2, "tune ended or started no pool"
        time.sleep(0.5)  # the workers take their first tasks
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stderr.strip().splitlines()[-1].startswith("pulsectl: interrupted")
    alive = {pid for pid in workers if Path(f"/proc/{pid}").exists()}
    assert not alive, f"pool workers still running after tune ended: {sorted(alive)}"
    # Interrupted in the grid: the points done so far, as tune_grid.csv (whole lines), or nothing yet.
    written = sorted(p.name for p in out.iterdir()) if out.exists() else []
    assert written in ([], ["tune_grid.csv"]), written
    if written:
        assert (out / "tune_grid.csv").read_text().endswith("\n")
