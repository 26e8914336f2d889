"""Issue 19: the load cells' second, independent measurement: the volume's weighing at the switch.

The adaptive controller weighs the volume below the gap up to its level switch in each learning
cycle (the drop from the switch's fall to the volume's emptying). That mass is ρ_b·V·Ψ_s, a fact
of geometry and bulk density that the flows (which go with d_eff²) do not move, so cells off scale
from the start, self-consistent in every flow they give, still weigh the wrong switch mass. The
bound is the nominal's [uncertainty] spread of ρ_b·V (1 ± 3σ, not below the draws' floor), one
weighing's error and the cells' noise (AdaptiveController._weighing_implausible).

The plant is the fault campaign's (``benchmarks/bench_faults.py``: rig A 160 mm, 3 s ramps, load
cells 0.5 kg noise, one switch at Ψ = 0.4), in simulated time, in process.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from benchmark_modules import load_benchmark

from pulsectl.analysis.truths import draw_truths, truth_values
from pulsectl.control.adaptive import WEIGHING_ERROR, AdaptiveController, NominalModel
from pulsectl.scenario.adapters import capacity_range, nominal_model
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
HORIZON_S = 900.0


bench = load_benchmark("bench_faults")


def truths(scenario, n):
    draws = draw_truths(scenario, 100)
    return [scenario.with_values(truth_values(draws, i)) for i in range(n)]


@pytest.fixture(scope="module")
def campaign():
    return load_scenario(bench.SCENARIO)


@pytest.fixture(scope="module")
def measured_volume(tmp_path_factory):
    """The campaign's plant with its volume below the gap measured to 5 % instead of guessed to 30 %."""
    text = bench.SCENARIO.read_text(encoding="utf-8").replace(
        'volume_below_gap = "30 %"', 'volume_below_gap = "5 %"'
    )
    assert 'volume_below_gap = "5 %"' in text
    path = tmp_path_factory.mktemp("measured") / "measured_volume.toml"
    path.write_text(text, encoding="utf-8")
    return load_scenario(path)


def test_the_capacity_range_is_three_sigma_of_the_spreads_and_not_below_the_floor(campaign, measured_volume):
    # Oracle by hand: V ± 30 % alone -> 1 ± 0.9, the low end raised to the floor 0.25; ± 5 % -> 0.85-1.15.
    assert capacity_range(campaign) == pytest.approx((0.25, 1.9))
    assert capacity_range(measured_volume) == pytest.approx((0.85, 1.15))


def test_the_weighing_bounds_are_the_switch_mass_widened_by_the_range_the_error_and_the_noise(campaign):
    nominal = nominal_model(campaign)
    low, high = AdaptiveController(nominal).weighing_bounds_kg()
    m_s = 0.4 * nominal.capacity_kg  # the switch's mass, ρ_b·V·Ψ_s on the nominal
    noise = 3.0 * math.hypot(0.5, 0.1 / math.sqrt(12.0))  # 3σ of one reading (noise and resolution)
    assert low == pytest.approx(0.25 * (1.0 - WEIGHING_ERROR) * m_s - noise)
    assert high == pytest.approx(1.9 * (1.0 + WEIGHING_ERROR) * m_s + noise)
    # Without spreads the controller's own initial uncertainty (0.3) gives the range.
    bare = NominalModel(25.0, 3.0, 3.0, 30.0, 0.4, np.array([0.0, 25.0]), np.array([0.0, 1.8]), (0.4,))
    low, high = AdaptiveController(bare).weighing_bounds_kg()
    assert low == pytest.approx(0.1 * (1.0 - WEIGHING_ERROR) * 12.0 - 3.0 * 0.05)
    assert high == pytest.approx(1.9 * (1.0 + WEIGHING_ERROR) * 12.0 + 3.0 * 0.05)


def test_cells_at_three_times_scale_from_the_start_are_named_before_psi_max(campaign):
    # The campaign's truth 4: before, it learned a tripled volume and flow and peaked at Ψ 0.833
    # (healthy 0.649) with no alarm.
    truth = truths(campaign, 4)[3]
    r = bench.run_one(truth, "adaptive", "load_cells:gain=3", 0.0, HORIZON_S)
    assert r["alarm"] == "load_cells_implausible", r["reason"]
    assert "weighed the volume" in r["reason"] and r["reason"].endswith("drive stopped")
    assert r["peak_psi"] <= r["psi_max"] and r["above_s"] == 0.0


@pytest.mark.parametrize("index", [0, 1, 2])
def test_half_scale_cells_from_the_start_are_named_where_the_volume_is_measured(measured_volume, index):
    truth = truths(measured_volume, index + 1)[index]
    r = bench.run_one(truth, "adaptive", "load_cells:gain=0.5", 0.0, HORIZON_S)
    assert r["alarm"] == "load_cells_implausible", r["reason"]
    assert "weighed the volume" in r["reason"]
    assert r["peak_psi"] <= r["psi_max"] and r["above_s"] == 0.0


def test_healthy_truths_weigh_inside_the_bounds(campaign, measured_volume):
    """No false alarm where the truths are drawn from the spreads the bound is made of (guard)."""
    for scenario in (campaign, measured_volume):
        for truth in truths(scenario, 6):
            r = bench.run_one(truth, "adaptive", None, 0.0, HORIZON_S)
            assert r["alarm"] == "none", r["reason"]
