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

The three run interleaved, ``--repeat`` rounds per step size (:func:`_goals.paired_rounds`), so
that each round's ratios compare runs made under the same load. Prints each one's wall time as
min, median and spread over the rounds and its cost per step (of the median), the ratios
fmu / stepper and stepper / plant per round (paired) as min, median and spread, the FMU's overhead
per step (median over the rounds of fmu − stepper, divided by the steps), the real-time factor
(simulated / wall seconds) of the FMU per round, and the load average before and after.

Usage::

    python benchmarks/bench_fmu.py [--steps 0.01 0.1 1] [--span 0] [--repeat 3] [--check-goals]

``--span S`` runs the first S simulated seconds only (0: the whole discharge). Goal (the FMU as a
plant for hardware in the loop against a PLC's 10 ms cycle): real-time factor >= 1 at 10 ms steps,
judged on the median of the rounds.
Exit status 0; with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import simpy

if importlib.util.find_spec("plant_model") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, Spread, load_line, paired_ratio, paired_rounds, report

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
    parser.add_argument(
        "--repeat", type=int, default=3, help="interleaved rounds of the three, per step size"
    )
    parser.add_argument("--check-goals", action="store_true", help="exit 1 where a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.repeat < 1 or args.span < 0 or min(args.steps) <= 0:
        parser.error("need --repeat >= 1, --span >= 0 and every step > 0")
    scenario = load_scenario(SCENARIO)
    design = design_scenario(scenario)
    t_op, t_idle = schedule_times(scenario, design)
    end = args.span if args.span > 0 else math.ceil(design.silo_discharge_time_s)
    inputs = timer_inputs(t_op, t_idle, scenario.drive.frequency_hz)
    print(f"rig A 160 mm: {end:g} s simulated, t_op {t_op:.2f} s, t_idle {t_idle:.2f} s")
    print(f"{load_line()} (before)")
    goals = []
    with tempfile.TemporaryDirectory() as tmp:
        fmu_path = str(build_fmu(SCENARIO, Path(tmp) / "rig_a.fmu"))
        for step in args.steps:
            n = round(end / step)
            times = paired_rounds(
                {
                    "plant": lambda: run_plant(scenario, t_op, t_idle, end),
                    "stepper": lambda step=step: run_stepper(scenario, step, end, inputs),
                    "fmu": lambda step=step: run_fmu(fmu_path, step, end, inputs),
                },
                args.repeat,
            )
            plant, stepper, fmu = times["plant"], times["stepper"], times["fmu"]
            overhead = statistics.median(f - s for f, s in zip(fmu.values, stepper.values, strict=True))
            rtf = Spread(tuple(end / wall for wall in fmu.values))
            print(f"\n== steps of {step * 1e3:g} ms: {n:,} steps")
            print(f"  plant alone (events, no steps): {plant.text(' s', 4)}")
            print(f"  stepper (no FMI)   : {stepper.text(' s', 3)}; {stepper.median / n * 1e6:.1f} us a step")
            print(f"  FMU via FMPy       : {fmu.text(' s', 3)}; {fmu.median / n * 1e6:.1f} us a step")
            print(f"  ratio FMU / stepper, paired: {paired_ratio(fmu, stepper).text('x', 2)}")
            print(f"  FMI overhead       : {overhead / n * 1e6:.1f} us a step (median of fmu - stepper)")
            print(f"  ratio stepper / plant alone, paired: {paired_ratio(stepper, plant).text('x', 1)}")
            print(f"  real-time factor   : {rtf.text('x', 0)} (simulated / wall seconds, FMU)")
            if math.isclose(step, 0.01):
                goals.append(
                    Goal(
                        "real-time factor at 10 ms steps (median of rounds)",
                        rtf.median,
                        1.0,
                        unit="x",
                        digits=1,
                    )
                )
    print(f"{load_line()} (after)")
    text, ok = report(goals)
    print(text)
    return 0 if ok or not args.check_goals else 1


if __name__ == "__main__":
    sys.exit(main())
