"""The paper's data as shipped files (scenarios/data/paper): each read as its kind, as its header says.

Oracles: Table 1 of Tomas & Kache 2012 (the installed gaps of each rig), Eq. 30 solved by hand
for the gap width at the bridging thresholds the text gives (0.08 m², 0.15 m²), the ranges of the
full-scale tests (20-30 s, 40-80 s) and the reading 20-25 mm/s of Fig. 6 stated in the headers.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pulsectl.analysis import calibration as cal
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "data" / "paper"
RIGS = {
    "a": (ROOT / "scenarios" / "rig_a_gap160.toml", 0.600, [0.040, 0.090, 0.160, 0.170], 0.08),
    "b": (ROOT / "scenarios" / "rig_b_gap160_outlet273.toml", 1.300, [0.090, 0.160, 0.253, 0.325], 0.15),
}


def width_at_area(diameter_m: float, area_m2: float) -> float:
    """The smaller root of π(D·b − b²) = A (Eq. 30), by the quadratic formula."""
    return (diameter_m - math.sqrt(diameter_m**2 - 4.0 * area_m2 / math.pi)) / 2.0


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_each_paper_file_reads_as_its_kind_with_every_header_line_a_comment(rig):
    scenario = load_scenario(RIGS[rig][0])
    kinds = {}
    for path in sorted(PAPER.glob(f"rig_{rig}_*.csv")):
        text = path.read_text(encoding="utf-8").splitlines()
        assert text[0].startswith("# Tomas & Kache 2012")
        assert sum(line.startswith("#") for line in text) >= 5  # the reading is stated, not implied
        kinds[path.name] = cal.read_data(path, scenario).kind
    assert kinds == {
        f"rig_{rig}_bridging.csv": "bridging",
        f"rig_{rig}_cycle_times.csv": "cycle_times",
        f"rig_{rig}_fig6_gap_velocity.csv": "steady_flows",
    }


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_bridging_rows_are_the_texts_threshold_and_table_1s_gaps(rig):
    path, diameter, gaps, threshold = RIGS[rig]
    ds = cal.read_data(PAPER / f"rig_{rig}_bridging.csv", load_scenario(path))
    b, bridged, sigma = (ds.columns[c] for c in ("gap_width_m", "bridged", "gap_width_m_sigma"))
    # Two rows at the threshold width, one each way, so that their penalties balance there.
    assert_allclose(b[:2], width_at_area(diameter, threshold), atol=1e-5)
    assert sorted(bridged[:2]) == [0, 1]
    # σ is ±0.005 m² of area carried to width by dA/db = π(D − 2b).
    assert_allclose(sigma[:2], 0.005 / (math.pi * (diameter - 2 * b[0])), rtol=0.05)
    # The installed gaps: bridged exactly where Eq. 30 puts them below the threshold area.
    assert_allclose(b[2:], gaps)
    area = math.pi * (diameter * b[2:] - b[2:] ** 2)
    assert np.array_equal(bridged[2:] == 1, area < threshold)


def test_fig6_rows_of_rig_a_are_its_flowing_gaps_at_the_read_range():
    ds = cal.read_data(PAPER / "rig_a_fig6_gap_velocity.csv", load_scenario(RIGS["a"][0]))
    b = ds.columns["gap_width_m"]
    assert_allclose(math.pi * (0.6 * b - b**2), [0.1442, 0.2212, 0.2297], atol=5e-5)  # 0.14-0.23 m²
    v, s = ds.columns["gap_velocity_m_s"], ds.columns["gap_velocity_m_s_sigma"]
    assert_allclose(v - s, 0.020)  # the ends of 20-25 mm/s
    assert_allclose(v + s, 0.025)


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_cycle_times_are_the_measured_ranges_mid_point_and_half_range(rig):
    ds = cal.read_data(PAPER / f"rig_{rig}_cycle_times.csv", load_scenario(RIGS[rig][0]))
    c = ds.columns
    for name, (low, high) in (("t_op_s", (20.0, 30.0)), ("t_idle_s", (40.0, 80.0))):
        assert_allclose([c[name] - c[f"{name}_sigma"], c[name] + c[f"{name}_sigma"]], [[low], [high]])


def test_comment_lines_anywhere_are_skipped_even_with_commas(tmp_path):
    path = tmp_path / "flows.csv"
    path.write_text(
        "# a header comment, with commas, 1,2,3\n"
        "gap_width_m,frequency_hz,amplitude_m,gap_velocity_m_s\n"
        "  # an indented comment between rows, 4,5\n"
        "0.16,25,0.001,0.011\n",
        encoding="utf-8",
    )
    ds = cal.read_data(path, load_scenario(RIGS["a"][0]))
    assert ds.n == 1 and ds.columns["gap_velocity_m_s"][0] == 0.011
