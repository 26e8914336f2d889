"""Benchmark of the FMU: the cost of a ``fmi2DoStep`` against the in-process plant, and the real-time factor.

Rig A, 160 mm gap (scenarios/rig_a_gap160.toml), over its discharge (about 4,210 s and 53 cycles of
the Eq. 33-34 timer) at communication steps of 10 ms, 100 ms and 1 s. Three runs of the same steps
with the same inputs (the timer's commands, each at the first communication point at or after it),
in the same process:

- ``fmu``: FMPy's ``FMU2Slave`` on the built FMU, each step ``doStep`` and a ``getReal`` of every
  Real output (what an importer's master does);
- ``stepper``: :class:`pulsectl.fmu.stepper.PlantStepper` called directly, the same plant and
  stepping without FMI, ctypes and pythonfmu's C++ layer (the baseline);
- ``plant``: the plant alone on SimPy with the timer as a process, no communication points: the
  cost of the physics, the floor of both.

Prints each one's wall time and cost per step, the ratio fmu / stepper, the FMU's overhead per step
(fmu − stepper, divided by the steps) and the real-time factor (simulated / wall seconds) of the FMU.

Usage::

    python benchmarks/bench_fmu.py [--steps 0.01 0.1 1] [--span 0] [--check-goals]

``--span S`` runs the first S simulated seconds only (0: the whole discharge). Goal (the FMU as a
plant for hardware in the loop against a PLC's 10 ms cycle): real-time factor >= 1 at 10 ms steps.
Exit status 0; with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import simpy

if importlib.util.find_spec("plant_model") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, report

from plant_model.plant import HopperPlant
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.fmu.build import build_fmu
from pulsectl.fmu.stepper import DriveInputs, PlantStepper
from pulsectl.scenario.adapters import design_scenario, plant_config, schedule_times
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160.toml"


def timer_inputs(t_op: float, t_idle: float, frequency_hz: float):
    """The Eq. 33-34 timer as inputs at time t (run for t_op from each k·period)."""
    period = t_op + t_idle

    def inputs(t: float) -> DriveInputs:
        return DriveInputs(run=(t % period) < t_op, frequency_hz=frequency_hz)

    return inputs


def run_fmu(path: str, step_s: float, end_s: float, inputs) -> float:
    from fmpy import extract, instantiate_fmu, read_model_description

    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    reals = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    fmu = instantiate_fmu(extract(path), md)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    run_vr, f_vr = [vr["drive.run"]], [vr["drive.frequency_setpoint"]]
    n = round(end_s / step_s)
    start = time.perf_counter()
    for k in range(n):
        t = k * step_s
        u = inputs(t)
        fmu.setBoolean(run_vr, [u.run])
        fmu.setReal(f_vr, [u.frequency_hz])
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step_s)
        fmu.getReal(reals)
    wall = time.perf_counter() - start
    fmu.terminate()
    fmu.freeInstance()
    return wall


def run_stepper(scenario, step_s: float, end_s: float, inputs) -> float:
    stepper = PlantStepper(scenario)
    n = round(end_s / step_s)
    start = time.perf_counter()
    for k in range(n):
        t = k * step_s
        stepper.step(t, step_s, inputs(t))
    return time.perf_counter() - start


def run_plant(scenario, t_op: float, t_idle: float, end_s: float) -> float:
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(scenario), record=False)

    def timer():
        while True:
            plant.command(True)
            yield env.timeout(t_op)
            plant.command(False)
            yield env.timeout(t_idle)

    env.process(timer())
    start = time.perf_counter()
    env.run(until=end_s)
    return time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--steps", type=float, nargs="+", default=[0.01, 0.1, 1.0], help="step sizes, s")
    parser.add_argument("--span", type=float, default=0.0, help="simulated seconds (0: the whole discharge)")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 where a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scenario = load_scenario(SCENARIO)
    design = design_scenario(scenario)
    t_op, t_idle = schedule_times(scenario, design)
    end = args.span if args.span > 0 else math.ceil(design.silo_discharge_time_s)
    inputs = timer_inputs(t_op, t_idle, scenario.drive.frequency_hz)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(f"rig A 160 mm: {end:g} s simulated, t_op {t_op:.2f} s, t_idle {t_idle:.2f} s; load {load:.1f}")
    goals = []
    with tempfile.TemporaryDirectory() as tmp:
        fmu_path = str(build_fmu(SCENARIO, Path(tmp) / "rig_a.fmu"))
        plant_wall = run_plant(scenario, t_op, t_idle, end)
        print(f"  plant alone (events, no steps)  : {plant_wall * 1e3:9.1f} ms")
        for step in args.steps:
            n = round(end / step)
            stepper_wall = run_stepper(scenario, step, end, inputs)
            fmu_wall = run_fmu(fmu_path, step, end, inputs)
            rtf = end / fmu_wall
            print(f"\n== steps of {step * 1e3:g} ms: {n:,} steps")
            print(f"  stepper (no FMI)   : {stepper_wall:8.2f} s, {stepper_wall / n * 1e6:8.1f} us a step")
            print(f"  FMU via FMPy       : {fmu_wall:8.2f} s, {fmu_wall / n * 1e6:8.1f} us a step")
            print(f"  ratio FMU / stepper: {fmu_wall / stepper_wall:8.2f}x")
            print(f"  FMI overhead       : {(fmu_wall - stepper_wall) / n * 1e6:8.1f} us a step")
            print(f"  ratio stepper / plant alone: {stepper_wall / plant_wall:8.1f}x")
            print(f"  real-time factor   : {rtf:,.0f}x (simulated / wall seconds, FMU)")
            if math.isclose(step, 0.01):
                goals.append(Goal("real-time factor at 10 ms steps", rtf, 1.0, unit="x", digits=1))
    text, ok = report(goals)
    print(text)
    return 0 if ok or not args.check_goals else 1


if __name__ == "__main__":
    sys.exit(main())
