"""The event-driven plant against the independent fixed-step reference (tests/fixed_step.py).

Both integrate Eq. 32 with its bounds, the drive ramps and the bridging at b_min(v_peak(f)) of
docs/model.md §5-6; the plant computes every crossing exactly, the reference takes forward Euler steps
of dt. They must agree to O(dt): crossing times within a few dt, Ψ(t) within a few steps' worth of
the largest flow, and both mass balances closed.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from fixed_step import CROSSING_KINDS, simulate_fixed_step
from numpy.testing import assert_allclose

from plant_model.plant import TRACE_COLUMNS, PlantConfig
from plant_model.settings import ConsolidationSettings, SensorSettings
from plant_model.vibration import Drive

COL = {name: i for i, name in enumerate(TRACE_COLUMNS)}
#: Kinds the two share (the reference has no "balance" or "command" events).
SHARED_KINDS = tuple(k for k in CROSSING_KINDS if k != "empty")


def timer_edges(t_op_s, t_idle_s, cycles):
    edges = []
    for k in range(cycles):
        t0 = k * (t_op_s + t_idle_s)
        edges += [(t0, True, None), (t0 + t_op_s, False, None)]
    return edges


def plant_crossings(plant):
    """(kind, level, rising) → times, from the plant's event log."""
    out: dict[tuple, list[float]] = {}
    for e in plant.events:
        if e.kind not in SHARED_KINDS:
            continue
        if e.kind in ("level", "full", "hopper_empty"):
            key = (e.kind, e.detail["psi"], e.detail["rising"])
        else:
            key = (e.kind, None, None)
        out.setdefault(key, []).append(e.time_s)
    return out


def reference_crossings(result):
    out: dict[tuple, list[float]] = {}
    for c in result.crossings:
        if c.kind not in SHARED_KINDS:
            continue
        key = (
            (c.kind, c.level, c.rising)
            if c.kind in ("level", "full", "hopper_empty")
            else (c.kind, None, None)
        )
        out.setdefault(key, []).append(c.time_s)
    return out


def assert_agree(run, result, *, time_tol_s, psi_tol, expect_kinds=()):
    """Same crossings (kind, level, direction, count) within time_tol_s; Ψ at the samples within psi_tol."""
    plant = run.plant
    p, r = plant_crossings(plant), reference_crossings(result)
    assert sorted(p, key=str) == sorted(r, key=str), (
        f"plant {sorted(p, key=str)} vs reference {sorted(r, key=str)}"
    )
    for key in p:
        assert len(p[key]) == len(r[key]), f"{key}: plant {p[key]} vs reference {r[key]}"
        assert_allclose(r[key], p[key], rtol=0, atol=time_tol_s, err_msg=str(key))
    for kind in expect_kinds:
        assert any(k[0] == kind for k in p), f"the scenario should show {kind!r}"
    # Ψ at the common sample times (whole seconds).
    common, i_p, i_r = np.intersect1d(np.round(run.t, 6), np.round(result.t_s, 6), return_indices=True)
    assert common.size >= 10
    assert_allclose(result.psi[i_r], run.psi[i_p], rtol=0, atol=psi_tol)
    # Both mass balances close.
    assert result.mass_balance_error < 1e-9
    m0 = plant.initial_mass_kg
    totals = np.array(
        [
            row[COL["silo_mass_kg"]] + row[COL["hopper_mass_kg"]] + row[COL["discharged_kg"]]
            for row in plant.rows
        ]
    )
    assert_allclose(totals, m0, rtol=1e-9)


def psi_tolerance(design, capacity_kg, dt_s, steps=10):
    """Ψ error of ``steps`` steps at the largest flow."""
    return steps * dt_s * max(design.gap.mass_flow_kg_s, design.outlet.mass_flow_kg_s) / capacity_kg


def capacity(config):
    return config.powder.bulk_density_kg_m3 * config.hopper.hopper_volume_m3


@pytest.fixture(scope="module")
def base(rig_a_160, limestone):
    return PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3, 3.0, 3.0), fill_mass_kg=2.5 * 751.0)


def run_both(plant_runner, config, commands, until_s, dt_s):
    run = plant_runner(config, commands=commands, until_s=until_s)
    result = simulate_fixed_step(config, commands, dt_s=dt_s, until_s=until_s)
    return run, result


def test_reference_3s_ramps_21s_timer(plant_runner, base, rig_a_160_design):
    """3 s ramps, t_op = 21 s: gap opening/closing, Ψ_max crossings both ways, Ψ(t) over three cycles."""
    d, dt = rig_a_160_design, 1e-3
    commands = timer_edges(21.0, d.t_idle_s, 3)
    run, result = run_both(plant_runner, base, commands, 240.0, dt)
    assert_agree(
        run,
        result,
        time_tol_s=5 * dt,
        psi_tol=psi_tolerance(d, capacity(base), dt),
        expect_kinds=("gap_opens", "gap_closes", "level"),
    )
    assert result.max_psi == pytest.approx(run.plant.max_psi, abs=psi_tolerance(d, capacity(base), dt))
    assert result.time_above_psi_max_vibrating_s == pytest.approx(
        run.plant.time_above_psi_max_vibrating_s, abs=10 * dt
    )


def test_reference_3s_ramps_30s_timer_fills(plant_runner, base, rig_a_160_design):
    """3 s ramps, t_op = 30 s: Ψ reaches 1 (full), throttled, then drains; at dt = 1e-4."""
    d, dt = rig_a_160_design, 1e-4
    commands = timer_edges(30.0, d.t_idle_s, 1)
    run, result = run_both(plant_runner, base, commands, 60.0, dt)
    assert_agree(
        run, result, time_tol_s=5 * dt, psi_tol=psi_tolerance(d, capacity(base), dt), expect_kinds=("full",)
    )
    assert result.time_full_vibrating_s == pytest.approx(run.plant.time_full_vibrating_s, abs=10 * dt)


