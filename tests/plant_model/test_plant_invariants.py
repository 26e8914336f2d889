"""Invariants of the discrete-event plant: mass balance at every trace row, Ψ in [0, 1], flows >= 0.

Deterministic on the full rig A discharge, and under Hypothesis over random valid scenarios
(geometry, drive and its ramps, fill, outlet behaviour, consolidation, level switches) and random
command sequences. Each run is bounded in simulated time and in its number of events, so that a
zero-progress loop fails instead of hanging (see conftest.run_plant).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from plant_model.hopper import HopperGeometry
from plant_model.materials import REFERENCE_LIMESTONE
from plant_model.plant import TRACE_COLUMNS, PlantConfig
from plant_model.settings import ConsolidationSettings, SensorSettings
from plant_model.vibration import Drive

COL = {name: i for i, name in enumerate(TRACE_COLUMNS)}
#: Ψ may leave [0, 1] by this much (round-off).
PSI_SLACK = 1e-12


def assert_invariants(plant):
    """Mass balance (1e-9 relative) at every row, Ψ in [0, 1], masses and flows >= 0, time order."""
    rows = plant.rows
    assert rows, "the plant recorded no trace"
    m0 = plant.initial_mass_kg
    scale = m0 if m0 > 0.0 else 1.0
    numeric = np.array([[row[COL[name]] for name in TRACE_COLUMNS[:9]] for row in rows], dtype=float)
    t, silo, hopper, discharged, psi = (numeric[:, COL[n]] for n in TRACE_COLUMNS[:5])
    gap, outlet = numeric[:, COL["gap_flow_kg_s"]], numeric[:, COL["outlet_flow_kg_s"]]
    assert_allclose(silo + hopper + discharged, m0, rtol=0, atol=1e-9 * scale)
    assert np.all(psi >= -PSI_SLACK) and np.all(psi <= 1.0 + PSI_SLACK), (psi.min(), psi.max())
    # Exactly >= 0, not to round-off: a negative mass prints as "-0.0" and is a lie.
    assert np.all(silo >= 0.0) and np.all(hopper >= 0.0) and np.all(discharged >= 0.0)
    assert plant.silo_kg >= 0.0 and plant.hopper_kg >= 0.0 and plant.discharged_kg >= 0.0
    assert np.all(gap >= 0.0) and np.all(outlet >= 0.0)
    assert np.all(np.diff(t) >= 0.0)
    assert np.all(np.diff(discharged) >= -1e-12 * scale), "discharged mass never decreases"
    assert np.all(np.diff(silo) <= 1e-12 * scale), "the silo never refills"
    exposure_time = plant.config.consolidation.exposure_time_s
    for event in plant.events:
        if event.kind == "consolidated":
            assert event.detail["exposure_s"] == pytest.approx(exposure_time, rel=1e-9), event
    times = [e.time_s for e in plant.events]
    assert all(a <= b for a, b in itertools.pairwise(times))


def assert_run_peaks(plant):
    """``run_peaks_psi()``: the trace's highest Ψ from each run request after a stop to the next (1e-12).

    The oracle is the trace itself (Ψ is monotone between event rows, so the rows hold the
    peaks), cut at the command events that request a run after a stop.
    """
    starts, running = [], False
    for event in plant.events:
        if event.kind == "command":
            if event.detail["run"] and not running:
                starts.append(event.time_s)
            running = event.detail["run"]
    peaks = plant.run_peaks_psi()
    assert len(peaks) == len(starts)
    if not starts:
        return
    t = np.array([row[COL["t_s"]] for row in plant.rows])
    psi = np.array([row[COL["psi"]] for row in plant.rows])
    ends = [*starts[1:], plant.t_s]
    want = [psi[(t >= a) & (t <= b)].max() for a, b in zip(starts, ends, strict=True)]
    assert_allclose(peaks, want, rtol=0, atol=1e-12)


def test_mass_balance_every_row_full_discharge_3s_ramps(plant_runner, rig_a_160, limestone, rig_a_160_design):
    """Rig A, 2.5 m³, 3 s ramps, 21 s timer, to empty: silo + hopper + discharged = M0 (1e-9), every row."""
    d = rig_a_160_design
    config = PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3, 3.0, 3.0), fill_mass_kg=2.5 * 751.0)
    run = plant_runner(config, timer=(21.0, d.t_idle_s))
    plant = run.plant
    assert plant.done.triggered
    assert len(plant.rows) > 4000
    assert_invariants(plant)
    assert_run_peaks(plant)
    assert plant.discharged_kg == pytest.approx(config.fill_mass_kg, rel=1e-12)


def test_mass_balance_every_row_bridging_outlet_and_consolidation(plant_runner, rig_a_160, limestone):
    """bridges_below_b_min, consolidation "step", level switches, frequency changes while ramping."""
    config = PlantConfig(
        rig_a_160,
        limestone,
        Drive(25.0, 1e-3, 4.0, 2.0),
        fill_mass_kg=60.0,
        outlet_when_idle="bridges_below_b_min",
        sensors=SensorSettings(level_switches=(0.3, 0.9)),
        consolidation=ConsolidationSettings("step", exposure_time_s=4.0, outlet_flow_factor=0.3),
    )
    commands = [
        (0.0, True, None),
        (2.0, True, 40.0),
        (5.0, True, 12.0),
        (30.0, False, None),
        (31.0, True, 30.0),
        (90.0, False, None),
        (150.0, True, None),
    ]
    run = plant_runner(config, commands=commands, until_s=600.0)
    assert_invariants(run.plant)
    kinds = {e.kind for e in run.plant.events}
    assert {"outlet_opens", "outlet_closes", "full", "consolidated", "silo_empty"} <= kinds


# -- Hypothesis -------------------------------------------------------------------------------------

ramp_s = st.one_of(st.just(0.0), st.floats(0.0, 10.0))


@st.composite
def scenarios(draw):
    """A valid PlantConfig, a command sequence (t_s, run, frequency_hz) and a horizon, in s."""
    diameter = draw(st.floats(0.3, 1.5))
    hopper = HopperGeometry(
        diameter,
        diameter * draw(st.floats(0.03, 0.45)),
        diameter * draw(st.floats(0.15, 0.9)),
        math.radians(draw(st.floats(15.0, 45.0))),
        draw(st.one_of(st.none(), st.floats(0.005, 0.5))),
    )
    powder = replace(REFERENCE_LIMESTONE, permeation_size_m=draw(st.floats(20e-6, 80e-6)))
    drive = Drive(draw(st.floats(10.0, 50.0)), draw(st.floats(0.3e-3, 2e-3)), draw(ramp_s), draw(ramp_s))
    consolidation = draw(
        st.one_of(
            st.just(ConsolidationSettings()),
            st.builds(
                lambda e, f: ConsolidationSettings("step", e, f), st.floats(0.1, 30.0), st.floats(0.1, 1.0)
            ),
        )
    )
    switches = tuple(sorted(draw(st.lists(st.floats(0.05, 0.95), max_size=3, unique=True))))
    config = PlantConfig(
        hopper,
        powder,
        drive,
        fill_mass_kg=draw(st.one_of(st.just(0.0), st.floats(0.0, 1.0), st.floats(1.0, 3000.0))),
        outlet_when_idle=draw(st.sampled_from(["keeps_flowing", "bridges_below_b_min"])),
        sensors=SensorSettings(level_switches=switches),
        consolidation=consolidation,
        psi_max=draw(st.one_of(st.just(0.8), st.just(1.0), st.floats(0.3, 1.0))),
        initial_psi=draw(st.one_of(st.just(0.0), st.floats(0.0, 1.0))),
    )
    t, commands = 0.0, []
    for _ in range(draw(st.integers(0, 8))):
        t += draw(st.one_of(st.just(0.0), st.floats(0.0, 60.0)))
        commands.append((t, draw(st.booleans()), draw(st.one_of(st.none(), st.floats(0.0, 50.0)))))
    return config, commands, t + draw(st.floats(1.0, 300.0))


def _gap_opens_on_ramp_example(gap_width_m, half_angle_deg, frequency_hz, amplitude_m):
    """A gram-size fill, the drive stopped then restarted at t = 1 s on a 1 s ramp: the gap opens on it.

    The tabulated gap antiderivative differs by −1e-16 kg over the step that ends at the gap's
    opening; the plant passed that straight on and discharged −4e-17 kg (found by Hypothesis).
    """
    config = PlantConfig(
        HopperGeometry(1.0, gap_width_m, 0.5, math.radians(half_angle_deg)),
        REFERENCE_LIMESTONE,
        Drive(frequency_hz, amplitude_m, 1.0, 0.0),
        fill_mass_kg=1.0,
    )
    return config, [(1.0, False, None), (1.0, True, None)], 2.0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
@example(_gap_opens_on_ramp_example(0.25, 15.0, 10.0, 0.001953125))
@example(_gap_opens_on_ramp_example(0.375, 20.0, 11.0, 0.0016365181645019316))
@example(_gap_opens_on_ramp_example(0.25, 19.0, 11.0, 0.001953125))
@example(
    (  # the gap flows at rest faster than the outlet: no balance frequency to bracket (found by explore)
        PlantConfig(
            HopperGeometry(1.5, 0.5625, 0.375, math.radians(15.0)),
            replace(REFERENCE_LIMESTONE, permeation_size_m=4.1989561831916515e-05),
            Drive(10.0, 0.001953125, 0.0, 1.0),
            fill_mass_kg=1.0,
        ),
        [(0.0, True, None), (0.0, False, None)],
        1.0,
    )
)
@example(
    (  # a fill of 3e-268 kg: the outlet's clamp lost it in round-off, silo + hopper + discharged = 0
        PlantConfig(
            HopperGeometry(0.5310925568847127, 0.21366227506433252, 0.26554627844235634, math.radians(15.0)),
            replace(REFERENCE_LIMESTONE, permeation_size_m=3.4084918723058046e-05),
            Drive(21.4609375, 0.001, 8.359375, 0.0),
            fill_mass_kg=3.078826556821698e-268,
        ),
        [(0.0, True, None)],
        3.0,
    )
)
@example(
    (  # full at the start, 1 s ramp: Ψ dips, rises past 1 and the silo empties on the ramp (explore)
        PlantConfig(
            HopperGeometry(1.0, 0.25, 0.375, math.radians(15.0)),
            replace(REFERENCE_LIMESTONE, permeation_size_m=4.6975892828379564e-05),
            Drive(10.0, 0.001953125, 1.0, 0.0),
            fill_mass_kg=1.0,
            initial_psi=1.0,
        ),
        [(0.0, True, None)],
        1.0,
    )
)
def test_invariants_random_scenarios_and_commands(plant_runner, scenario):
    """Mass conserved (1e-9) at every row, Ψ in [0, 1], flows >= 0, ordered events, and the run ends."""
    config, commands, until_s = scenario
    run = plant_runner(config, commands=commands, until_s=until_s, sample_every_s=5.0)
    plant = run.plant
    assert_invariants(plant)
    assert_run_peaks(plant)
    assert plant.done.triggered or run.plant.t_s == pytest.approx(until_s)
    if plant.done.triggered:
        assert plant.silo_kg == 0.0 and plant.hopper_kg == 0.0
        assert plant.discharged_kg == pytest.approx(plant.initial_mass_kg, rel=1e-9, abs=1e-300)


def test_bridged_outlet_fills_to_full_without_negative_discharge(plant_runner, rig_a_160, limestone):
    """Rig A 160 mm gap with a 50 mm outlet, which bridges (b_min,cone > 50 mm): nothing leaves.

    The gap fills the volume to Ψ = 1 while the outlet passes nothing; snapping the hopper to
    the full level used to take the round-off from the discharged side, which was 0, and left
    discharged = −tiny ("discharged -0.0" in simulate). It must stay exactly 0.
    """
    hopper = replace(rig_a_160, outlet_width_m=0.05)
    config = PlantConfig(
        hopper, limestone, Drive(25.0, 1e-3), fill_mass_kg=500.0, outlet_when_idle="bridges_below_b_min"
    )
    run = plant_runner(config, commands=[(0.0, True, None)], until_s=120.0)
    plant = run.plant
    assert "full" in {e.kind for e in plant.events}
    assert_invariants(plant)
    assert plant.discharged_kg == 0.0
    assert math.copysign(1.0, plant.discharged_kg) == 1.0  # +0.0, not −0.0
