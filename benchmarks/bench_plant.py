"""Benchmark of the discrete-event plant against the fixed-step explicit reference, in the same run.

The full rig A discharge of Table 1 / docs/model.md §7: 2.5 m³ of the reference limestone (751 kg/m³),
the 160 mm gap, 25 Hz and 1 mm, the Eq. 33-34 timer schedule (t_op ≈ 19.6 s, t_idle ≈ 59.8 s,
about 1.2 h and 55 cycles), once with 3 s drive ramps and once with ramps of 0 s. The event-driven
:class:`plant_model.plant.HopperPlant` runs on SimPy with the timer as a process; the baseline is
``simulate_fixed_step`` of ``tests/fixed_step.py``, forward Euler at dt = 1 ms of the same model with
the timer as a per-step controller.

Usage::

    python benchmarks/bench_plant.py [--repeat 3] [--fine] [--profile] [--check-goals]

Prints, for each ramp time: the wall time of each path and their ratio; each one's mass-balance
error; the error of the reference in silo-empty time and discharged mass against the event-driven
answer (and, with ramps of 0 s, the event-driven error against the closed form of Eqs. 32-34);
with ``--fine`` also the reference at dt = 0.1 ms (about 40 million steps, minutes) to show its
first-order convergence. Then how the event-driven wall time grows with the simulated time (10 %
to 100 % of the discharge) and with the number of cycles (t_op and t_idle scaled), and with
``--profile`` where the event-driven run spends its time (cProfile).

Beside the oracle, the baselines a user would write (``benchmarks/peers.py``): a plain 1 ms
loop written directly, and scipy's ``solve_ivp`` with events (RK45 and LSODA, rtol 1e-10) phase
by phase on the project's own flow tables, each with its error against the event-driven answer
(the event-driven times of these lines are paired with the peers' round by round).

Goals: event-driven >= 100x faster than the 1 ms fixed-step oracle, with a smaller error; and
>= 10x faster than each baseline a user would write.
Exit status 0; with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import io
import math
import pstats
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import simpy

if importlib.util.find_spec("plant_model") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# The fixed-step reference is a test oracle: it lives with the tests, and is imported from there.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _goals import Goal, load_line, paired_ratio, paired_rounds, report
from fixed_step import FixedStepResult, simulate_fixed_step
from peers import plain_loop, solve_ivp_peer

from plant_model.design import design_hopper
from plant_model.hopper import HopperGeometry
from plant_model.materials import REFERENCE_LIMESTONE
from plant_model.plant import HopperPlant, PlantConfig
from plant_model.vibration import Drive
from pulsectl.commands.options import DefaultsHelpFormatter

RIG_A_160 = HopperGeometry(0.6, 0.16, 0.273, math.radians(30.0))
FILL_KG = 2.5 * 751.0
DRIVE_HZ, AMPLITUDE_M = 25.0, 1e-3
GOAL_SPEEDUP = 100.0


@dataclass(frozen=True)
class PlantRun:
    wall_s: float
    plant: HopperPlant
    t_s: np.ndarray  # sample times (1 s)
    discharged_kg: np.ndarray
    psi: np.ndarray


def config_for(ramp_s: float) -> PlantConfig:
    return PlantConfig(
        RIG_A_160, REFERENCE_LIMESTONE, Drive(DRIVE_HZ, AMPLITUDE_M, ramp_s, ramp_s), fill_mass_kg=FILL_KG
    )


def run_plant(
    config: PlantConfig,
    t_op_s: float,
    t_idle_s: float,
    *,
    until_s: float | None = None,
    sample_s: float = 1.0,
) -> PlantRun:
    """The event-driven plant under the timer, sampled every ``sample_s`` (0: none), until empty/until_s."""
    env = simpy.Environment()
    plant = HopperPlant(env, config)
    t, discharged, psi = [], [], []

    def timer():
        while True:
            plant.command(True)
            yield env.timeout(t_op_s)
            plant.command(False)
            yield env.timeout(t_idle_s)

    def sampler():
        while True:
            yield env.timeout(sample_s)
            plant.sample()
            t.append(env.now)
            discharged.append(plant.discharged_kg)
            psi.append(plant.psi)

    env.process(timer())
    if sample_s:
        env.process(sampler())
    start = time.perf_counter()
    env.run(until=plant.done if until_s is None else until_s)
    wall = time.perf_counter() - start
    return PlantRun(wall, plant, np.array(t), np.array(discharged), np.array(psi))


def run_reference(
    config: PlantConfig, t_op_s: float, t_idle_s: float, dt_s: float
) -> tuple[float, FixedStepResult]:
    period = t_op_s + t_idle_s

    def timer(t_s, _state):
        return (t_s % period) < t_op_s, None

    start = time.perf_counter()
    result = simulate_fixed_step(config, dt_s=dt_s, until_s=3.0 * 3600.0, controller=timer)
    return time.perf_counter() - start, result


def plant_balance(plant: HopperPlant) -> float:
    m0 = plant.initial_mass_kg
    return max(abs(row[1] + row[2] + row[3] - m0) for row in plant.rows) / m0


def discharged_error(run: PlantRun, result: FixedStepResult) -> float:
    """Largest |discharged_ref − discharged_plant| at the common sample times, in kg."""
    common, i_p, i_r = np.intersect1d(np.round(run.t_s, 6), np.round(result.t_s, 6), return_indices=True)
    return (
        float(np.max(np.abs(result.discharged_kg[i_r] - run.discharged_kg[i_p]))) if common.size else math.nan
    )


def best_of(repeat: int, fn):
    runs = [fn() for _ in range(repeat)]
    return min(runs, key=lambda r: r.wall_s)


def compare(ramp_s: float, design, *, repeat: int, fine: bool) -> dict[str, float]:
    config = config_for(ramp_s)
    t_op, t_idle = design.t_op_s, design.t_idle_s
    events_only = best_of(repeat, lambda: run_plant(config, t_op, t_idle, sample_s=0.0))
    sampled = best_of(repeat, lambda: run_plant(config, t_op, t_idle))
    plant = sampled.plant
    wall_ref, ref = run_reference(config, t_op, t_idle, 1e-3)
    cycles = sum(1 for e in plant.events if e.kind == "command" and e.detail["run"])
    print(
        f"\n== ramps {ramp_s:g} s: {plant.env.now:.1f} s simulated, {cycles} cycles, "
        f"{len(plant.events)} events"
    )
    print(f"  event-driven, events only     : {events_only.wall_s * 1e3:9.1f} ms")
    print(f"  event-driven, + 1 s sampler   : {sampled.wall_s * 1e3:9.1f} ms ({len(plant.rows)} trace rows)")
    print(f"  fixed-step dt = 1 ms          : {wall_ref * 1e3:9.1f} ms ({ref.steps} steps)")
    print(
        f"  ratio fixed-step / event-driven: {wall_ref / events_only.wall_s:7.1f}x (events only), "
        f"{wall_ref / sampled.wall_s:7.1f}x (with sampler)"
    )
    print(
        f"  mass-balance error            : event-driven {plant_balance(plant):.2e}, "
        f"fixed-step {ref.mass_balance_error:.2e} (relative)"
    )
    rows = [("fixed-step 1 ms", ref)]
    if fine:
        wall_fine, ref_fine = run_reference(config, t_op, t_idle, 1e-4)
        print(f"  fixed-step dt = 0.1 ms        : {wall_fine * 1e3:9.1f} ms ({ref_fine.steps} steps)")
        rows.append(("fixed-step 0.1 ms", ref_fine))
    t_empty = plant.silo_empty_time_s
    out = {
        "speedup": wall_ref / events_only.wall_s,
        "ref_empty_error_s": abs(ref.silo_empty_time_s - t_empty),
    }
    out.update(baselines(config, t_op, t_idle, plant, repeat=repeat))
    for label, r in rows:
        print(
            f"  {label:18s} vs event-driven: silo empty {r.silo_empty_time_s - t_empty:+.3e} s, "
            f"discharged max {discharged_error(sampled, r):.3e} kg, "
            f"done {r.empty_time_s - plant.env.now:+.3e} s"
        )
    if ramp_s == 0.0:
        m1, m2 = design.gap.mass_flow_kg_s, design.outlet.mass_flow_kg_s
        n_full = math.floor(FILL_KG / (m1 * t_op))
        exact_empty = n_full * (t_op + t_idle) + (FILL_KG - n_full * m1 * t_op) / m1
        exact_discharged = np.minimum(m2 * sampled.t_s, FILL_KG)
        print(
            f"  event-driven vs closed form   : silo empty {t_empty - exact_empty:+.3e} s, done "
            f"{plant.env.now - FILL_KG / m2:+.3e} s, discharged max "
            f"{np.max(np.abs(sampled.discharged_kg - exact_discharged)):.3e} kg"
        )
        for label, r in rows:
            print(
                f"  {label:18s} vs closed form: silo empty {r.silo_empty_time_s - exact_empty:+.3e} s, "
                f"done {r.empty_time_s - FILL_KG / m2:+.3e} s"
            )
        out["plant_empty_error_s"] = abs(t_empty - exact_empty)
        out["ref_empty_error_s"] = abs(ref.silo_empty_time_s - exact_empty)
    return out


def baselines(config: PlantConfig, t_op: float, t_idle: float, plant: HopperPlant, *, repeat: int) -> dict:
    """The baselines a user would write (benchmarks/peers.py) beside the plant, in paired rounds."""

    def timed(fn):
        def once() -> float:
            start = time.perf_counter()
            fn()
            return time.perf_counter() - start

        return once

    peers = {
        "solve_ivp RK45": lambda: solve_ivp_peer(config, t_op, t_idle, method="RK45"),
        "solve_ivp LSODA": lambda: solve_ivp_peer(config, t_op, t_idle, method="LSODA"),
    }
    contenders = {"plant": timed(lambda: run_plant(config, t_op, t_idle, sample_s=0.0))}
    contenders.update({name: timed(fn) for name, fn in peers.items()})
    times = paired_rounds(contenders, repeat)
    start = time.perf_counter()
    loop = plain_loop(config, t_op, t_idle, dt_s=1e-3)
    wall_loop = time.perf_counter() - start  # one round: it takes tens of seconds
    print(f"  baselines a user would write (benchmarks/peers.py), paired rounds; {load_line()}")
    print(f"    event-driven, events only   : {times['plant'].text()}")
    out = {}
    for name, fn in peers.items():
        r = fn()
        ratio = paired_ratio(times[name], times["plant"])
        print(
            f"    {name:28s}: {times[name].text()}, {r.calls} right-hand sides; / event-driven "
            f"{ratio.text('x', 1)}; silo empty {r.silo_empty_time_s - plant.silo_empty_time_s:+.2e} s, "
            f"peak Ψ {r.max_psi - plant.max_psi:+.2e}"
        )
        out[name] = ratio.median
    print(
        f"    plain 1 ms loop (n=1)       : {wall_loop:.3f} s, {loop.calls:,d} steps; / event-driven "
        f"{wall_loop / times['plant'].median:.1f}x; silo empty "
        f"{loop.silo_empty_time_s - plant.silo_empty_time_s:+.2e} s, "
        f"peak Ψ {loop.max_psi - plant.max_psi:+.2e}"
    )
    out["plain loop"] = wall_loop / times["plant"].median
    return out


def growth(design, *, repeat: int) -> None:
    config = config_for(3.0)
    t_op, t_idle = design.t_op_s, design.t_idle_s
    full = run_plant(config, t_op, t_idle, sample_s=0.0)
    t_total = full.plant.env.now
    print("\n== event-driven wall time against simulated time (3 s ramps, events only)")
    print("  share   until_s   events   wall_ms   us/event")
    for share in (0.1, 0.25, 0.5, 1.0):
        run = best_of(
            repeat, lambda share=share: run_plant(config, t_op, t_idle, until_s=share * t_total, sample_s=0.0)
        )
        n = len(run.plant.events)
        print(
            f"  {share:5.0%}  {share * t_total:8.1f}  {n:7d}  {run.wall_s * 1e3:8.1f}  "
            f"{run.wall_s / n * 1e6:8.1f}"
        )
    print("\n== event-driven wall time against the number of cycles (t_op, t_idle scaled; to empty)")
    print("  scale   cycles   events   wall_ms   us/event")
    for scale in (0.25, 0.5, 1.0):
        run = best_of(
            repeat, lambda scale=scale: run_plant(config, scale * t_op, scale * t_idle, sample_s=0.0)
        )
        plant = run.plant
        cycles = sum(1 for e in plant.events if e.kind == "command" and e.detail["run"])
        n = len(plant.events)
        print(f"  {scale:5.2f}  {cycles:7d}  {n:7d}  {run.wall_s * 1e3:8.1f}  {run.wall_s / n * 1e6:8.1f}")


def profile(design) -> None:
    config = config_for(3.0)
    profiler = cProfile.Profile()
    profiler.enable()
    run_plant(config, design.t_op_s, design.t_idle_s)
    profiler.disable()
    stream = io.StringIO()
    stats = pstats.Stats(profiler, stream=stream)
    stats.sort_stats("cumulative").print_stats(r"plant_model|brentq|simpy/core", 25)
    print("\n== cProfile of the event-driven run (3 s ramps, with the 1 s sampler), cumulative")
    print(stream.getvalue())


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=3, help="event-driven runs per figure, best taken")
    parser.add_argument("--fine", action="store_true", help="also the reference at dt = 0.1 ms (minutes)")
    parser.add_argument("--profile", action="store_true", help="cProfile the event-driven run")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 where a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    design = design_hopper(
        RIG_A_160, REFERENCE_LIMESTONE, peak_velocity_m_s=2.0 * math.pi * DRIVE_HZ * AMPLITUDE_M
    )
    print(
        f"rig A, 160 mm gap, {FILL_KG:.1f} kg; t_op = {design.t_op_s:.3f} s, "
        f"t_idle = {design.t_idle_s:.3f} s, "
        f"m1 = {design.gap.mass_flow_kg_s:.4f} kg/s, m2 = {design.outlet.mass_flow_kg_s:.4f} kg/s"
    )
    results = {ramp: compare(ramp, design, repeat=args.repeat, fine=args.fine) for ramp in (3.0, 0.0)}
    growth(design, repeat=args.repeat)
    if args.profile:
        profile(design)
    goals = [
        Goal(f"speed-up over the fixed-step oracle, ramps {k:g} s", v["speedup"], GOAL_SPEEDUP, "x", digits=0)
        for k, v in results.items()
    ]
    goals += [
        Goal(f"speed-up over {name}, ramps {k:g} s (median of paired rounds)", v[name], 10.0, "x", digits=1)
        for k, v in results.items()
        for name in ("plain loop", "solve_ivp RK45", "solve_ivp LSODA")
    ]
    # Smaller error than the 1 ms reference: the reference's error in silo-empty time against the
    # closed form, as a multiple of the event-driven one's (> 1: the event-driven run is closer).
    err = results[0.0]
    ratio = (
        err["ref_empty_error_s"] / err["plant_empty_error_s"] if err["plant_empty_error_s"] > 0 else math.inf
    )
    goals.append(
        Goal("reference error / event-driven error (silo empty, 0 s ramps)", ratio, 1.0, "x", digits=1)
    )
    verdict, ok = report(goals)
    print("\n" + verdict)
    return 0 if ok or not args.check_goals else 1


if __name__ == "__main__":
    sys.exit(main())
