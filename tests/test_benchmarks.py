"""Benchmark verdicts: each "met" or "NOT met" is decided from the number printed beside it, in one place."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from benchmark_modules import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = sorted((ROOT / "benchmarks").glob("bench_*.py"))


goals = load_benchmark("_goals")


def printed_value(line: str) -> float:
    return float(re.search(r": ([\d,.]+|inf)\D", line)[1].replace(",", ""))


@pytest.mark.parametrize(
    ("value", "limit", "higher", "digits", "met"),
    [
        (6.7, 10.0, True, 1, False),  # the line that once read "met" beside 6.7x
        (10.04, 10.0, True, 1, True),
        (9.96, 10.0, True, 1, True),  # printed as 10.0: judged as printed, not as 9.96
        (9.94, 10.0, True, 1, False),
        (2.0004, 2.0, False, 3, True),  # printed 2.000 <= 2
        (2.0006, 2.0, False, 3, False),  # printed 2.001 > 2
        (float("inf"), 1.0, True, 1, True),
    ],
)
def test_a_verdict_agrees_with_the_number_on_its_line(value, limit, higher, digits, met):
    goal = goals.Goal("g", value, limit, unit="x", digits=digits, higher_is_better=higher)
    line = goal.line()
    shown = printed_value(line)
    assert goal.met is met
    assert line.endswith(": met") is met and line.endswith(": NOT met") is not met
    assert (shown >= limit if higher else shown <= limit) is met


def test_report_is_met_only_when_every_goal_is():
    text, ok = goals.report([goals.Goal("a", 11.0, 10.0), goals.Goal("b", 3.0, 2.0, higher_is_better=False)])
    assert not ok and text.splitlines() == [
        "goal a: 11.0, needs >= 10: met",
        "goal b: 3.0, needs <= 2: NOT met",
    ]
    assert goals.report([]) == ("goals: none in these parts", True)


def test_paired_rounds_interleave_and_pair_by_round():
    """Round r of one contender is compared with round r of the other (the same load), and the order
    in which they run turns every round, so neither always runs first."""
    order: list[str] = []
    counts = {"a": 0, "b": 0}

    def contender(name: str, values: list[float]):
        def run() -> float:
            order.append(name)
            counts[name] += 1
            return values[counts[name] - 1]

        return run

    got = goals.paired_rounds({"a": contender("a", [4.0, 9.0, 2.0]), "b": contender("b", [2.0, 3.0, 1.0])}, 3)
    assert order == ["a", "b", "b", "a", "a", "b"]
    ratio = goals.paired_ratio(got["a"], got["b"])
    assert ratio.values == (2.0, 3.0, 2.0) and ratio.min == 2.0 and ratio.median == 2.0
    assert ratio.spread == 1.5
    # Taken apart, the mins would give min(a)/min(b) = 2.0 but from rounds run under other loads.
    assert "spread 1.50x (n=3)" in ratio.text("x", 1)


@pytest.mark.parametrize("path", BENCHMARKS, ids=lambda p: p.name)
def test_no_benchmark_words_a_verdict_of_its_own(path):
    """Every verdict goes through _goals.Goal: no script spells "met" itself."""
    source = path.read_text(encoding="utf-8")
    assert "Goal(" in source
    assert not re.search(r"""["'](NOT )?met["']""", source)


#: Each benchmark the README cites, on a case small enough for the suite: does it still run?
#: (bench_can.py crashed for a whole round, since ControllerStatus gained a signal, and nothing ran
#: it.) Figures and verdicts of such small cases mean nothing; a run must end, print its goal lines
#: and no traceback.
SMALL_RUNS = {
    "bench_eq14.py": ["--n", "2000", "--sample", "20", "--repeat", "1"],
    "bench_plant.py": ["--repeat", "1"],
    "bench_can.py": ["--parts", "ac", "--n", "2000", "--repeat", "1", "--sim-seconds", "5"],
    "bench_can_loop.py": ["--repeat", "1"],
    "bench_memory.py": ["--intervals", "1"],
    "bench_tune.py": ["--grid", "3", "--plant-sample", "2", "--plant-pool", "2", "--repeat", "1"],
    "bench_calibrate.py": ["--rows", "5"],
    "bench_calibrate_coverage.py": ["--quick", "--workers", "1"],
    "bench_calibrate_memory.py": ["--rows", "1e4"],
    "bench_adaptive.py": ["--truths", "2", "--horizon", "200", "--workers", "1"],
    "bench_faults.py": ["--quick", "--workers", "1"],
    "bench_fmu.py": ["--span", "20", "--steps", "0.01", "1"],
    "bench_startup.py": ["--rounds", "1"],
    "bench_truths.py": ["--sizes", "2,4", "--pool-size", "4", "--rounds", "1"],
    "bench_run.py": [
        "--rounds",
        "1",
        "--scenario",
        "rig_a_gap160.toml",
        "--scenario",
        "rig_a_gap160_truth.toml",
    ],
}


def test_every_benchmark_has_a_small_run():
    assert sorted(SMALL_RUNS) == sorted(p.name for p in BENCHMARKS)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SMALL_RUNS))
def test_each_benchmark_runs_on_a_small_case(name):
    import subprocess

    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / name), *SMALL_RUNS[name]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0 and "Traceback" not in output, output[-2000:]
    assert "goal" in result.stdout, result.stdout[-2000:]
