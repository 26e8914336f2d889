"""PlantStepper, the FMU's engine, without an FMI library: steps of any size, exact events, inputs, state.

Oracles: the closed form of rig A at 25 Hz with 0 s ramps (constant ṁ_I > ṁ_II: Ψ rises linearly to
1 at t_full = capacity/(ṁ_I − ṁ_II), then the gap is throttled to ṁ_II), and the invariance of
the state under how a span is cut into steps (the plant's events lie where they lie, whatever the
communication points).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from pulsectl.fmu.interface import DRIVE_STATE_CODES
from pulsectl.fmu.stepper import DriveInputs, FmuError, PlantStepper, scenario_with
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RUN = DriveInputs(run=True, frequency_hz=25.0)
STOP = DriveInputs(run=False, frequency_hz=25.0)
STATE = ("psi", "silo_mass", "hopper_mass", "discharged_mass", "drive.frequency", "gap_flow", "outlet_flow")


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml")


@pytest.fixture(scope="module")
def rig_a_ramps():
    return load_scenario(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml")


def _run(scenario, cuts, schedule):
    """Step through ``cuts`` (communication points), the inputs of ``schedule(t)`` at each step's start."""
    stepper = PlantStepper(scenario)
    for t0, t1 in itertools.pairwise(cuts):
        stepper.step(t0, t1 - t0, schedule(t0))
    return stepper


def test_a_step_of_any_size_lands_on_the_same_state(rig_a_ramps):
    """0-100 s with a stop at 12 s and a start at 40 s (3 s ramps, openings and balances inside the steps):
    one step per phase, 0.1 s steps, and ragged steps agree to round-off (1e-12 of each scale: a few ulps
    per cut, a thousand cuts)."""

    def schedule(t):
        return RUN if t < 12.0 or t >= 40.0 else STOP

    coarse = _run(rig_a_ramps, [0.0, 12.0, 40.0, 100.0], schedule)
    fine = _run(rig_a_ramps, [*np.round(np.arange(0.0, 100.0, 0.1), 10), 100.0], schedule)
    ragged = _run(rig_a_ramps, [0.0, 0.37, 5.0, 11.99, 12.0, 13.5, 40.0, 41.0, 42.7, 77.7, 100.0], schedule)
    mass = rig_a_ramps.initial_mass_kg
    scale = {"psi": 1.0, "drive.frequency": 25.0, "gap_flow": 2.0, "outlet_flow": 2.0}
    for name in STATE:
        tol = 1e-12 * scale.get(name, mass)
        assert fine.values[name] == pytest.approx(coarse.values[name], abs=tol), name
        assert ragged.values[name] == pytest.approx(coarse.values[name], abs=tol), name
    assert coarse.values["drive.state"] == DRIVE_STATE_CODES["running"]


def test_events_inside_a_step_are_exact(rig_a):
    """One 200 s step with the drive on: Ψ reaches 1 inside it at t_full, the gap is throttled from
    then on, so discharged = ṁ_II·t and the silo lost ṁ_I·t_full + ṁ_II·(t − t_full)."""
    stepper = PlantStepper(rig_a)
    stepper.step(0.0, 200.0, RUN)
    q_in, q_out = stepper.plant.flows.flows_at(25.0)
    capacity = stepper.plant.capacity_kg
    t_full = capacity / (q_in - q_out)
    assert 0.0 < t_full < 200.0
    v = stepper.values
    m0 = rig_a.initial_mass_kg
    assert v["psi"] == pytest.approx(1.0, abs=1e-12)  # PSI_TOL: the plant's "at the level"
    assert v["discharged_mass"] == pytest.approx(q_out * 200.0, rel=1e-12)
    assert v["silo_mass"] == pytest.approx(m0 - q_in * t_full - q_out * (200.0 - t_full), rel=1e-12)
    assert (v["gap_flow"], v["outlet_flow"]) == pytest.approx((q_out, q_out), rel=1e-12)  # throttled
    total = v["silo_mass"] + v["hopper_mass"] + v["discharged_mass"]
    assert total == pytest.approx(m0, rel=1e-13)


