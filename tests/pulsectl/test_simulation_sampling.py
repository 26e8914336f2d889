"""A run whose rows nobody keeps takes no sample ticks (``simulate`` without ``--out``), same answer.

The sample ticks only evaluate the closed-form state at more instants: a run without them must
give the summary of a run with them, to the round-off of those extra evaluations (each split of
a closed-form interval moves the result by a few ulps; some 10^4 splits give well below 1e-9).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from pulsectl.simulation.run import MemoryRecorder, NullRecorder, Simulation

ROOT = Path(__file__).resolve().parents[2]


def numbers(summary: dict, prefix: str = "") -> dict[str, float]:
    out = {}
    for key, value in summary.items():
        if isinstance(value, dict):
            out.update(numbers(value, f"{prefix}{key}."))
        elif isinstance(value, float):
            out[f"{prefix}{key}"] = value
    return out


@pytest.mark.parametrize("name", ["rig_a_gap160.toml", "rig_a_gap160_ramps3s.toml"])
def test_no_recorder_takes_no_samples_and_gives_the_same_summary(name):
    from pulsectl.scenario.load import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / name)
    kept = Simulation(scenario, until_s=1200.0, sample_interval_s=1.0, recorder=MemoryRecorder()).run()
    bare = Simulation(scenario, until_s=1200.0, sample_interval_s=1.0, recorder=NullRecorder()).run()
    assert kept.rows > 1200 and bare.rows < kept.rows - 1100  # 1200 sample rows not made
    assert bare.trace is None and bare.summary["cycle_peak_psi"] == pytest.approx(
        kept.summary["cycle_peak_psi"], rel=1e-9
    )
    a, b = numbers(kept.summary), numbers(bare.summary)
    assert a.keys() == b.keys()
    for key in a:
        assert math.isclose(a[key], b[key], rel_tol=1e-9, abs_tol=1e-9), (key, a[key], b[key])
    assert (
        kept.summary["events"] == bare.summary["events"] and kept.summary["cycles"] == bare.summary["cycles"]
    )


def test_a_progress_report_ticks_without_rows(rig_a_160):
    seen: list[float] = []
    sim = Simulation(rig_a_160, until_s=600.0, recorder=NullRecorder())
    sim.on_progress = lambda now, horizon: seen.append(now)
    result = sim.run()
    assert seen and seen[-1] <= 600.0 and len(seen) >= 500  # a report every 1 s, as the rows would be
    plain = Simulation(rig_a_160, until_s=600.0, recorder=NullRecorder()).run()
    assert result.summary == plain.summary  # the ticks leave the plant alone
