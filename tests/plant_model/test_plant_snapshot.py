"""HopperPlant.snapshot/restore: a plant rebuilt from its config and a snapshot runs on as the original.

The oracle is the original plant itself: both plan from one state at the snapshot's instant (a
snapshot re-plans the original as a command does), so from there on they must agree bit for bit.
"""

from __future__ import annotations

import json

import pytest
import simpy

from plant_model.errors import ModelError
from plant_model.plant import _REBUILT, _SNAPSHOT_FIELDS, HopperPlant, PlantConfig
from plant_model.settings import SensorSettings
from plant_model.vibration import Drive

#: A schedule that crosses the interesting events: a ramped start, openings, a stop, a restart.
COMMANDS = ((0.0, True), (17.3, False), (61.0, True), (79.9, False), (140.0, True))


@pytest.fixture(scope="module")
def config(rig_a_160, limestone):
    sensors = SensorSettings(mass_noise_kg=0.05, level_switches=(0.2, 0.7), seed=3)
    drive = Drive(25.0, 1e-3, ramp_up_s=3.0, ramp_down_s=3.0)
    return PlantConfig(rig_a_160, limestone, drive, fill_mass_kg=60.0, sensors=sensors)


def _drive(env, plant, commands):
    def process():
        for t, run in commands:
            yield env.timeout(max(t - env.now, 0.0))
            plant.command(run)

    env.process(process())


def _state(plant):
    obs = plant.observe()
    return (plant.t_s, plant.silo_kg, plant.hopper_kg, plant.discharged_kg, plant.frequency_hz, obs)


@pytest.mark.parametrize("t_snap", [9.0, 17.3, 62.5, 200.0])
def test_restored_plant_runs_on_as_the_original(config, t_snap):
    """Snapshot at t_snap (mid-ramp, at a command instant, after the silo empties), JSON round trip,
    restore into a new plant at t_snap: the same state and sensor readings at every later instant."""
    env = simpy.Environment()
    plant = HopperPlant(env, config, record=False)
    _drive(env, plant, COMMANDS)
    env.run(until=t_snap)
    state = json.loads(json.dumps(plant.snapshot()))

    env2 = simpy.Environment(initial_time=t_snap)
    twin = HopperPlant(env2, config, record=False)
    twin.restore(state)
    # env.run(until=t_snap) stops before the commands at t_snap: the twin takes those too.
    _drive(env2, twin, [(t, run) for t, run in COMMANDS if t >= t_snap])
    for t in (t_snap + 0.5, t_snap + 4.0, t_snap + 30.0, t_snap + 120.0, 400.0):
        env.run(until=t)
        env2.run(until=t)
        assert _state(twin) == _state(plant)
    assert twin.run_peaks_psi() == plant.run_peaks_psi()
    assert twin.done.triggered == plant.done.triggered


def test_snapshot_keeps_every_attribute_that_changes(config):
    """Every attribute a plant has after a run is either in the snapshot or rebuilt from its config.

    Fails when a new attribute of the plant is neither: classify it in plant.py, or a restored
    plant silently loses it.
    """
    env = simpy.Environment()
    plant = HopperPlant(env, config, record=False)
    _drive(env, plant, COMMANDS)
    env.run(until=100.0)
    unclassified = set(vars(plant)) - set(_SNAPSHOT_FIELDS) - set(_REBUILT)
    assert not unclassified


def test_restore_refuses_a_plant_that_has_run_or_another_time(config):
    env = simpy.Environment()
    plant = HopperPlant(env, config, record=False)
    plant.command(True)
    env.run(until=5.0)
    state = plant.snapshot()
    with pytest.raises(ModelError, match="restored at t = 0"):
        HopperPlant(simpy.Environment(), config).restore(state)
    with pytest.raises(ModelError, match="new plant"):
        plant.restore(state)


def test_run_peaks_at_an_event_instant_leave_the_event_to_the_plant(config):
    """run_peaks_psi() read at the very instant of a planned event (the ramp's end, 3 s after the
    start) must not take it: the plant's process takes it, once (taken twice, it is logged twice)."""
    env = simpy.Environment()
    plant = HopperPlant(env, config)
    plant.command(True)
    env.run(until=3.0)  # stops before the plant's own events at 3.0
    assert plant.run_peaks_psi()
    env.run(until=5.0)
    assert [e.kind for e in plant.events].count("drive_running") == 1


def test_a_plant_with_faults_restored_mid_fault_runs_on_as_the_original(config):
    """The faults' own state (the next edge, a stuck reading held, the noise stream) is in the snapshot."""
    import dataclasses

    from plant_model.faults import parse

    texts = (
        "load_cells:noise=0.5@5",
        "load_cells:stuck@40-90",
        "level_switch_1:flicker=2@10",
        "drive:slow_ramp=2",
    )
    faulty = dataclasses.replace(config, faults=tuple(parse(t) for t in texts))
    env = simpy.Environment()
    plant = HopperPlant(env, faulty, record=False)
    _drive(env, plant, COMMANDS)
    t_snap = 62.5  # inside the stuck stretch, mid-ramp of the restart, the switch flickering
    env.run(until=t_snap)
    plant.observe()  # the stuck reading is held from its first observation
    state = json.loads(json.dumps(plant.snapshot()))
    env2 = simpy.Environment(initial_time=t_snap)
    twin = HopperPlant(env2, faulty, record=False)
    twin.restore(state)
    _drive(env2, twin, [(t, run) for t, run in COMMANDS if t >= t_snap])
    for t in (t_snap + 0.5, t_snap + 4.0, t_snap + 30.0, t_snap + 120.0):
        env.run(until=t)
        env2.run(until=t)
        assert _state(twin) == _state(plant)
