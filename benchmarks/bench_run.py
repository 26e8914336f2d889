"""``Simulation.run`` (what ``pulsectl simulate`` runs) beside the bare plant and the solve_ivp peer.

On every shipped scenario in schedule mode: the whole run of :class:`pulsectl.simulation.run.Simulation`
as ``simulate`` without ``--out`` runs it (controller, link, running aggregates, no trace kept),
the bare event-driven plant of the same :func:`~pulsectl.scenario.adapters.plant_config` under a
plain SimPy timer of the same t_op and t_idle (the least a run can cost), and the peer a user
would write (``benchmarks/peers.py``: ``solve_ivp`` with events, phase by phase on the project's
flow tables, rtol 1e-10), in paired, interleaved rounds (min, median and spread, the load
average), with the peer's error against the run's answer (silo-empty time, peak Ψ).

Where the peer does not model a scenario (the outlet bridging below b_min, consolidation, a truth
unlike the nominal plant, a gap that never opens), the line says so and only the first ratio is
printed.

Usage::

    python benchmarks/bench_run.py [--rounds 3] [--scenario NAME ...] [--check-goals]

Goals (issue 24 item 3): ``Simulation.run`` at most 2x the bare plant, and at least 10x faster
than the peer, on every scenario (judged on the medians of the paired ratios). Exit status 0;
with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

import simpy

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, load_line, paired_ratio, paired_rounds, report
from peers import solve_ivp_peer

from plant_model.plant import HopperPlant
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.adapters import plant_config, schedule_times
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import NullRecorder, Simulation

ROOT = Path(__file__).resolve().parents[1]
GOAL_OVERHEAD, GOAL_PEER = 2.0, 10.0


def bare_plant(config, t_op: float, t_idle: float, until_s: float) -> HopperPlant:
    env = simpy.Environment()
    plant = HopperPlant(env, config)

    def timer():
        while True:
            plant.command(True)
            yield env.timeout(t_op)
            plant.command(False)
            yield env.timeout(t_idle)

    env.process(timer())
    env.run(until=env.any_of([plant.done, env.timeout(until_s)]))
    return plant


def timed(fn):
    def once() -> float:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start

    return once


def peer_models(scenario, config) -> str | None:
    """Why the peer does not model this scenario's plant, or None."""
    if config.outlet_when_idle != "keeps_flowing":
        return f"outlet_when_idle = {config.outlet_when_idle}"
    if config.consolidation.model != "none":
        return f"consolidation {config.consolidation.model}"
    if scenario.truth is not None:
        return "a [truth]"
    return None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the three")
    parser.add_argument(
        "--scenario", action="append", help="a scenario file name (default: every shipped one)"
    )
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    paths = sorted((ROOT / "scenarios").glob("*.toml"))
    if args.scenario:
        paths = [p for p in paths if p.name in args.scenario]
    print(load_line())
    goals = []
    for path in paths:
        scenario = load_scenario(path)
        if scenario.control.mode != "schedule":
            print(f"{path.name}: {scenario.control.mode} mode, not a timer: skipped")
            continue
        sim = Simulation(scenario, recorder=NullRecorder())
        t_op, t_idle = schedule_times(scenario, sim.design)
        if t_op is None or t_idle is None:
            print(f"{path.name}: no pulse schedule (the design gives none): skipped")
            continue
        config = plant_config(scenario)
        horizon = sim.horizon_s

        def run(scenario=scenario):
            return Simulation(scenario, sample_interval_s=math.inf, recorder=NullRecorder()).run()

        result = run()
        contenders = {
            "run": timed(run),
            "bare": timed(
                lambda config=config, t_op=t_op, t_idle=t_idle, h=horizon: bare_plant(config, t_op, t_idle, h)
            ),
        }
        why_not = peer_models(scenario, config)
        if why_not is None:
            contenders["peer"] = timed(
                lambda config=config, t_op=t_op, t_idle=t_idle: solve_ivp_peer(config, t_op, t_idle)
            )
        times = paired_rounds(contenders, args.rounds)
        overhead = paired_ratio(times["run"], times["bare"])
        s = result.summary
        print(f"{path.name}: {s['duration_s']:,.0f} s simulated, {s['cycles']} cycles, {s['status']}")
        print(f"  Simulation.run {times['run'].text()}")
        print(f"  bare plant     {times['bare'].text()}; run / bare {overhead.text('x', 2)}")
        goals.append(Goal(f"{path.name}: run / bare plant", overhead.median, GOAL_OVERHEAD, "x", 2, False))
        if why_not is not None:
            print(f"  solve_ivp peer: does not model {why_not}")
            continue
        peer = solve_ivp_peer(config, t_op, t_idle)
        speedup = paired_ratio(times["peer"], times["run"])
        empty_error = peer.silo_empty_time_s - (s["silo_empty_time_s"] or math.nan)
        print(f"  solve_ivp peer {times['peer'].text()}; peer / run {speedup.text('x', 1)}")
        print(f"    its error: silo empty {empty_error:+.2e} s, peak Ψ {peer.max_psi - s['max_psi']:+.2e}")
        goals.append(Goal(f"{path.name}: solve_ivp peer / run", speedup.median, GOAL_PEER, "x", 1))
    print(load_line())
    verdict, met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not met else 0


if __name__ == "__main__":
    sys.exit(main())