def test_reference_outlet_bridges_below_b_min(plant_runner, base, rig_a_160_design):
    """outlet_when_idle = "bridges_below_b_min": the outlet opens, closes on the ramps, holds Ψ while idle."""
    d, dt = rig_a_160_design, 1e-3
    config = replace(base, outlet_when_idle="bridges_below_b_min", watch_levels=(0.5,))
    commands = timer_edges(d.t_op_s, d.t_idle_s, 3)
    run, result = run_both(plant_runner, config, commands, 240.0, dt)
    assert_agree(
        run,
        result,
        time_tol_s=5 * dt,
        psi_tol=psi_tolerance(d, capacity(config), dt),
        expect_kinds=("outlet_opens", "outlet_closes", "full"),
    )


def test_reference_consolidation_from_above_psi_max(plant_runner, base, rig_a_160_design):
    """Consolidation "step" from Ψ = 0.9, vibrating: consolidated after exposure_time_s, recovers at empty."""
    d, dt = rig_a_160_design, 1e-3
    config = replace(
        base,
        drive=Drive(25.0, 1e-3, 2.0, 2.0),
        initial_psi=0.9,
        consolidation=ConsolidationSettings("step", exposure_time_s=3.0, outlet_flow_factor=0.5),
    )
    commands = [(0.0, True, None), (40.0, False, None), (200.0, True, None), (215.0, False, None)]
    run, result = run_both(plant_runner, config, commands, 320.0, dt)
    assert_agree(
        run,
        result,
        time_tol_s=5 * dt,
        psi_tol=psi_tolerance(d, capacity(config), dt),
        expect_kinds=("consolidated", "consolidation_recovered", "full", "hopper_empty"),
    )


def test_reference_consolidation_rising_through_psi_max(rig_a_160_design, base):
    """The reference, consolidation "step" from Ψ = 0: consolidated at t(Ψ_max) + exposure_time_s."""
    d, dt = rig_a_160_design, 1e-3
    config = replace(
        base,
        drive=Drive(25.0, 1e-3),
        consolidation=ConsolidationSettings("step", exposure_time_s=2.0, outlet_flow_factor=0.5),
    )
    result = simulate_fixed_step(config, [(0.0, True, None), (40.0, False, None)], dt_s=dt, until_s=200.0)
    t_psi_max = d.t_op_s  # Eq. 33 with ramps of 0 s
    assert result.first("level", level=0.8, rising=True) == pytest.approx(t_psi_max, abs=2 * dt)
    assert result.first("consolidated") == pytest.approx(t_psi_max + 2.0, abs=2 * dt)


def test_reference_and_plant_agree_consolidation_rising_through_psi_max(plant_runner, base, rig_a_160_design):
    """Consolidation "step" from an empty volume, ramps 2 s: plant and reference agree on every crossing.

    (Regression: the plant once planned "consolidated" only at the event after the rising Ψ_max one.)
    """
    d, dt = rig_a_160_design, 1e-3
    config = replace(
        base,
        drive=Drive(25.0, 1e-3, 2.0, 2.0),
        consolidation=ConsolidationSettings("step", exposure_time_s=2.0, outlet_flow_factor=0.5),
    )
    commands = [(0.0, True, None), (40.0, False, None)]
    run, result = run_both(plant_runner, config, commands, 200.0, dt)
    assert_agree(run, result, time_tol_s=5 * dt, psi_tol=psi_tolerance(d, capacity(config), dt))


def test_reference_short_silo_empties(plant_runner, base, rig_a_160_design):
    """A silo of 60 kg: it empties during the second operation, then the volume; both runs end empty."""
    d, dt = rig_a_160_design, 1e-3
    config = replace(
        base,
        fill_mass_kg=60.0,
        drive=Drive(25.0, 1e-3, 2.0, 1.0),
        sensors=SensorSettings(level_switches=(0.2, 0.6)),
    )
    commands = timer_edges(d.t_op_s, d.t_idle_s, 4)
    run, result = run_both(plant_runner, config, commands, 400.0, dt)
    plant = run.plant
    assert plant.done.triggered and result.status == "empty"
    assert result.silo_empty_time_s == pytest.approx(plant.silo_empty_time_s, abs=5 * dt)
    assert result.empty_time_s == pytest.approx(plant.env.now, abs=5 * dt)
    assert result.discharged_kg[-1] == pytest.approx(plant.discharged_kg, rel=1e-9)
    assert_agree(
        run,
        result,
        time_tol_s=5 * dt,
        psi_tol=psi_tolerance(d, capacity(config), dt),
        expect_kinds=("silo_empty", "hopper_empty", "level"),
    )


def test_reference_converges_to_the_plant_at_first_order(plant_runner, base, rig_a_160_design):
    """The reference's Ψ error against the plant falls about tenfold from dt = 1e-2 to 1e-3 (O(dt))."""
    d = rig_a_160_design
    commands = timer_edges(21.0, d.t_idle_s, 2)
    run = plant_runner(base, commands=commands, until_s=160.0)
    errors = []
    for dt in (1e-2, 1e-3):
        result = simulate_fixed_step(base, commands, dt_s=dt, until_s=160.0)
        errors.append(np.max(np.abs(np.interp(run.t, result.t_s, result.psi) - run.psi)))
    assert errors[1] < errors[0] / 5
    assert errors[1] < psi_tolerance(d, capacity(base), 1e-3, steps=2)
    assert math.isfinite(errors[0])
