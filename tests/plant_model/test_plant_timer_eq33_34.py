"""The discrete-event plant under the Eq. 33-34 timer schedule, continuous vibration, and 3 s ramps.

Rig A of Table 1 with the 160 mm gap, the reference limestone at 25 Hz and 1 mm (docs/model.md §7),
2.5 m³ of powder in the silo. Oracles: Eqs. 32-34 in closed form (ramps of 0 s), and the
"knife edge" of docs/model.md §7.2 for 3 s ramps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from plant_model.plant import TRACE_COLUMNS, PlantConfig
from plant_model.vibration import Drive

FILL_KG = 2.5 * 751.0
COL = {name: i for i, name in enumerate(TRACE_COLUMNS)}


def column(plant, name):
    return np.array([row[COL[name]] for row in plant.rows])


def cycle_starts(plant):
    """Times of the run commands (the operation starts)."""
    return np.array([e.time_s for e in plant.events if e.kind == "command" and e.detail["run"]])


def peaks_per_cycle(plant, period_s):
    """Largest Ψ of the trace rows within each period [k·T, (k+1)·T) (event rows hold the peaks)."""
    t, psi = column(plant, "t_s"), column(plant, "psi")
    n = int(t[-1] // period_s) + 1
    return np.array([psi[(t >= k * period_s) & (t < (k + 1) * period_s)].max() for k in range(n)])


@pytest.fixture(scope="module")
def timer_no_ramps(plant_runner, rig_a_160, limestone, rig_a_160_design):
    """The full discharge under the Eq. 33-34 schedule with ramps of 0 s."""
    d = rig_a_160_design
    config = PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3), fill_mass_kg=FILL_KG)
    return plant_runner(config, timer=(d.t_op_s, d.t_idle_s)), d


def test_eq33_34_no_ramps_psi_peaks_at_psi_max_every_cycle(timer_no_ramps):
    """Eqs. 32-34, ramps 0 s: Ψ reaches Ψ_max = 0.8 in every full cycle before the silo empties (1e-9)."""
    run, d = timer_no_ramps
    plant = run.plant
    period = d.t_op_s + d.t_idle_s
    peaks = peaks_per_cycle(plant, period)
    full_cycles = int(plant.silo_empty_time_s // period)  # the last one is cut short by the silo
    assert full_cycles >= 50
    assert_allclose(peaks[:full_cycles], 0.8, rtol=0, atol=1e-9)
    assert plant.max_psi == pytest.approx(0.8, abs=1e-9)
    # What the plant itself reports per run (start to next start): the same 0.8.
    assert_allclose(plant.run_peaks_psi()[:full_cycles], 0.8, rtol=0, atol=1e-9)


def test_eq33_34_no_ramps_psi_back_to_zero_at_each_operation_start(timer_no_ramps):
    """Eq. 34: the idle time empties the volume exactly, Ψ = 0 (1e-9) as the next operation starts."""
    run, _ = timer_no_ramps
    plant = run.plant
    command_rows = [row for row in plant.rows if row[COL["event"]] == "command"]
    commands = [e for e in plant.events if e.kind == "command"]
    assert len(command_rows) == len(commands)
    starts = [row[COL["psi"]] for row, e in zip(command_rows, commands, strict=True) if e.detail["run"]]
    assert len(starts) >= 50
    assert_allclose(starts, 0.0, rtol=0, atol=1e-9)


def test_eq33_34_no_ramps_discharged_is_outlet_flow_times_t(timer_no_ramps):
    """Eqs. 28, 34: the outlet never stops, discharged = ṁ_II·t at each sample while the silo holds powder."""
    run, d = timer_no_ramps
    keep = run.silo > 0.0
    assert keep.sum() > 4000
    assert_allclose(run.discharged[keep], d.outlet.mass_flow_kg_s * run.t[keep], rtol=1e-9)
    # Every trace row too (event rows included), t > 0.
    plant = run.plant
    t, discharged = column(plant, "t_s"), column(plant, "discharged_kg")
    rows = (column(plant, "silo_mass_kg") > 0.0) & (t > 0.0)
    assert_allclose(discharged[rows], d.outlet.mass_flow_kg_s * t[rows], rtol=1e-9)


def test_eq33_34_no_ramps_mean_throughput_and_cycle_count(timer_no_ramps):
    """Mean throughput = ṁ_II; the operations = the periods t_op + t_idle that start before empty."""
    run, d = timer_no_ramps
    plant = run.plant
    m2 = d.outlet.mass_flow_kg_s
    t_done = plant.env.now
    assert plant.discharged_kg == pytest.approx(FILL_KG, rel=1e-12)
    assert plant.discharged_kg / t_done == pytest.approx(m2, rel=1e-9)
    assert t_done == pytest.approx(FILL_KG / m2, rel=1e-9)
    period = d.t_op_s + d.t_idle_s
    assert len(cycle_starts(plant)) == math.floor(t_done / period) + 1 == 54
    # The silo empties during the last operation: after n full charges of ṁ_I·t_op.
    m1 = d.gap.mass_flow_kg_s
    n_full = math.floor(FILL_KG / (m1 * d.t_op_s))
    expected = n_full * period + (FILL_KG - n_full * m1 * d.t_op_s) / m1
    assert plant.silo_empty_time_s == pytest.approx(expected, rel=1e-12)


def test_eq33_34_no_ramps_every_cycle_logs_psi_max_and_hopper_empty(timer_no_ramps):
    """Every full cycle crosses Ψ_max rising and empties the volume, each at a command's very instant.

    Both events are in the log (a command at the instant of a planned event must not swallow it).
    """
    run, d = timer_no_ramps
    plant = run.plant
    full_cycles = int(plant.silo_empty_time_s // (d.t_op_s + d.t_idle_s))
    levels = [e for e in plant.events if e.kind == "level" and e.detail["rising"]]
    empties = [e for e in plant.events if e.kind == "hopper_empty"]
    assert len(levels) >= full_cycles
    assert len(empties) >= full_cycles


def test_continuous_fills_at_eq32_time_then_region_ii(plant_runner, rig_a_160, limestone, rig_a_160_design):
    """Continuous, Eq. 32: Ψ = 1 at ρ_b·V/(ṁ_I − ṁ_II), then throttled to ṁ_II (Fig. 6 region II)."""
    d = rig_a_160_design
    m1, m2 = d.gap.mass_flow_kg_s, d.outlet.mass_flow_kg_s
    config = PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3), fill_mass_kg=FILL_KG)
    t_full = limestone.bulk_density_kg_m3 * rig_a_160.hopper_volume_m3 / (m1 - m2)
    plant = plant_runner(config, commands=[(0.0, True, None)], until_s=200.0).plant
    full = [e for e in plant.events if e.kind == "full"]
    assert len(full) == 1
    assert full[0].time_s == pytest.approx(t_full, rel=1e-9)
    t, psi = column(plant, "t_s"), column(plant, "psi")
    gap, out = column(plant, "gap_flow_kg_s"), column(plant, "outlet_flow_kg_s")
    after = t > t_full + 1e-9
    assert_allclose(psi[after], 1.0, rtol=0, atol=1e-12)
    assert_allclose(gap[after], m2, rtol=1e-12)
    assert_allclose(out[after], m2, rtol=1e-12)
    assert_allclose(column(plant, "discharged_kg")[t > 0], m2 * t[t > 0], rtol=1e-9)
    assert plant.time_full_vibrating_s == pytest.approx(200.0 - t_full, rel=1e-9)
    # It keeps growing while the drive runs.
    plant_2 = plant_runner(config, commands=[(0.0, True, None)], until_s=400.0).plant
    assert plant_2.time_full_vibrating_s == pytest.approx(400.0 - t_full, rel=1e-9)


@pytest.fixture(scope="module")
def ramps_3s(plant_runner, rig_a_160, limestone, rig_a_160_design):
    """Timer runs with 3 s ramps: the plain Eq. 33 t_op, 21 s, 30 s (the idle time of Eq. 34 each)."""
    d = rig_a_160_design
    config = PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3, 3.0, 3.0), fill_mass_kg=FILL_KG)
    runs = {}
    for label, t_op in (("eq33", d.t_op_s), ("21s", 21.0), ("30s", 30.0)):
        period = t_op + d.t_idle_s
        plant = plant_runner(config, timer=(t_op, d.t_idle_s), until_s=8 * period).plant
        runs[label] = (plant, period)
    return runs, d


def test_knife_edge_eq33_t_op_with_3s_ramps_stays_below_psi_max(ramps_3s):
    """Knife edge, docs/model.md §7.2: 3 s ramps, the plain Eq. 33 t_op (19.6 s): peak Ψ 0.76 < 0.8."""
    runs, _ = ramps_3s
    plant, period = runs["eq33"]
    peaks = peaks_per_cycle(plant, period)[:-1]
    assert np.all(peaks < 0.8)
    assert_allclose(peaks, 0.7644, atol=1e-3)  # measured: 0.76440 in every cycle
    assert np.ptp(peaks) < 1e-9  # the volume empties in each idle time: every cycle alike


def test_knife_edge_eq33_t_op_with_3s_ramps_loses_throughput(
    plant_runner, rig_a_160, limestone, rig_a_160_design
):
    """With 3 s ramps the plain Eq. 33-34 schedule's throughput falls below ṁ_II (measured 0.4342 kg/s)."""
    d = rig_a_160_design
    config = PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3, 3.0, 3.0), fill_mass_kg=FILL_KG)
    plant = plant_runner(config, timer=(d.t_op_s, d.t_idle_s), sample_every_s=0).plant
    throughput = plant.discharged_kg / plant.env.now
    assert throughput < 0.98 * d.outlet.mass_flow_kg_s
    assert throughput == pytest.approx(0.4342, abs=1e-3)


