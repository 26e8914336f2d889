"""The adaptive pulse controller: goals on drawn truths, what it may read, detections, CAN = in-process.

The truths and the runner are the benchmark's (``benchmarks/bench_adaptive.py``): the controller
is built from the nominal rig A 160 mm, 3 s ramps, with the issue's sensors (load cells 0.5 kg
noise, 0.1 kg resolution, one switch at Ψ = 0.4); the plant from a truth that differs from it.
"""

from __future__ import annotations

import inspect
import json
import math
from pathlib import Path

import numpy as np
import pytest
import simpy
from benchmark_modules import load_benchmark

from plant_model.plant import HopperPlant
from pulsectl.canbus.codec import MessageCodec
from pulsectl.canbus.loop import CanLoop
from pulsectl.canbus.nodes import PlantNode
from pulsectl.canbus.simbus import simulated_bus_pair
from pulsectl.control.adaptive import ALARMS, AdaptiveController, AdaptiveSettings, NominalModel, _hinge
from pulsectl.control.link import SENSOR_OFFSET_S, SENSOR_PERIOD_S, InProcessLink, control_loop
from pulsectl.errors import ControllerError, ScenarioError
from pulsectl.files import dumps_toml
from pulsectl.scenario.adapters import plant_config
from pulsectl.scenario.load import apply_overrides, parse_scenario
from pulsectl.simulation.run import Simulation

ROOT = Path(__file__).resolve().parents[2]


bench = load_benchmark("bench_adaptive")
HORIZON_S = 1500.0


@pytest.fixture(scope="module")
def nominal():
    return bench.nominal_scenario()


def truth_of(nominal, overrides):
    return parse_scenario(apply_overrides(nominal.raw, overrides), source="truth")


def adaptive(nominal, **overrides):
    scenario = parse_scenario(apply_overrides(nominal.raw, {"control.mode": "adaptive", **overrides}))
    return bench.make_controller(scenario, bench.design_scenario(scenario))


# -- the goals on a subset of the benchmark's truths -------------------------------------------------


@pytest.fixture(scope="module")
def healthy_runs(nominal):
    """The first 5 of the benchmark's 100 truths, each under a fresh adaptive controller."""
    runs = []
    for overrides in bench.draw_truths(5):
        controller = adaptive(nominal)
        runs.append((controller, bench.run_truth(controller, truth_of(nominal, overrides), HORIZON_S)))
    return runs


def test_on_drawn_truths_it_keeps_psi_max_and_the_throughput_of_the_true_outlet(healthy_runs):
    for _controller, run in healthy_runs:
        psi_ok, throughput_ok = bench.judge(run, 0.8)
        assert psi_ok, (run["steady_max_psi"], run["peaks"])
        # The outlet runs without a pause from the third cycle on: the throughput is ṁ_II itself.
        assert throughput_ok, (run["steady_throughput_kg_s"], run["outlet_flow_kg_s"])
        assert run["cycles"] >= 8  # it pulses: neither stuck running nor stuck idle


def test_it_learns_the_true_outlet_flow_and_volume_not_the_nominal(healthy_runs, nominal):
    nominal_volume = nominal.hopper.hopper_volume_m3
    learnt = []
    for (controller, run), overrides in zip(healthy_runs, bench.draw_truths(5), strict=True):
        truth = truth_of(nominal, overrides)
        true_capacity = truth.powder.bulk_density_kg_m3 * truth.hopper.hopper_volume_m3
        assert controller.outlet_flow_kg_s == pytest.approx(run["outlet_flow_kg_s"], rel=0.05)
        estimate = controller.status()["volume_capacity_kg"]
        assert estimate == pytest.approx(true_capacity, rel=0.05)
        learnt.append(abs(truth.hopper.hopper_volume_m3 / nominal_volume - 1.0))
    assert max(learnt) > 0.1  # the truths differ from the nominal by more than the tolerance


def test_the_margin_shrinks_as_the_estimates_settle(healthy_runs):
    for controller, _run in healthy_runs:
        margins = [c["margin_psi"] for c in controller.history if "margin_psi" in c]
        first, steady = margins[0], margins[-1]
        assert first > steady >= controller.settings.margin - 1e-12
        assert controller.history[0]["learning"] and not controller.history[-1]["learning"]


