"""Benchmark of the schedule evaluators and of the local process pool, measured in the same run.

1. Schedule evaluations per second of the three evaluators of :mod:`pulsectl.analysis.cycles` on rig A's
   160 mm gap: the closed form (instant switching, 0 s ramps), the semi-analytic ramp cycle map
   (3 s ramps) and the event-driven plant (3 s ramps, a sample of the same schedules). Each
   evaluation runs every cycle of a schedule from start-up to steady cycling; the cycle counts are
   printed too.
2. The Monte Carlo of the issue: a grid of schedules x 100 sampled powders ([uncertainty]
   permeation_size 15 %, porosity 0.02, k_inf 0.01, v_c 10 %), ``--grid``² x 101 evaluations with the
   ramp map, including building the flows of every sample, in this process and on local process
   pools of 1 and 2 workers (``pulsectl.analysis.parallel.PoolRunner``).
3. The same pools on the event-driven plant, where each evaluation is heavy enough for the pool to
   pay: the speed-up of 2 workers over 1.

Usage::

    python benchmarks/bench_tune.py [--grid 10] [--plant-sample 40] [--plant-pool 64]

Goal (the issue): the grid x 100-sample Monte Carlo of 10^4 cycle evaluations in under 10 s on
2 cores. Exit status 0 if the three evaluators agree on the plant's sample (and, with
``--check-goals``, the goal is met), 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

import numpy as np

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, paired_ratio, paired_rounds

import pulsectl.analysis.tuning
from pulsectl.analysis.cycles import RampCycleMap, evaluate_elements, evaluate_schedules, plant_cycles
from pulsectl.analysis.parallel import PoolRunner, SerialRunner
from pulsectl.analysis.tuning import ScheduleEvaluator
from pulsectl.analysis.uncertainty import sample_inputs, sample_parameters
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.adapters import plant_inputs
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
GOAL_S = 10.0
UNCERTAINTY = {
    "uncertainty.permeation_size": "15 %",
    "uncertainty.porosity": 0.02,
    "uncertainty.k_inf": 0.01,
    "uncertainty.v_c": "10 %",
    "uncertainty.seed": 1,
    "uncertainty.samples": 100,
}


def best_of(repeat: int, fn):
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return min(times), out


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def grid(n: int, t33: float, t34: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.meshgrid(np.linspace(0.3 * t33, 2.0 * t33, n), np.linspace(0.3 * t34, 2.0 * t34, n))
    return a.ravel(), b.ravel()


def monte_carlo(inputs, t_op, t_idle, runner) -> float:
    """Wall time of one grid x samples evaluation on ``runner``; in-process the flows are built anew."""
    pulsectl.analysis.tuning._MODELS.clear()
    start = time.perf_counter()
    ev = ScheduleEvaluator(inputs, method="ramp-map", psi_max=0.8, runner=runner)
    ev.evaluate(t_op, t_idle, point_chunks=max(1, 2 * runner.workers // len(ev.chunks)))
    return time.perf_counter() - start


def _plant_task(inputs, t_op, t_idle):
    return [float(plant_cycles(inputs, a, b).max_psi) for a, b in zip(t_op, t_idle, strict=True)]


def plant_pool(inputs, t_op, t_idle, runner) -> float:
    start = time.perf_counter()
    parts = np.array_split(np.arange(t_op.size), 4 * runner.workers)
    runner.map(_plant_task, [(inputs, t_op[p], t_idle[p]) for p in parts if p.size])
    return time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--grid", type=int, default=10, help="grid points per axis of the Monte Carlo")
    parser.add_argument("--plant-sample", type=int, default=40, help="schedules run on the plant in part 1")
    parser.add_argument("--plant-pool", type=int, default=64, help="plant evaluations in part 3")
    parser.add_argument(
        "--repeat", type=int, default=3, help="timed runs of each figure; the best is reported"
    )
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if the goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    instant = load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml")
    ramps = load_scenario(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml")
    t33, t34 = 19.571, 59.755
    t_op, t_idle = grid(100, t33, t34)  # 10^4 schedules for part 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"numpy {np.__version__}, {os.cpu_count()} cores, load average {load:.1f} at the start; "
        "rig A 160 mm gap"
    )

    # 1. evaluations per second, same run
    inst_inputs, ramp_inputs = plant_inputs(instant), plant_inputs(ramps)
    model_0, model_3 = RampCycleMap([inst_inputs]), RampCycleMap([ramp_inputs])
    t_inst, r_inst = best_of(
        args.repeat, lambda: evaluate_schedules([inst_inputs], t_op, t_idle, method="instant", model=model_0)
    )
    t_map, r_map = best_of(
        args.repeat, lambda: evaluate_schedules([ramp_inputs], t_op, t_idle, method="ramp-map", model=model_3)
    )
    idx = np.random.default_rng(0).choice(t_op.size, size=args.plant_sample, replace=False)
    start = time.perf_counter()
    plant = [plant_cycles(ramp_inputs, t_op[i], t_idle[i]) for i in idx]
    t_plant = time.perf_counter() - start
    agree = all(
        p.status == r_map.status[0, i]
        and abs(float(p.max_psi) - r_map.max_psi[0, i]) <= 1e-9
        and int(p.cycles) == int(r_map.cycles[0, i])
        for p, i in zip(plant, idx, strict=True)
    )
    cycles_map = int(r_map.cycles.sum())
    cycles_plant = sum(int(p.cycles) for p in plant)
    rate_inst, rate_map, rate_plant = t_op.size / t_inst, t_op.size / t_map, len(plant) / t_plant
    print("\n1. schedule evaluations per second (every cycle from start-up to steady cycling)")
    print(
        f"   closed form, 0 s ramps:  {rate_inst:12,.0f} /s  "
        f"({int(r_inst.cycles.sum()) / t_inst:,.0f} cycles/s)"
    )
    print(f"   ramp cycle map, 3 s:     {rate_map:12,.0f} /s  ({cycles_map / t_map:,.0f} cycles/s)")
    print(f"   event-driven plant, 3 s: {rate_plant:12,.1f} /s  ({cycles_plant / t_plant:,.0f} cycles/s)")
    print(
        f"   ramp map / plant: {rate_map / rate_plant:,.0f}x; "
        f"closed form / plant: {rate_inst / rate_plant:,.0f}x"
    )
    print(f"   ramp map and plant agree on {len(plant)} schedules (status, cycles, max Ψ to 1e-9): {agree}")
    # tune --method plant: the sample's schedules as one grid share its FlowModel (tables, memoised
    # flows and balance frequencies); the baseline is each schedule with a FlowModel of its own.
    times = paired_rounds(
        {
            "alone": lambda: timed(lambda: [plant_cycles(ramp_inputs, t_op[i], t_idle[i]) for i in idx]),
            "shared": lambda: timed(
                lambda: evaluate_elements(
                    [ramp_inputs], np.zeros(idx.size), t_op[idx], t_idle[idx], method="plant"
                )
            ),
        },
        args.repeat,
    )
    shared = evaluate_elements([ramp_inputs], np.zeros(idx.size), t_op[idx], t_idle[idx], method="plant")
    same = all(float(p.max_psi) == shared.max_psi[k] for k, p in enumerate(plant))
    print(
        f"   plant grid, one FlowModel shared by the {idx.size} schedules / one each: "
        f"{paired_ratio(times['alone'], times['shared']).text('x', 2)} faster; same max Ψ: {same}"
    )

    # 2. the Monte Carlo, in-process and on pools of 1 and 2
    s = parse_scenario(apply_overrides(ramps.raw, UNCERTAINTY), source="bench")
    inputs = sample_inputs(s, sample_parameters(s))
    g_op, g_idle = grid(args.grid, t33, t34)
    n_eval = g_op.size * len(inputs)
    t_serial = min(monte_carlo(inputs, g_op, g_idle, SerialRunner()) for _ in range(args.repeat))
    pools = {}
    for workers in (1, 2):
        with PoolRunner(workers) as pool:
            cold = monte_carlo(inputs, g_op, g_idle, pool)
            warm = min(monte_carlo(inputs, g_op, g_idle, pool) for _ in range(args.repeat))
        pools[workers] = (cold, warm)
    print(
        f"\n2. Monte Carlo: {g_op.size} schedules x {len(inputs)} powders = {n_eval:,} evaluations "
        "(ramp map, flows of every sample built in the timed run)"
    )
    print(f"   in-process:        {t_serial:.3f} s  ({n_eval / t_serial:,.0f} evaluations/s)")
    for workers, (cold, warm) in pools.items():
        print(
            f"   pool of {workers} worker{'s' if workers > 1 else ' '}: {cold:.3f} s with the pool's start "
            f"and the flows built, {warm:.3f} s warm (flows cached in the workers)"
        )
    print(f"   speed-up of 2 workers over 1 (warm): {pools[1][1] / pools[2][1]:.2f}x")
    slowest = max(t_serial, pools[2][0])
    goal = Goal("Monte Carlo, slower of in-process and 2 cold workers", slowest, GOAL_S, " s", 3, False)
    print(f"   {goal.line()}")

    # 3. the pool on the event-driven plant
    p_idx = np.random.default_rng(1).choice(t_op.size, size=args.plant_pool, replace=False)
    p_op, p_idle = t_op[p_idx], t_idle[p_idx]
    times = {}
    for workers in (1, 2):
        with PoolRunner(workers) as pool:
            plant_pool(ramp_inputs, p_op[:4], p_idle[:4], pool)  # start the workers
            times[workers] = plant_pool(ramp_inputs, p_op, p_idle, pool)
    print(f"\n3. event-driven plant, {args.plant_pool} schedules on a pool")
    print(f"   1 worker {times[1]:.2f} s, 2 workers {times[2]:.2f} s: speed-up {times[1] / times[2]:.2f}x")
    if not agree:
        print("FAIL: the ramp cycle map and the plant disagree", file=sys.stderr)
        return 1
    if not same:
        print("FAIL: the plant grid with a shared FlowModel changed an answer", file=sys.stderr)
        return 1
    if args.check_goals and not goal.met:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