def test_knife_edge_21s_creeps_past_psi_max(ramps_3s):
    """Knife edge, docs/model.md §7.2: t_op = 21 s with 3 s ramps creeps up cycle by cycle past Ψ_max.

    Measured: 0.823, 0.853, 0.884, 0.914, 0.944, 0.975, then 1 (full) in cycle 7, about +0.030 a
    cycle; the earlier estimate "0.94 within three cycles" is faster than the model gives.
    """
    runs, _ = ramps_3s
    plant, period = runs["21s"]
    peaks = peaks_per_cycle(plant, period)
    assert np.all(np.diff(peaks[:6]) > 0.02)
    assert peaks[0] > 0.8
    assert_allclose(peaks[:6], [0.8228, 0.8532, 0.8836, 0.9140, 0.9444, 0.9748], atol=2e-4)
    assert peaks[6] == pytest.approx(1.0, abs=1e-12)
    assert plant.time_above_psi_max_vibrating_s > 0.0


def test_knife_edge_30s_fills_the_volume(ramps_3s):
    """Knife edge, docs/model.md §7.2: t_op = 30 s with 3 s ramps fills the volume (Ψ = 1) in cycle 1."""
    runs, _ = ramps_3s
    plant, period = runs["30s"]
    full = [e.time_s for e in plant.events if e.kind == "full"]
    assert full and full[0] < period
    assert peaks_per_cycle(plant, period)[0] == pytest.approx(1.0, abs=1e-12)
    assert plant.time_full_vibrating_s > 0.0
