"""``simulate --truths N``: the batch against N single runs, against its own size, and on 2 workers.

On ``scenarios/rig_a_gap160_ramps3s_uncertain.toml`` (d_eff and the volume below the gap ±30 %,
amplitude ±15 %, k_inf and v_c ±20 %), the batch of :func:`pulsectl.analysis.truths.simulate_truths`
(what the command runs after loading the file) is measured three ways, each in paired,
interleaved rounds (:func:`_goals.paired_rounds`), printed as min, median and spread with the
load average:

1. per truth, in this process (CPU time), for N = each of ``--sizes``: linear in N? (The first N
   draws differ with N: the time per truth of their own closed-form discharge is printed too.)
2. the batch of the smallest N against the same N truths run one by one as single in-process
   runs (``Simulation(truth).run()``, each truth built by ``Scenario.with_values``): what the
   batch adds to a run;
3. the batch of ``--pool-size`` truths on a pool of ``--workers`` processes against in-process
   (wall time, the pool's start included, as the command has it).

Usage::

    python benchmarks/bench_truths.py [--sizes 10,100,1000] [--workers 2] [--pool-size 100]
                                      [--rounds 3] [--check-goals]

Goals (issue 24 item 4): the time per truth within 1.2x from the smallest to the largest N; the
batch per truth at most 1.2x a single in-process run; 2 workers at least 1.8x faster than 1 on
an idle machine (a machine shared with other work cannot show it: the load average says how
far it was from idle). Exit status 0; with ``--check-goals`` 1 where a goal is missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, load_line, paired_ratio, paired_rounds, report

from pulsectl.analysis.parallel import PoolRunner, SerialRunner
from pulsectl.analysis.truths import draw_truths, simulate_truths, truth_cost, truth_values
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import NullRecorder, Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160_ramps3s_uncertain.toml"
GOAL_LINEAR, GOAL_OVERHEAD, GOAL_WORKERS = 1.2, 1.2, 1.8


def cpu_of(fn) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def wall_of(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--sizes", default="10,100,1000", help="batch sizes N, comma-separated")
    parser.add_argument("--workers", type=int, default=2, help="processes of the pool (part 3)")
    parser.add_argument("--pool-size", type=int, default=100, help="truths of the pool's batch (part 3)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of each comparison")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sizes = sorted(int(x) for x in args.sizes.split(","))
    scenario = load_scenario(SCENARIO)
    print(f"{SCENARIO.relative_to(ROOT)}; {load_line()}")

    def batch(n: int, runner=None):
        return lambda: simulate_truths(scenario, n, runner=runner or SerialRunner())

    # 1. per truth against N (CPU time of this process: the batch runs here).
    per_truth = paired_rounds({n: (lambda n=n: cpu_of(batch(n)) / n) for n in sizes}, args.rounds)
    # The first N draws are other plants for each N: their own simulated time (the closed form's
    # discharge, what the pool orders by) says how much of a change in time per truth is theirs.
    draws_all = draw_truths(scenario, sizes[-1])
    costs = [truth_cost(scenario.with_values(truth_values(draws_all, i)), None) for i in range(sizes[-1])]
    for n in sizes:
        mean_cost = sum(costs[:n]) / n
        print(
            f"1. N = {n:>5}: CPU per truth {per_truth[n].text()}; their mean closed-form discharge "
            f"{mean_cost:,.0f} s, CPU per 1000 s of it {per_truth[n].median / mean_cost * 1e3:.4f} s"
        )
    medians = [per_truth[n].median for n in sizes]
    goals = [
        Goal(
            f"time per truth, N = {sizes[-1]} / N = {sizes[0]} (medians, CPU)",
            max(medians) / min(medians),
            GOAL_LINEAR,
            "x",
            2,
            higher_is_better=False,
        )
    ]

    # 2. the batch against single runs of the same truths.
    n = sizes[0]
    draws = draw_truths(scenario, n)
    truths = [scenario.with_values(truth_values(draws, i)) for i in range(n)]

    def singles() -> float:
        return sum(
            cpu_of(lambda t=t: Simulation(t, sample_interval_s=math.inf, recorder=NullRecorder()).run())
            for t in truths
        )

    pair = paired_rounds({"batch": lambda: cpu_of(batch(n)), "singles": singles}, args.rounds)
    overhead = paired_ratio(pair["batch"], pair["singles"])
    print(f"2. N = {n}: batch {pair['batch'].text()}; {n} single runs {pair['singles'].text()}")
    print(f"   batch / single runs, paired: {overhead.text('x', 3)}")
    goals.append(
        Goal("batch per truth / a single in-process run", overhead.median, GOAL_OVERHEAD, "x", 2, False)
    )

    # 3. a pool of --workers processes against this process (wall, the pool's start included).
    def pooled() -> float:
        with PoolRunner(args.workers) as pool:
            return wall_of(batch(args.pool_size, pool))

    pool_pair = paired_rounds({"1": lambda: wall_of(batch(args.pool_size)), "pool": pooled}, args.rounds)
    speedup = paired_ratio(pool_pair["1"], pool_pair["pool"])
    print(f"3. N = {args.pool_size}: in-process {pool_pair['1'].text()}")
    print(f"   {args.workers} workers {pool_pair['pool'].text()}")
    print(f"   speed-up of {args.workers} workers, paired: {speedup.text('x', 2)}; {load_line()}")
    goals.append(
        Goal(
            f"{args.workers} workers / 1, wall (needs an idle machine)", speedup.median, GOAL_WORKERS, "x", 2
        )
    )
    verdict, met = report(goals)
    print(verdict)
    return 1 if args.check_goals and not met else 0


if __name__ == "__main__":
    sys.exit(main())
