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
controller: there the bound is on the detection, the loop's guard's stop bound after the stop
(:attr:`pulsectl.control.guard.GuardSettings.stop_bound_s`: ramp-down, a status period, the margin).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from benchmark_modules import load_benchmark

from pulsectl.analysis.truths import draw_truths, truth_values
from pulsectl.control.guard import GuardSettings
from pulsectl.scenario.load import apply_overrides, load_scenario

ROOT = Path(__file__).resolve().parents[2]


bench = load_benchmark("bench_faults")
HORIZON_S = 900.0
RAMP_DOWN_S = 3.0
SAMPLE_S = 1.0


@pytest.fixture(scope="module")
def truth():
    nominal = load_scenario(bench.SCENARIO)
    return nominal.with_values(truth_values(draw_truths(nominal, 100), 0))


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
@pytest.mark.parametrize(
    "fault, alarm",
    [
        ("drive:no_stop", "drive_not_stopping"),
        ("drive:no_start", "drive_not_starting"),
        # 4 x the 3 s ramp-up: short of 90 % of the command at the start bound (3.35 s).
        ("drive:slow_ramp=4", "drive_not_starting"),
    ],
)
def test_every_mode_alarms_on_a_drive_that_does_not_obey(truth, mode, fault, alarm):
    r = run(truth, mode, fault, 200.0)
    assert r["alarm"] == alarm, r["reason"]
    assert r["reason"].startswith(alarm.replace("_", " "))
    if fault != "drive:no_stop":  # a drive that keeps to rest or ramps slowly is no overfill
        assert r["peak_psi"] <= max(r["psi_max"], run(truth, mode, None, 200.0)["peak_psi"])


def test_a_drive_that_does_not_stop_is_seen_within_its_ramp_down_and_the_slack(truth):
    """The schedule's stops are on its grid: the first after the fault's start is when it shows."""
    r = run(truth, "schedule", "drive:no_stop", 200.0)
    assert r["detect_s"] is not None and r["detect_s"] > 0.0
    # detect_s - (time to the first stop after 200 s) <= ramp-down + slack; the stop is at most
    # one period after the start: t_op + t_idle of the nominal schedule.
    from pulsectl.scenario.adapters import design_scenario, schedule_times

    scenario = truth.with_values({"control.mode": "schedule"})
    t_op, t_idle = schedule_times(scenario, design_scenario(scenario))
    stop_bound = GuardSettings(ramp_down_s=RAMP_DOWN_S).stop_bound_s  # in process: no status period
    assert r["detect_s"] <= t_op + t_idle + stop_bound + 1e-6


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


class _Link:
    """A link by hand: the drive's status always fresh, the observation set by the test."""

    silent_what = sensors_what = "status"

    def __init__(self):
        self.now, self.obs = 0.0, None

    def clock(self):
        return self.now

    def status_seen_s(self):
        return self.now

    def sensors_seen_s(self):
        return self.now

    def observation(self):
        return self.obs

    def fault_reason(self):
        return None


def _guarded(ramp_s=3.0):
    """A schedule (25 Hz, t_op 20 s, t_idle 60 s) under a guard with ``ramp_s`` ramps, stepped by hand."""
    from plant_model.plant import Observation
    from pulsectl.control.controller import PulseController
    from pulsectl.control.guard import Guard

    c = PulseController("schedule", frequency_hz=25.0, t_op_s=20.0, t_idle_s=60.0)
    settings = GuardSettings(ramp_up_s=ramp_s, ramp_down_s=ramp_s)
    guard, link = Guard(c, settings, start_s=0.0, reset_until_s=-math.inf), _Link()

    def at(t, hz, fault=0):
        link.now = t
        link.obs = Observation(
            time_s=t,
            mass_kg=0.0,
            level_psi=None,
            switches=(),
            drive_state="fault" if fault else "running",
            frequency_hz=hz,
            drive_fault=fault,
        )
        command = guard.decide(t, link)
        if command is not None:
            guard.sent(t, command.run)
        return command

    return guard, settings, at


def test_the_guard_judges_every_status_after_the_bound_not_only_the_first():
    """Oracle: the bounds of GuardSettings (ramps 3 s); the drive's frequency is made up by hand."""
    guard, s, at = _guarded()
    assert at(0.0, 0.0).run
    assert guard.next_check_s(0.0) == pytest.approx(s.start_bound_s)
    at(s.start_bound_s - 0.01, 20.0)  # still in time, below 90 % of 25 Hz
    assert guard.alarm == "none"
    at(s.start_bound_s, 25.0)
    assert guard.alarm == "none" and guard.next_check_s(25.0) is None  # at speed: nothing due
    at(12.0, 0.0)  # stopped on its own while told to run, long after the first check
    assert guard.alarm == "drive_not_starting" and guard.stop_reason == "drive_disobeys"
    assert guard.controller.phase == "stopped" and not guard.controller.command.run

    guard, s, at = _guarded()
    at(0.0, 0.0)
    at(s.start_bound_s, 25.0)
    assert at(20.0, 25.0).run is False  # t_op elapsed: stop
    at(20.0 + s.stop_bound_s - 0.01, 1.0)  # still ramping down, in time
    assert guard.alarm == "none"
    at(20.0 + s.stop_bound_s, 0.0)
    at(50.0, 25.0)  # idle, and the drive starts on its own
    assert guard.alarm == "drive_not_stopping" and "drive not stopping" in guard.reason


def test_a_drive_ramping_slower_than_set_is_short_of_speed_at_the_bound():
    guard, s, at = _guarded()
    at(0.0, 0.0)
    at(s.start_bound_s, 0.8 * 25.0)  # moving, but at 80 % of the command
    assert guard.alarm == "drive_not_starting" and "20.00 Hz of 25 Hz" in guard.reason


def test_once_stopped_for_a_drive_fault_that_reason_stands_and_a_drive_running_on_still_alarms():
    guard, s, at = _guarded()
    at(0.0, 0.0)
    at(s.start_bound_s, 25.0)
    at(5.0, 25.0, fault=1)  # the drive reports a fault: stopped for good
    assert guard.stop_reason == "drive_fault" and "drive fault 1" in guard.reason
    at(5.0 + s.stop_bound_s + 0.01, 25.0, fault=1)  # and it runs on past its ramp-down
    assert guard.alarm == "drive_not_stopping"
    assert guard.stop_reason == "drive_fault" and "drive fault 1" in guard.reason
    assert not guard.controller.command.run
