"""The plant's own faults (plant_model.faults): each reads or acts as its definition says.

Oracles: the same plant without the fault (same seed, same commands): its true mass, its
switches and its drive; the fault's definition applied to them by hand (an offset adds, a gain
multiplies, a drift grows linearly from its start, a flicker alternates on the clock); and the
mass balance, which a sensor fault must leave alone.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import simpy

from plant_model.errors import ModelError
from plant_model.faults import PlantFault, parse
from plant_model.plant import HopperPlant
from pulsectl.scenario.adapters import plant_config
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario

RIG = Path(__file__).resolve().parents[2] / "scenarios" / "rig_a_gap160_ramps3s.toml"


def config(faults=(), **overrides):
    base = load_scenario(RIG)
    data = apply_overrides(
        base.raw, {"sensors.level_switches": [0.4, 0.7], "sensors.level_probe": False, **overrides}
    )
    return dataclasses.replace(plant_config(parse_scenario(data, "test")), faults=tuple(faults))


def run_pair(fault: str, times: list[float], *, run_until: float | None = None, **overrides):
    """(healthy, faulty) observations at ``times``; the drive runs from 0 to ``run_until``."""
    out = []
    for faults in ((), (parse(fault),)):
        env = simpy.Environment()
        plant = HopperPlant(env, config(faults, **overrides), record=False)
        obs = []

        def process(plant=plant, obs=obs, env=env):
            plant.command(True)
            for t in times:
                if run_until is not None and env.now < run_until <= t:
                    yield env.timeout(run_until - env.now)
                    plant.command(False)
                yield env.timeout(t - env.now)
                obs.append((plant.observe(), plant.silo_kg + plant.hopper_kg + plant.discharged_kg))

        env.process(process())
        env.run(until=times[-1] + 1e-9)
        out.append(obs)
    return out


TIMES = [1.0, 5.0, 10.0, 20.0, 40.0, 60.0]


@pytest.mark.parametrize(
    "fault, expect",
    [
        ("load_cells:offset=-50@10", lambda m, t: m - 50.0 if t >= 10 else m),
        ("load_cells:gain=0.5@10", lambda m, t: 0.5 * m if t >= 10 else m),
        ("load_cells:drift=-0.333@10", lambda m, t: m - 0.333 * (t - 10.0) if t >= 10 else m),
        ("load_cells:offset=7@5-20", lambda m, t: m + 7.0 if 5 <= t < 20 else m),
    ],
)
def test_a_load_cell_fault_changes_the_reading_by_its_definition(fault, expect):
    healthy, faulty = run_pair(fault, TIMES)
    for (h, total_h), (f, total_f), t in zip(healthy, faulty, TIMES, strict=True):
        assert f.mass_kg == pytest.approx(expect(h.mass_kg, t), rel=1e-12, abs=1e-9)
        assert total_f == pytest.approx(total_h, rel=1e-12)  # the powder does not care


def test_stuck_load_cells_hold_their_first_reading_while_the_mass_falls():
    healthy, faulty = run_pair("load_cells:stuck@10", TIMES)
    held = [f.mass_kg for (f, _), t in zip(faulty, TIMES, strict=True) if t >= 10]
    true = [h.mass_kg for (h, _), t in zip(healthy, TIMES, strict=True) if t >= 10]
    assert len(set(held)) == 1 and held[0] == true[0] and true[-1] < true[0] - 1.0


@pytest.mark.parametrize("fault", ["load_cells:noise=5@10", "load_cells:spikes=50@0"])
def test_random_faults_are_seeded_and_leave_the_sensors_own_draws_alone(fault):
    overrides = {"sensors.mass_noise": "0.5 kg"}
    healthy, faulty = run_pair(fault, [float(t) for t in range(1, 200)], **overrides)
    again = run_pair(fault, [float(t) for t in range(1, 200)], **overrides)[1]
    assert [f.mass_kg for f, _ in faulty] == [f.mass_kg for f, _ in again]
    diffs = [f.mass_kg - h.mass_kg for (f, _), (h, _) in zip(faulty, healthy, strict=True)]
    if "spikes" in fault:
        hits = [d for d in diffs if d != 0.0]
        assert all(abs(abs(d) - 50.0) < 1e-6 for d in hits)  # exactly ±50 kg, the sensor's own noise kept
        assert 1 <= len(hits) <= 40  # one in 20 of 199: 10 expected (binomial, 5σ either way)
    else:
        assert all(d == 0.0 for d in diffs[:9])  # before the start, the healthy readings, draw for draw
        later = diffs[9:]
        sd = math.sqrt(sum(d * d for d in later) / len(later))
        assert 3.5 < sd < 6.5  # σ 5 kg from 190 draws: ±30 % is beyond 4σ of its sampling error


def test_switch_faults_read_as_defined_the_level_as_it_is():
    times = [0.5 + 0.25 * k for k in range(60)]
    for fault, expect in (
        ("level_switch:stuck_on@2", lambda s, t: (True, True) if t >= 2 else s),
        ("level_switch_2:stuck_off@0", lambda s, t: (s[0], False)),
        ("level_switch:flicker=1.5@3", lambda s, t: s if t < 3 else (((t - 3) // 1.5) % 2 == 0,) * 2),
    ):
        healthy, faulty = run_pair(fault, times)
        assert any(h.switches[0] for h, _ in healthy)  # the level does reach the first switch
        for (h, _), (f, _), t in zip(healthy, faulty, times, strict=True):
            assert f.switches == tuple(expect(h.switches, t)), (fault, t)


def drive_run(fault: str | None, command_times: list[tuple[float, bool]], until: float):
    env = simpy.Environment()
    plant = HopperPlant(env, config(() if fault is None else (parse(fault),)), record=False)
    samples = []

    def process():
        for t, run in command_times:
            yield env.timeout(t - env.now)
            plant.command(run)

    def sampler():
        while True:
            samples.append((env.now, plant.drive_status()[1]))
            yield env.timeout(0.5)

    env.process(process())
    env.process(sampler())
    env.run(until=until)
    return samples, plant


def test_a_drive_that_does_not_stop_keeps_its_speed_and_one_that_does_not_start_stays_at_rest():
    commands = [(0.0, True), (10.0, False), (20.0, True), (30.0, False)]
    f = 25.0  # rig A's drive, 3 s ramps
    samples, _ = drive_run("drive:no_stop@5", commands, 40.0)
    assert all(hz == f for t, hz in samples if t >= 5.0)
    samples, _ = drive_run("drive:no_start@15", commands, 40.0)
    assert all(hz == 0.0 for t, hz in samples if t >= 13.0)  # stopped at 10 s + 3 s, never again
    healthy, _ = drive_run(None, commands, 40.0)
    assert max(hz for t, hz in healthy if 20.0 <= t < 30.0) == f  # without it, the second run runs


def test_a_slow_ramp_takes_its_factor_times_the_set_ramp():
    samples, _ = drive_run("drive:slow_ramp=4", [(0.0, True)], 20.0)
    # f = 25 Hz·t/(4·3 s): 12 s to full speed instead of 3 s.
    for t, hz in samples:
        assert hz == pytest.approx(min(25.0 * t / 12.0, 25.0), abs=1e-9)


def test_each_fault_is_an_event_of_the_plant():
    env = simpy.Environment()
    plant = HopperPlant(env, config((parse("level_switch:flicker=2@4-10"),)))
    env.run(until=12.0)
    edges = [(e.time_s, e.detail["phase"]) for e in plant.events if e.kind == "plant_fault"]
    assert edges == [(4.0, "start"), (6.0, "turn"), (8.0, "turn"), (10.0, "end")]


@pytest.mark.parametrize(
    "text, rule",
    [
        ("load_cell:stuck", "the target must be one of"),
        ("load_cells:stuck_on", "load_cells faults are"),
        ("load_cells:gain", "gain needs a factor > 0"),
        ("load_cells:gain=0", "gain takes a factor > 0, got 0.0"),
        ("drive:slow_ramp=1", "slow_ramp takes a factor > 1"),
        ("drive:no_stop=1", "no_stop takes no value"),
        ("level_switch:flicker=x", "must be numbers"),
        ("level_switch:stuck_on@5-2", "end must be after its start"),
        ("drive", "a fault is TARGET:KIND"),
    ],
)
def test_a_bad_fault_is_one_line_naming_the_rule_and_the_text(text, rule):
    with pytest.raises(ModelError) as exc:
        parse(text)
    message = str(exc.value)
    assert rule in message and "\n" not in message and repr(text) in message


def test_a_fault_on_a_sensor_the_plant_lacks_is_refused():
    with pytest.raises(ModelError, match="level_switch_3: the plant has 2 level switch"):
        config((PlantFault("level_switch_3", "stuck_on"),))
    with pytest.raises(ModelError, match="weighs no hopper"):
        config((PlantFault("hopper_load_cells", "stuck"),))
