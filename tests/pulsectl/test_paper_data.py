"""The paper's data as shipped files (scenarios/data/paper): each read as its kind, as its header says.

Oracles: Table 1 of Tomas & Kache 2012 (the installed gaps of each rig), Eq. 30 solved by hand
for the gap width at the bridging thresholds the text gives (0.08 m², 0.15 m²), the ranges of the
full-scale tests (20-30 s, 40-80 s), and the hypothetical reading 20-25 mm/s of Fig. 6 that its
header marks as such: one datum, one row.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from tolerances import assert_close, assert_printed, assert_text_close, fitted

from pulsectl.analysis import calibration as cal
from pulsectl.cli import main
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


def test_the_fig6_reading_of_rig_a_is_one_hypothetical_datum():
    """The text gives no point of Fig. 6: the file says so and holds the reading once, not per gap."""
    path = PAPER / "rig_a_fig6_gap_velocity.csv"
    header = path.read_text(encoding="utf-8")
    assert "HYPOTHETICAL READING" in header and "NOT A NUMBER OF THE PAPER'S TEXT" in header
    ds = cal.read_data(path, load_scenario(RIGS["a"][0]))
    assert ds.n == 1
    b = ds.columns["gap_width_m"]
    assert_allclose(math.pi * (0.6 * b - b**2), [0.2212], atol=5e-5)  # the 160 mm gap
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


# --------------------------------------------------------------------------- §6 of docs/validation.md


@pytest.fixture(scope="module")
def section(tmp_path_factory):
    from pulsectl.report.paper_fit import section_paper_calibration

    out = tmp_path_factory.mktemp("docs")
    return out, section_paper_calibration(ROOT / "scenarios", out)


#: A header line of a calibrated scenario: "# powder.permeation_size = 8.88403e-05 m ± 3.78e-06 m (was ...)".
FITTED_LINE = re.compile(r"# (\w+)\.(\w+) = \S+ ?\S* ± (\S+)")


def _number(value):
    """The number of a TOML value: itself, or the number of a quantity string "8.88e-05 m"."""
    return float(value.split()[0]) if isinstance(value, str) else value


def test_the_shipped_calibrated_scenario_is_what_the_report_writes_now(section):
    """§6's text is compared with docs/validation.md in test_report.py; its scenario file here.

    Parsed and compared as numbers: the fitted values within a thousandth of the standard error
    their header gives (:func:`tolerances.fitted`; the least-squares fit moves them by ~1e-11
    relative between CPUs), every other value exactly (copied from rig A's scenario), the header's
    words exactly and its numbers to their printed digits.
    """
    out, _ = section
    fresh_text = (out / "calibration" / "rig_a_paper.toml").read_text(encoding="utf-8")
    shipped_text = (ROOT / "docs" / "calibration" / "rig_a_paper.toml").read_text(encoding="utf-8")
    header = [line for line in shipped_text.splitlines() if line.startswith("#")]
    assert_text_close(
        "\n".join(line for line in fresh_text.splitlines() if line.startswith("#")), "\n".join(header)
    )
    std_errors = {(m[1], m[2]): _number(m[3]) for m in map(FITTED_LINE.match, header) if m}
    assert len(std_errors) == 2, header  # d_eff and k_inf; the volume held at the frustum (§6)
    fresh, shipped = tomllib.loads(fresh_text), tomllib.loads(shipped_text)
    assert fresh.keys() == shipped.keys()
    for name, table in shipped.items():
        if not isinstance(table, dict):
            assert fresh[name] == table, name
            continue
        assert fresh[name].keys() == table.keys(), name
        for key, value in table.items():
            if (name, key) not in std_errors:
                assert fresh[name][key] == value, f"[{name}] {key}"
                continue
            unit = (v.split()[1:] if isinstance(v, str) else [] for v in (fresh[name][key], value))
            assert next(unit) == next(unit), f"[{name}] {key}: another unit"
            assert_close(
                _number(fresh[name][key]), _number(value), fitted(std_errors[name, key]), f"[{name}] {key}"
            )


def test_the_frustum_contradiction_numbers_by_hand(section):
    """§7, conditional on the reading: ṁ_II = ρ_b·A·v, t_idle = Ψ_max·V/(A·v) at the ends of 20-25 mm/s
    on the 160 mm gap's 0.22117 m² (Eqs. 30, 34); and V = A·v/(Ψ(1/t_op + 1/t_idle)), pulsed."""
    _, text = section
    section_7 = text.split("## 7. If Fig. 6's points were 20-25 mm/s, then ...", 1)[1]
    r, h = 0.3, 0.1365
    frustum = math.pi * ((r - h) / math.tan(math.radians(30))) / 3 * (r * r + r * h + h * h)
    area = math.pi * (0.6 * 0.16 - 0.16**2)
    low, high = area * 0.020, area * 0.025  # A_gap·v, m³/s
    # By hand, so to the printed digits (tolerances.assert_printed), not as text.
    assert_printed(section_7, "ρ_b·A_gap·v = {:.2f}-{:.2f} kg/s", 751 * low, 751 * high)
    shortest, longest = 0.8 * frustum / high, 0.8 * frustum / low
    assert_printed(section_7, "= {:.1f}-{:.1f} s on the frustum ({:.4f} m³)", shortest, longest, frustum)
    assert_printed(section_7, "V ≥ {:.4f} m³", low / (0.8 * (1 / 20 + 1 / 40)))
    cone = math.pi * (r / math.tan(math.radians(30))) / 3 * r * r
    assert_printed(section_7, "whole cone ({:.4f} m³)", cone)
    # Nothing before §7 uses the reading.
    before = text.split("## 7.", 1)[0]
    assert "rig_a_fig6_gap_velocity.csv" not in before and "20-25 mm/s" not in before


def test_the_text_data_cannot_tell_the_volume_from_d_eff_and_the_frustum_fit_is_inside_the_ranges(section):
    """On pulse times alone t_op/t_idle = 1/(ṁ_I/ṁ_II − 1) does not move with d_eff (laminar: both
    velocities ∝ d_eff²) and both times scale as V/d_eff²: the free fit's correlation is 1. With the
    frustum held, the written scenario's Eqs. 33-34 times lie in the measured 20-30 s and 40-80 s, and
    rig B on its own frustum follows by Eq. 34 with the same ṁ_II: t_idle,B = t_idle,A·V_B/V_A."""
    from pulsectl.scenario.adapters import design_scenario

    out, text = section
    # calibrate names the degenerate pair itself (issue 20) and holds d_eff, so no correlation to give.
    assert "names them one combination, V with ṁ_II from cycle times alone, and holds d_eff" in text
    assert "(identifiable: no)" in text
    fitted = load_scenario(out / "calibration" / "rig_a_paper.toml")
    a = design_scenario(fitted)
    assert_allclose(fitted.hopper.hopper_volume_m3, 0.04436, atol=1e-5)  # the frustum, not fitted
    assert f"| `powder.permeation_size` | 33.0 µm | {fitted.powder.permeation_size_m * 1e6:.1f} µm ±" in text
    assert 20.0 <= a.t_op_s <= 30.0 and 40.0 <= a.t_idle_s <= 80.0
    r, h = 0.65, 0.1365
    frustum_b = math.pi * ((r - h) / math.tan(math.radians(30))) / 3 * (r * r + r * h + h * h)
    t_idle_b = a.t_idle_s * frustum_b / fitted.hopper.hopper_volume_m3
    assert f"rig A's d_eff gives t_idle {t_idle_b:.0f} s" in text


def test_the_worked_example_of_scenarios_readme_is_what_the_command_prints(capsys, monkeypatch):
    """The paper example's lines in scenarios/README.md, "Calibrating", are the command's own output."""
    readme = (ROOT / "scenarios" / "README.md").read_text(encoding="utf-8")
    block = readme.split("### The paper's data", 1)[1].split("    $ pulsectl calibrate", 1)[1]
    lines = block.split("\n    ...\n", 1)[0].splitlines()
    first = next(i for i, line in enumerate(lines) if line.endswith("model evaluations"))
    shown = [line[4:] for line in lines[first:] if line.strip()]
    assert len(shown) == 5
    names = ("cycle_times", "bridging")
    data = [arg for n in names for arg in ("--data", f"scenarios/data/paper/rig_a_{n}.csv")]
    fit = "powder.permeation_size,vibration.k_inf"
    monkeypatch.chdir(ROOT)  # the README's paths are relative to the checkout
    assert main(["calibrate", "scenarios/rig_a_gap160.toml", *data, "--fit", fit, "--no-progress"]) == 0
    out = [line.rstrip() for line in capsys.readouterr().out.splitlines()]
    for line in shown:
        assert line.rstrip() in out, line


def test_t_idle_times_gap_flow_is_psi_max_v_in_region_ii_and_less_where_the_gap_limits():
    """Eqs. 27, 34: t_idle·A_gap·v = Ψ_max·V exactly where the outlet limits, whatever d_eff and ε."""
    from pulsectl.report.paper_fit import (
        IDENTITY_GAPS_M,
        IDENTITY_POROSITIES,
        IDENTITY_SIZES_M,
        identity_check,
    )

    rig_a = load_scenario(RIGS["a"][0])
    points, worst = identity_check(rig_a, np.array(IDENTITY_GAPS_M))
    assert points == 3 * len(IDENTITY_SIZES_M) * len(IDENTITY_POROSITIES) and worst < 1e-12
    # A gap narrow enough to limit (region I): the outlet passes more, so t_idle is shorter.
    f = cal.row_model(rig_a, {"gap_width_m": np.array([0.050])})
    assert f["gap_mass_flow_kg_s"][0] < f["outlet_mass_flow_kg_s"][0]
    area = math.pi * (0.6 * 0.050 - 0.050**2)
    ratio = f["t_idle_s"][0] * area * f["gap_velocity_m_s"][0] / (0.8 * rig_a.hopper.hopper_volume_m3)
    assert 0 < ratio < 1