def test_no_detection_on_healthy_truths(healthy_runs):
    assert [run["alarm"] for _, run in healthy_runs] == ["none"] * len(healthy_runs)


# -- what it reads ---------------------------------------------------------------------------------------


class NoLevelProbe:
    """An observation whose continuous level cannot be read: a plant without a level probe."""

    def __init__(self, observation):
        self._observation = observation

    def __getattr__(self, name):
        if name == "level_psi":
            raise AssertionError("the adaptive controller read level_psi")
        return getattr(self._observation, name)


class Sensors(InProcessLink):
    """The in-process link, with the observation passed through ``wrap(now, observation)``."""

    def __init__(self, plant, wrap):
        super().__init__(plant)
        self.wrap = wrap

    def observe(self):
        return self.wrap(self.plant.env.now, self.plant.observe())


def run_with(controller, truth, wrap, until_s):
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(truth), record=False)
    env.process(control_loop(env, controller, Sensors(plant, wrap), plant))
    env.run(until=until_s)
    return plant


def test_it_never_reads_the_level(nominal):
    controller = adaptive(nominal)
    plant = run_with(controller, nominal, lambda now, obs: NoLevelProbe(obs), 600.0)
    assert controller.cycles >= 4 and plant.max_psi <= 0.8


# -- detections, each caused on purpose ----------------------------------------------------------------------


def test_an_outlet_that_bridges_when_idle_is_detected_and_the_drive_stops(nominal):
    controller = adaptive(nominal)
    truth = truth_of(nominal, {"hopper.outlet_when_idle": "bridges_below_b_min"})
    run = bench.run_truth(controller, truth, 300.0)
    assert run["alarm"] == "outlet_bridged"
    assert controller.phase == "stopped" and not controller.command.run


def test_a_gap_that_does_not_open_is_detected_and_the_drive_stops(nominal):
    controller = adaptive(nominal)
    truth = truth_of(nominal, {"hopper.gap_width": "40 mm"})  # b_min 45 mm vibrated: it bridges
    run = bench.run_truth(controller, truth, 300.0)
    assert run["alarm"] == "gap_not_opening"
    assert controller.phase == "stopped" and not controller.command.run
    assert run["peaks"] and max(run["peaks"]) == 0.0  # nothing ever entered the volume


def test_consolidation_is_reported_as_falling_discharge_and_the_pulsing_goes_on(nominal):
    # One learning cycle, which peaks near 0.55; the truth's plant consolidates after 1 s of vibration
    # above Ψ 0.65, which the later cycles (aimed at 0.70-0.75) pass: the outlet then passes half of
    # ṁ_II until the volume empties, which it no longer does after learning.
    controller = adaptive(nominal, **{"control.learning_cycles": 1})
    truth = truth_of(
        nominal,
        {"consolidation.model": "step", "consolidation.exposure_time": "1 s", "control.psi_max": 0.65},
    )
    run = bench.run_truth(controller, truth, HORIZON_S)
    assert run["alarm"] == "discharge_falling"
    assert controller.phase != "stopped"
    assert controller.outlet_flow_kg_s == pytest.approx(0.5 * run["outlet_flow_kg_s"], rel=0.1)


def test_without_load_cell_readings_it_stops_and_resumes_when_they_return(nominal):
    controller = adaptive(nominal)
    blind = (300.0, 340.0)
    seen = []

    def wrap(now, obs):
        if blind[0] <= now < blind[1]:
            obs = type(obs)(**{**obs.__dict__, "mass_kg": math.nan})
        seen.append((now, controller.alarm, controller.command.run))
        return obs

    plant = run_with(controller, nominal, wrap, 700.0)
    during = [(alarm, run) for t, alarm, run in seen if blind[0] + 1.0 <= t < blind[1]]
    assert during and all(alarm == "sensors_stale" and not run for alarm, run in during)
    assert controller.alarm == "none" and controller.cycles > 5
    assert plant.max_psi <= 0.8


