"""Issue 19.4: a sensor that lies or a drive that does not obey is detected, named, and bounded.

Each case of the issue, on rig A 160 mm with 3 s ramps and a plant's sensors (load cells 0.5 kg
noise, 0.1 kg resolution, one switch at Ψ = 0.4; ``scenarios/rig_a_gap160_ramps3s_uncertain.toml``),
the first truth ``simulate --truths`` draws from it, in simulated time, in process (the adaptive
controller on the sampled sensors), through the fault campaign's runner
(``benchmarks/bench_faults.py``). Before this, each ran with ``alarm = none``: the switch stuck
off kept Ψ at 1 for ~1,400 s, half-scale load cells overfilled, a −20 kg/min drift reached
Ψ 0.862, stuck load cells and a flickering switch left the drive idle for ever.

The bound on vibrating above psi_max (the issue's invariant), derived: Ψ is below psi_max when an
operation starts (the controller starts only below its switch, Ψ_s < psi_max), so it can be above
it only until the controller stops the drive plus the ramp-down. With the switch stuck off the
controller stops at the latest ``switch_deadline_s`` after the start (the fill of the switch's mass
at +2σ over the net inflow at α − 2σ, plus the ramp-up and the drive's slack: the model's
margin), seen at the next sensor sample (1 s load-cell period); the drive then takes its
ramp-down (3 s). In level mode the limit is ``max_operation_s`` (1.5 nominal fills from empty
to full, plus the ramp-up and the slack). A drive that does not stop cannot be stopped by its
controller: there the bound is on the detection (ramp-down + slack + one sample after the stop).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from pulsectl.analysis.truths import draw_truths, truth_overrides
from pulsectl.control.controller import DRIVE_SLACK_S
from pulsectl.scenario.load import apply_overrides, load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("_bench_faults", ROOT / "benchmarks" / "bench_faults.py")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return module


bench = _bench()
HORIZON_S = 900.0
RAMP_DOWN_S = 3.0
SAMPLE_S = 1.0


@pytest.fixture(scope="module")
def truth():
    nominal = load_scenario(bench.SCENARIO)
    return apply_overrides(nominal.raw, truth_overrides(draw_truths(nominal, 100), 0))


def run(truth, mode, fault, start_s):
    return bench.run_one(truth, mode, fault, start_s, HORIZON_S)


def test_healthy_runs_raise_no_alarm(truth):
    for mode in bench.MODES:
        r = run(truth, mode, None, 0.0)
        assert r["alarm"] == "none", (mode, r["reason"])


@pytest.mark.parametrize(
    "fault, start_s, alarm",
    [
        ("level_switch:stuck_off", 300.0, "level_switch_implausible"),
        ("level_switch:stuck_off", 0.0, "level_switch_implausible"),
        ("load_cells:gain=0.5", 300.0, "load_cells_implausible"),
        ("load_cells:drift=-0.333", 300.0, "load_cells_implausible"),
        ("load_cells:stuck", 0.0, "load_cells_implausible"),
        ("level_switch:flicker=1", 0.0, "level_switch_implausible"),
        ("level_switch:stuck_on", 300.0, "level_switch_implausible"),
    ],
)
def test_the_adaptive_controller_names_the_lying_sensor_and_keeps_psi_max(truth, fault, start_s, alarm):
    r = run(truth, "adaptive", fault, start_s)
    assert r["alarm"] == alarm, r["reason"]
    assert ("level switch" if alarm.startswith("level") else "load cells") in r["reason"]
    assert r["reason"].endswith("drive stopped")
    bound = r["fill_bound_s"] + SAMPLE_S + RAMP_DOWN_S
    assert r["above_s"] <= bound, (r["above_s"], bound)
    if fault.startswith("load_cells") or start_s > 0.0:
        # Mid-run (learnt estimates) or on the load cells: the volume never goes above psi_max.
        assert r["peak_psi"] <= r["psi_max"], r["peak_psi"]


def test_level_mode_stops_on_a_switch_that_is_never_covered_within_its_bound(truth):
    r = run(truth, "level", "level_switch:stuck_off", 200.0)
    assert r["alarm"] == "level_switch_implausible" and "not covered" in r["reason"]
    assert r["above_s"] <= r["fill_bound_s"] + RAMP_DOWN_S
    flicker = run(truth, "level", "level_switch:flicker=1", 200.0)
    assert flicker["alarm"] == "level_switch_implausible" and "flicker" in flicker["reason"]


@pytest.mark.parametrize("mode", bench.MODES)
@pytest.mark.parametrize("fault", ["drive:no_stop", "drive:no_start", "drive:slow_ramp=4"])
def test_every_mode_alarms_on_a_drive_that_does_not_obey(truth, mode, fault):
    r = run(truth, mode, fault, 200.0)
    assert r["alarm"] == "drive_not_obeying", r["reason"]
    assert r["reason"].startswith("drive not obeying")
    if fault != "drive:no_stop":  # a drive that keeps to rest or ramps slowly is no overfill
        assert r["peak_psi"] <= max(r["psi_max"], run(truth, mode, None, 200.0)["peak_psi"])


def test_a_drive_that_does_not_stop_is_seen_within_its_ramp_down_and_the_slack(truth):
    """The schedule's stops are on its grid: the first after the fault's start is when it shows."""
    r = run(truth, "schedule", "drive:no_stop", 200.0)
    assert r["detect_s"] is not None and r["detect_s"] > 0.0
    # detect_s - (time to the first stop after 200 s) <= ramp-down + slack; the stop is at most
    # one period after the start: t_op + t_idle of the nominal schedule.
    from pulsectl.scenario.adapters import design_scenario, schedule_times
    from pulsectl.scenario.load import parse_scenario

    scenario = parse_scenario(apply_overrides(truth, {"control.mode": "schedule"}), "t")
    t_op, t_idle = schedule_times(scenario, design_scenario(scenario))
    assert r["detect_s"] <= t_op + t_idle + RAMP_DOWN_S + DRIVE_SLACK_S + 1e-6


@pytest.mark.parametrize("profile", ["dbc", "cia402"])
def test_over_the_simulated_can_loops_the_same_fault_is_detected(tmp_path, capsys, profile):
    """The plant's faults are the plant's: the DBC loop and the CiA 402 loop see them too."""
    import json

    from pulsectl.cli import main
    from pulsectl.files import dumps_toml

    nominal = load_scenario(bench.SCENARIO)
    faults = {"control.mode": "adaptive", "faults.plant": ["level_switch:stuck_off@0"]}
    raw = apply_overrides(nominal.raw, faults)
    path = tmp_path / "adaptive.toml"
    path.write_text(dumps_toml(raw))
    argv = ["simulate", str(path), "--until", "300 s", "--bus", "virtual", "--profile", profile, "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["adaptive"]["alarm"] == "level_switch_implausible"
    assert summary["time_above_psi_max_vibrating_s"] < 100.0  # ~1,400 s before, on a longer run


def test_the_drive_watch_holds_each_command_to_its_ramp_and_slack_and_after():
    """Oracle: the ramps given (3 s each) and DRIVE_SLACK_S; the observation is made up by hand."""
    from types import SimpleNamespace

    from pulsectl.control.controller import PulseController

    def obs(hz):
        return SimpleNamespace(
            level_psi=None, switches=(), drive_state="running", drive_fault=0, frequency_hz=hz
        )

    c = PulseController("schedule", frequency_hz=25.0, t_op_s=20.0, t_idle_s=60.0, ramps_s=(3.0, 3.0))
    assert c.update(0.0, obs(0.0)).run
    assert c.next_deadline_s == pytest.approx(3.0 + DRIVE_SLACK_S)
    assert c.update(3.0 + DRIVE_SLACK_S - 0.01, obs(20.0)) is None and c.alarm == "none"  # still in time
    c.update(3.0 + DRIVE_SLACK_S, obs(25.0))
    assert c.alarm == "none" and c.next_deadline_s == 20.0  # shown: the next deadline is the phase end
    c.update(12.0, obs(0.0))  # stopped on its own while commanded to run
    assert c.alarm == "drive_not_obeying" and c.phase == "stopped" and not c.command.run
    d = PulseController("schedule", frequency_hz=25.0, t_op_s=20.0, t_idle_s=60.0, ramps_s=(3.0, 3.0))
    d.update(0.0, obs(0.0))
    d.update(20.0, obs(25.0))  # t_op elapsed: stop
    d.update(20.0 + 3.0 + DRIVE_SLACK_S - 0.01, obs(1.0))
    assert d.alarm == "none"
    d.update(20.0 + 3.0 + DRIVE_SLACK_S, obs(25.0))
    assert d.alarm == "drive_not_obeying" and "after a stop" in d.reason
