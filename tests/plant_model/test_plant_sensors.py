"""Sensors of the discrete-event plant: load cells, level Ψ, point level switches (plant_model.settings)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from plant_model.plant import PlantConfig
from plant_model.settings import SensorSettings
from plant_model.vibration import Drive

SWITCHES = (0.2, 0.5, 0.8)


@pytest.fixture(scope="module")
def config(rig_a_160, limestone):
    return PlantConfig(
        rig_a_160,
        limestone,
        Drive(25.0, 1e-3, 3.0, 3.0),
        fill_mass_kg=300.0,
        sensors=SensorSettings(level_switches=SWITCHES),
    )


def observed(run):
    obs = [o for _, o in run.observations]
    return (
        np.array([o.mass_kg for o in obs]),
        np.array([o.level_psi for o in obs]),
        np.array([o.switches for o in obs]),
    )


def test_sensors_default_exact(plant_runner, config, rig_a_160_design):
    """No noise, no quantisation (the defaults): load cells = silo + hopper, level = Ψ, exactly."""
    d = rig_a_160_design
    run = plant_runner(config, timer=(21.0, d.t_idle_s), until_s=300.0, observe=True)
    mass, level, _ = observed(run)
    assert len(mass) == 300
    assert_array_equal(mass, run.silo + run.hopper)
    assert_array_equal(level, run.psi)
    assert level.max() > 0.8 and level.min() < 0.2  # the run sweeps all switches


def test_level_switches_report_psi_at_or_above_their_level(plant_runner, config, rig_a_160_design):
    """Each point switch reads True exactly where Ψ >= its level (Ψ is exact here)."""
    d = rig_a_160_design
    run = plant_runner(config, timer=(21.0, d.t_idle_s), until_s=300.0, observe=True)
    _, _, switches = observed(run)
    expected = run.psi[:, None] >= np.array(SWITCHES)[None, :]
    assert_array_equal(switches, expected)
    assert switches.any(axis=0).all() and (~switches).any(axis=0).all()


def test_level_switch_at_the_crossing_instant(plant_runner, config):
    """At the level event itself Ψ equals the level and the switch reads True (Ψ >= level)."""
    run = plant_runner(config, commands=[(0.0, True, None)], until_s=30.0, sample_every_s=0)
    plant = run.plant
    crossings = [e for e in plant.events if e.kind == "level" and e.detail["rising"]]
    assert [e.detail["psi"] for e in crossings] == list(SWITCHES)
    # The observation at the event instant, replayed on a fresh run stopped there.
    for i, event in enumerate(crossings):
        probe = plant_runner(config, commands=[(0.0, True, None)], until_s=event.time_s, sample_every_s=0)
        obs = probe.plant.observe()
        assert obs.level_psi == pytest.approx(SWITCHES[i], abs=1e-12)
        assert obs.switches[i]


def test_seeded_noise_is_reproducible(plant_runner, config, rig_a_160_design):
    """With noise and quantisation on, two runs with one seed observe identically; another seed differs."""
    d = rig_a_160_design
    noisy = replace(
        config,
        sensors=SensorSettings(
            level_switches=SWITCHES,
            mass_noise_kg=0.5,
            level_noise=0.01,
            mass_resolution_kg=0.1,
            level_resolution=0.005,
            seed=42,
        ),
    )
    runs = [plant_runner(noisy, timer=(21.0, d.t_idle_s), until_s=200.0, observe=True) for _ in range(2)]
    a, b = (observed(run) for run in runs)
    for x, y in zip(a, b, strict=True):
        assert_array_equal(x, y)
    mass, level, _ = a
    assert np.any(mass != runs[0].silo + runs[0].hopper)  # the noise is there
    assert_allclose(mass / 0.1, np.round(mass / 0.1), rtol=0, atol=1e-9)  # quantised to 0.1 kg
    assert np.all((level >= 0.0) & (level <= 1.0))
    other = replace(noisy, sensors=replace(noisy.sensors, seed=43))
    c = observed(plant_runner(other, timer=(21.0, d.t_idle_s), until_s=200.0, observe=True))
    assert not np.array_equal(a[0], c[0])