def test_stale_sensors_over_can_hold_the_drive_and_say_so_on_controller_status(nominal):
    scenario = parse_scenario(
        apply_overrides(
            nominal.raw, {"control.mode": "adaptive", "can.faults": ["HopperSensors:drop@120-130"]}
        )
    )
    codec = MessageCodec()
    alarms, runs = [], []

    def on_frame(msg):
        decoded = codec.decode_unchecked(msg.arbitration_id, bytes(msg.data))
        if decoded is not None and decoded.name == "ControllerStatus":
            alarms.append((msg.timestamp, int(decoded.signals["CS_Alarm"])))
        elif decoded is not None and decoded.name == "DriveCommand":
            runs.append((msg.timestamp, int(decoded.signals["DC_RunRequest"])))

    with simulated_bus_pair() as pair:
        loop = CanLoop(pair, on_frame=on_frame)
        Simulation(scenario, until_s=200.0, loop=loop).run()
    stale = codec.value_of("ControllerStatus", "CS_Alarm", "sensors_stale")
    held = [t for t, a in alarms if a == stale]
    assert held and 120.0 < min(held) < 121.0 and max(held) < 131.0
    assert loop.controller_node.stale_log and loop.controller_node.alarm == "none"
    blind = [run for t, run in runs if 120.5 <= t <= 130.0]
    assert blind and not any(blind), "the drive must be held stopped while blind"
    assert any(run for t, run in runs if t > 131.0), "and run again on fresh data"


# -- CAN loop = in-process ------------------------------------------------------------------------------


def _latency(loop, codec):
    """The bus's latency of a decision, from the nodes and the DBC, and the first start's extra delay.

    In process the controller gets the sensors sampled where the plant node sends HopperSensors
    (the same grid), so over CAN a switch edge is read on the same or the next sample (one
    HopperSensors cycle), a frame waits for the controller's next command tick (one DriveCommand
    cycle), and a command for the plant node's next receive tick (its poll, from its offset);
    the first run request waits for the controller node's start sequence.
    """
    plant, controller = loop.plant_node, loop.controller_node
    latency = (
        codec.cycle_time_s("HopperSensors")
        + codec.cycle_time_s("DriveCommand")
        + plant.poll_s
        + SENSOR_OFFSET_S
    )
    return latency, controller.first_run_s - controller.start_s


def test_the_in_process_sensor_grid_is_the_plant_nodes():
    codec = MessageCodec()
    assert SENSOR_PERIOD_S == codec.cycle_time_s("HopperSensors")
    assert inspect.signature(PlantNode).parameters["offset_s"].default == SENSOR_OFFSET_S


def test_in_process_it_sees_the_switch_on_the_sensor_grid_not_at_the_crossing(nominal):
    scenario = parse_scenario(apply_overrides(nominal.raw, {"control.mode": "adaptive"}))
    run = Simulation(scenario, until_s=200.0)
    result = run.run()
    rises = [c["t_rise_s"] for c in run.controller.history if "t_rise_s" in c]
    switch = scenario.sensors.level_switches[0]
    crossings = [
        e["t_s"]
        for e in result.events
        if e["event"] == "level" and e["rising"] and abs(e["psi"] - switch) < 1e-9
    ]
    assert rises and crossings
    for t in rises:
        k = (t - SENSOR_OFFSET_S) / SENSOR_PERIOD_S
        assert k == pytest.approx(round(k), abs=1e-6)  # a sample time
        first = min(c for c in crossings if c > t - SENSOR_PERIOD_S - 1e-9)
        assert 0.0 <= t - first < SENSOR_PERIOD_S + 1e-9  # the first sample after the crossing


def test_over_the_can_loop_it_decides_as_in_process_within_the_bus_latency(nominal):
    """Each cycle's t_op and t_idle agree within the bus latency, the learned flows and volume within 1 %.

    The first t_op also within the start sequence, as the drive starts after it over CAN;
    t_idle also within what the difference of the two runs' measured ṁ_II makes of it (the idle
    is planned as mass / ṁ_II, and the load cells' resolution measures ṁ_II slightly differently
    on trajectories shifted by the latency).
    """
    # Without noise (resolution only), so that both see the same load cells.
    scenario = parse_scenario(
        apply_overrides(nominal.raw, {"control.mode": "adaptive", "sensors.mass_noise": "0 kg"})
    )
    direct = Simulation(scenario, until_s=500.0)
    direct.run()
    with simulated_bus_pair() as pair:
        loop = CanLoop(pair)
        over_can = Simulation(scenario, until_s=500.0, loop=loop)
        over_can.run()
    latency, start_sequence = _latency(loop, MessageCodec())
    a, b = direct.controller.history, over_can.controller.history
    assert len(a) >= 6 and abs(len(a) - len(b)) <= 1
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        assert abs(x["t_op_s"] - y["t_op_s"]) <= latency + (start_sequence if i == 0 else 0.0), (i, x, y)
        q2 = 0.5 * (x["outlet_flow_kg_s"] + y["outlet_flow_kg_s"])
        measured = x["t_idle_s"] * abs(x["outlet_flow_kg_s"] - y["outlet_flow_kg_s"]) / q2
        assert abs(x["t_idle_s"] - y["t_idle_s"]) <= latency + measured, (i, x, y)
    # The first edges: the drive starts after the start sequence, then the switch is read on the grid.
    assert abs(a[0]["t_rise_s"] - b[0]["t_rise_s"]) <= start_sequence + latency
    assert abs(a[0]["t_stop_s"] - b[0]["t_stop_s"]) <= start_sequence + latency
    for key in ("outlet_flow_kg_s", "gap_flow_factor", "switch_mass_kg"):
        assert b[-1][key] == pytest.approx(a[-1][key], rel=0.01), key
    assert over_can.controller.alarm == direct.controller.alarm == "none"


