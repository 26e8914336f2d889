"""Events and integrals of the discrete-event plant in cases built to hit the edges of its event logic.

Each oracle is written out from docs/model.md §5-6: crossings where the closed form puts them, and the
integrals the plant reports (bridged time, exposure) as sums of the intervals between them.
"""

from __future__ import annotations

import math

import pytest
import simpy
from fixed_step import opening_frequency

from plant_model.plant import HopperPlant, PlantConfig
from plant_model.settings import ConsolidationSettings
from plant_model.vibration import Drive


@pytest.fixture(scope="module")
def rig_a_config(rig_a_160, limestone):
    return PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3), fill_mass_kg=10.0)


def test_plant_events_at_command_instant(rig_a_config):
    """A command at the very instant the silo empties: the silo_empty event is still logged and timed.

    Ramps 0 s, drive on at 0: the silo of 10 kg empties at 10 kg / ṁ_I; a stop command at that
    same float instant must not swallow the event (SimPy runs the command before the plant resumes).
    """
    env = simpy.Environment()
    plant = HopperPlant(env, rig_a_config)
    plant.command(True)
    t_empty = rig_a_config.fill_mass_kg / plant.flows.flows_at(25.0)[0]

    def stop_at_empty():
        yield env.timeout(t_empty)
        plant.command(False)

    env.process(stop_at_empty())
    env.run(until=100.0)
    assert plant.silo_kg == 0.0
    assert [e.kind for e in plant.events].count("silo_empty") == 1
    assert plant.silo_empty_time_s == pytest.approx(t_empty, rel=1e-12)


def test_plant_events_just_after_command_instant_are_kept(rig_a_config):
    """The same stop 1 µs after the silo empties: the event is logged (the race needs the same instant)."""
    env = simpy.Environment()
    plant = HopperPlant(env, rig_a_config)
    plant.command(True)
    t_empty = rig_a_config.fill_mass_kg / plant.flows.flows_at(25.0)[0]

    def stop_after_empty():
        yield env.timeout(t_empty + 1e-6)
        plant.command(False)

    env.process(stop_after_empty())
    env.run(until=100.0)
    assert plant.silo_empty_time_s == pytest.approx(t_empty, rel=1e-12)


def test_gap_bridged_time_is_the_time_below_the_opening_frequency(
    plant_runner, rig_a_160, limestone, rig_a_160_design
):
    """3 s ramps, 3 cycles of t_op = 21 s: bridged time = horizon − 3·(time with f > f_open per cycle).

    Per cycle the gap is open from f_open/rate after the run command to (f_nom − f_open)/rate after
    the stop command, rate = 25 Hz / 3 s (docs/model.md §6.5, a linear VFD ramp).
    """
    d = rig_a_160_design
    config = PlantConfig(rig_a_160, limestone, Drive(25.0, 1e-3, 3.0, 3.0), fill_mass_kg=2.5 * 751.0)
    period = 21.0 + d.t_idle_s
    commands = [
        edge for k in range(3) for edge in ((k * period, True, None), (k * period + 21.0, False, None))
    ]
    run = plant_runner(config, commands=commands, until_s=240.0)
    f_open = opening_frequency(lambda f: float(run.plant.flows.gap_flow(f)))
    rate = 25.0 / 3.0
    open_per_cycle = 21.0 + (25.0 - f_open) / rate - f_open / rate
    assert run.plant.gap_bridged_time_s == pytest.approx(240.0 - 3 * open_per_cycle, abs=1e-9)


def test_gap_opening_frequency_of_the_plant_matches_bisection(rig_a_config):
    """FlowModel.gap_open_hz (closed form of the curve) = where ṁ_I(f) turns positive (bisection)."""
    env = simpy.Environment()
    plant = HopperPlant(env, rig_a_config)
    f_open = opening_frequency(lambda f: float(plant.flows.gap_flow(f)))
    assert plant.flows.gap_open_hz == pytest.approx(f_open, rel=1e-12)
    assert plant.flows.gap_open_hz == pytest.approx(9.2292, abs=1e-4)


def test_consolidation_sets_in_exposure_time_after_psi_max(rig_a_160, limestone, rig_a_160_design):
    """Consolidation "step", ramps 0 s, continuous: Ψ passes Ψ_max at Eq. 33's t_op, consolidated 2 s on."""
    config = PlantConfig(
        rig_a_160,
        limestone,
        Drive(25.0, 1e-3),
        fill_mass_kg=500.0,
        consolidation=ConsolidationSettings("step", exposure_time_s=2.0, outlet_flow_factor=0.5),
    )
    env = simpy.Environment()
    plant = HopperPlant(env, config)
    plant.command(True)
    env.run(until=60.0)
    consolidated = [e for e in plant.events if e.kind == "consolidated"]
    assert len(consolidated) == 1
    assert consolidated[0].time_s == pytest.approx(rig_a_160_design.t_op_s + 2.0, rel=1e-9)
    assert consolidated[0].detail["exposure_s"] == pytest.approx(2.0, rel=1e-9)


def test_consolidation_needs_exposure_when_psi_max_is_one(rig_a_160, limestone):
    """Ψ_max = 1: Ψ > Ψ_max never holds, so no exposure accrues and the volume never consolidates.

    Whatever the rule, a "consolidated" event must come with exposure_s = exposure_time_s (settings.py).
    """
    config = PlantConfig(
        rig_a_160,
        limestone,
        Drive(25.0, 1e-3),
        fill_mass_kg=500.0,
        psi_max=1.0,
        consolidation=ConsolidationSettings("step", exposure_time_s=2.0, outlet_flow_factor=0.5),
    )
    env = simpy.Environment()
    plant = HopperPlant(env, config)
    plant.command(True)
    env.run(until=60.0)
    assert any(e.kind == "full" for e in plant.events)
    for event in plant.events:
        if event.kind == "consolidated":
            assert event.detail["exposure_s"] == pytest.approx(2.0, rel=1e-9)
    assert not plant.consolidated
    assert plant.exposure_s == 0.0


def test_consolidation_from_above_psi_max_after_exposure_time(rig_a_160, limestone):
    """Starting at Ψ = 0.9 > Ψ_max and vibrating: consolidated after exactly exposure_time_s."""
    config = PlantConfig(
        rig_a_160,
        limestone,
        Drive(25.0, 1e-3),
        fill_mass_kg=500.0,
        initial_psi=0.9,
        consolidation=ConsolidationSettings("step", exposure_time_s=2.0, outlet_flow_factor=0.5),
    )
    env = simpy.Environment()
    plant = HopperPlant(env, config)
    plant.command(True)
    env.run(until=10.0)
    consolidated = [e.time_s for e in plant.events if e.kind == "consolidated"]
    assert consolidated == pytest.approx([2.0], rel=1e-12)


def test_exposure_is_not_counted_while_idle(rig_a_160, limestone):
    """Ψ above Ψ_max with the drive off (outlet bridged below b_min): no exposure, no consolidation."""
    config = PlantConfig(
        rig_a_160,
        limestone,
        Drive(25.0, 1e-3),
        fill_mass_kg=500.0,
        initial_psi=0.95,
        outlet_when_idle="bridges_below_b_min",
        consolidation=ConsolidationSettings("step", exposure_time_s=1.0),
    )
    env = simpy.Environment()
    plant = HopperPlant(env, config)
    env.run(until=50.0)
    plant.sample()
    assert plant.psi == pytest.approx(0.95, abs=1e-15)
    assert plant.time_above_psi_max_vibrating_s == 0.0
    assert not plant.consolidated
    assert math.isclose(plant.discharged_kg, 0.0, abs_tol=0.0)