def test_an_input_takes_effect_at_the_steps_start(rig_a):
    """A stop set before the step from 10 s: the drive is off from 10 s on (0 s ramps), so Ψ at 20 s
    is Ψ(10) − ṁ_II·10/capacity (the outlet keeps flowing when idle), not Ψ(10) rising further."""
    stepper = PlantStepper(rig_a)
    stepper.step(0.0, 10.0, RUN)
    psi_10 = stepper.values["psi"]
    stepper.step(10.0, 10.0, STOP)
    q_out = stepper.plant.flows.flows_at(0.0)[1]
    assert stepper.values["psi"] == pytest.approx(
        psi_10 - q_out * 10.0 / stepper.plant.capacity_kg, rel=1e-12
    )
    assert stepper.values["drive.state"] == DRIVE_STATE_CODES["off"]


def test_a_fault_holds_the_drive_until_a_reset_and_a_new_run_request(rig_a_ramps):
    """A latched fault stops the drive whatever drive.run says; a rising fault_reset clears it, and the
    drive starts again only on a rising edge of drive.run after it (the DBC's rule: never on a run
    request held through the reset)."""
    stepper = PlantStepper(rig_a_ramps)
    stepper.step(0.0, 5.0, RUN)
    stepper.plant.trip(1)
    stepper.step(5.0, 5.0, RUN)
    v = stepper.values
    assert (v["drive.state"], v["drive.fault_code"]) == (DRIVE_STATE_CODES["fault"], 1)
    assert v["drive.frequency"] == 0.0  # ramped to stop in 3 s, run request or not
    reset = DriveInputs(run=True, frequency_hz=25.0, fault_reset=True)
    stepper.step(10.0, 1.0, reset)
    stepper.step(11.0, 1.0, RUN)  # run held high through the reset: no start
    v = stepper.values
    assert (v["drive.state"], v["drive.fault_code"]) == (DRIVE_STATE_CODES["off"], 0)
    stepper.step(12.0, 1.0, STOP)
    stepper.step(13.0, 1.0, RUN)  # a new run request: it starts
    assert stepper.values["drive.state"] == DRIVE_STATE_CODES["accelerating"]


def test_steps_out_of_turn_are_refused(rig_a):
    stepper = PlantStepper(rig_a)
    stepper.step(0.0, 1.0, RUN)
    with pytest.raises(FmuError, match=r"a step from t = 5.0 s, but the FMU is at t = 1.0 s"):
        stepper.step(5.0, 1.0, RUN)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(FmuError, match="step size must be a finite number >= 0 s"):
            stepper.step(1.0, bad, RUN)
    with pytest.raises(
        FmuError, match=r"drive\.frequency_setpoint must be a finite frequency >= 0 Hz, got -2\.0"
    ):
        stepper.step(1.0, 1.0, DriveInputs(run=True, frequency_hz=-2.0))
    stepper.step(1.0, 0.0, RUN)  # a zero step applies the inputs and reads the outputs
    assert stepper.time_s == 1.0


def test_parameters_go_through_the_loaders_rules(rig_a):
    assert scenario_with(rig_a, {"hopper.gap_width": 0.16}) is rig_a  # at its start: the file as it is
    narrow = scenario_with(rig_a, {"hopper.gap_width": 0.09, "drive.ramp_up": 2.0})
    assert (narrow.hopper.gap_width_m, narrow.drive.ramp_up_s) == (0.09, 2.0)
    with pytest.raises(
        FmuError,
        match=r"hopper.gap_width = 0.4 m: \[hopper\] gap_width must be < diameter/2 = 0.3 m, got 0.4 m",
    ):
        scenario_with(rig_a, {"hopper.gap_width": 0.4})
    with pytest.raises(FmuError, match=r"parameter control\.psi_max must be a finite number, got nan"):
        scenario_with(rig_a, {"control.psi_max": math.nan})
    with pytest.raises(FmuError, match=r"no parameter 'hopper\.diameter'"):
        scenario_with(rig_a, {"hopper.diameter": 0.7})


def test_a_snapshot_restores_the_state_and_the_outputs(rig_a_ramps):
    stepper = PlantStepper(rig_a_ramps)
    stepper.step(0.0, 7.5, RUN)
    state = stepper.snapshot()
    stepper.step(7.5, 20.0, STOP)
    later = dict(stepper.values)
    stepper.restore(state)
    assert stepper.time_s == 7.5 and stepper.values["drive.state"] == DRIVE_STATE_CODES["running"]
    stepper.step(7.5, 20.0, STOP)
    assert stepper.values == later