# -- parts and settings ---------------------------------------------------------------------------------


def test_the_hinge_finds_where_a_draining_volume_emptied():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0)
    m = 500.0 - 0.45 * np.minimum(t, 33.7) + rng.normal(0.0, 0.5, t.size)
    q2, t_empty = _hinge(t, m)
    assert q2 == pytest.approx(0.45, rel=0.05) and t_empty == pytest.approx(33.7, abs=1.5)
    assert _hinge(t, np.full_like(t, 500.0))[0] is None  # flat: no drain to find


def test_it_refuses_to_run_without_a_switch_below_psi_max(nominal):
    with pytest.raises(ScenarioError, match=r"\[control\] mode = \"adaptive\".*level_switches = \[\]"):
        adaptive(nominal, **{"sensors.level_switches": []})
    with pytest.raises(ControllerError, match="learning_cycles"):
        AdaptiveSettings(learning_cycles=0)
    model = NominalModel(25.0, 3.0, 3.0, 33.3, 0.446, np.array([0.0, 25.0]), np.array([0.0, 1.8]), (0.9,))
    with pytest.raises(ControllerError, match="level switch below"):
        AdaptiveController(model)


def test_the_scenario_keys_reach_the_controller(nominal):
    c = adaptive(
        nominal, **{"control.margin": 0.08, "control.learning_cycles": 3, "control.flat_window": "30 s"}
    )
    assert (c.settings.margin, c.settings.learning_cycles, c.settings.flat_window_s) == (0.08, 3, 30.0)
    with pytest.raises(ScenarioError, match=r"\[control\] flat_window"):
        adaptive(nominal, **{"control.flat_window": "0.5 s"})


def test_every_alarm_is_on_the_dbc():
    codec = MessageCodec()
    codes = [codec.value_of("ControllerStatus", "CS_Alarm", a) for a in ALARMS]
    assert codes[0] == 0 and len(set(codes)) == len(ALARMS)  # "none" is 0, each alarm its own value
    assert codec.value_of("ControllerStatus", "CS_Mode", "adaptive") == 3


def test_simulate_reports_what_it_learnt_in_strict_json_and_in_the_table(nominal, tmp_path, capsys):
    from pulsectl.cli import main
    from pulsectl.files import dumps_json

    scenario = parse_scenario(
        apply_overrides(
            nominal.raw, {"control.mode": "adaptive", "truth.hopper.volume_below_gap": "0.035 m^3"}
        )
    )
    summary = Simulation(scenario, until_s=600.0).run().summary
    a = summary["adaptive"]
    assert a["alarm"] == "none" and len(a["cycles"]) >= 4
    # The controller had the nominal volume (33.3 kg) and learnt the truth's (0.035 m³ x 751 kg/m³).
    assert a["volume_capacity_kg"] == pytest.approx(0.035 * 751.0, rel=0.05)
    json.loads(dumps_json(summary))  # strict JSON: no NaN or Infinity in what it learnt
    path = tmp_path / "adaptive.toml"
    path.write_text(dumps_toml(scenario.raw), encoding="utf-8")
    assert main(["simulate", str(path), "--until", "600 s", "--no-progress"]) in (0, None)
    out = capsys.readouterr().out
    assert "cycles           " in out and "(adaptive)" in out
    assert "alarm            none" in out and "learnt ṁ_II" in out
