"""``python -m pulsectl.report``: the validation report states the paper's numbers beside the model's.

Oracles: the paper's statements (b_min 452/903 mm, Fig. 6 thresholds 0.08/0.15 m²,
30/60 s against the measured 20-30/40-80 s) must stand in the report next to
the model's values computed independently here, the known tension of
docs/model.md §7.3 must be stated, and what rests on a reading the text does not
give must be kept apart (§7) and say so.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from tolerances import text_differences

from pulsectl.report.validation import build_report, main
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The report built from a copy of the scenarios elsewhere: it reads the folder it is given."""
    scenarios = tmp_path_factory.mktemp("elsewhere") / "my_scenarios"
    shutil.copytree(ROOT / "scenarios", scenarios)
    out = tmp_path_factory.mktemp("docs")
    path = build_report(out, fig6_points=25, scenarios=scenarios)
    return path, path.read_text(encoding="utf-8")


def test_report_and_figures_are_written(report):
    path, text = report
    figures = path.parent / "figures"
    for name in ("fig6_rigs.png", "pulsed_vs_continuous.png", "tune_rig_a_ramps3s.png"):
        assert (figures / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"(figures/{name})" in text
    assert not list(path.parent.glob(".*.tmp"))


def test_paper_statements_stand_beside_the_models_values(report):
    _, text = report
    d = design_scenario(load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml"))
    for paper in (
        "452 mm",
        "903 mm",
        "A_gap < 0.08 m² (A), < 0.15 m² (B)",
        "model 30 s; measured 20-30 s",
        "model 60 s; measured 40-80 s",
    ):
        assert paper in text
    assert f"{d.b_min_rest_wedge_m * 1e3:.0f} mm" in text and f"{d.b_min_rest_cone_m * 1e3:.0f} mm" in text
    assert (
        f"| 160 mm | 0.2212 | {d.gap.velocity_m_s * 1e3:.1f} | {d.t_op_s:.1f} s | {d.t_idle_s:.1f} s |"
        in text
    )
    assert "A_gap < 0.079 m²" in text  # Eq. 30 at b_gap = b_min 45.4 mm on D = 600 mm


def test_the_known_tension_is_stated_not_hidden(report):
    _, text = report
    assert "## 5. Known tension" in text
    assert "Rig B's idle times** (rests on assigning the measured ranges to rig B" in text
    assert "665 s (273 mm outlet), 438 s (323 mm)" in text
    assert "B, predicted, **does not agree** if the measured range is rig B's" in text
    assert "## 7. If Fig. 6's points were 20-25 mm/s, then ..." in text
    # The paper's own caveat on its flows is quoted.
    assert "the fit between calculated and real mass flow rates should be improved" in text


def test_pulsed_and_continuous_runs_of_the_same_silo(report):
    _, text = report
    names = (
        "pulsed, Eqs. 33-34",
        "continuous",
        "continuous, consolidation step model",
        "pulsed, consolidation step model",
    )
    rows = [line for line in text.splitlines() if any(line.startswith(f"| {n} |") for n in names)]
    assert len(rows) == 4
    stepped = next(r for r in rows if r.startswith("| continuous, consolidation step model |"))
    assert "| 0.446 |" not in stepped  # only the optional consolidation model lowers it
    pulsed = next(r for r in rows if r.startswith("| pulsed, Eqs. 33-34 |"))
    assert "| 0.446 |" in pulsed and "| 0.800 |" in pulsed


def test_main_reports_errors_in_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["--out", str(blocker)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_missing_scenarios_folder_is_one_line_naming_the_option(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert main(["--out", str(tmp_path / "docs"), "--scenarios", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "--scenarios must be a folder of scenario files" in err and str(missing) in err
    assert not (tmp_path / "docs").exists()


def test_outside_a_checkout_the_default_names_the_option(tmp_path, monkeypatch, capsys):
    """As after ``pip install .``: the package has no scenarios/ beside it."""
    import pulsectl.report.validation as report_module

    monkeypatch.setattr(report_module, "ROOT", tmp_path / "site-packages")
    assert main(["--out", str(tmp_path / "docs")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scenarios must be a folder" in err


def test_a_scenarios_folder_without_the_reports_files_names_the_file(tmp_path, capsys):
    (tmp_path / "scenarios").mkdir()
    assert main(["--out", str(tmp_path / "docs"), "--scenarios", str(tmp_path / "scenarios")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rig_a_gap40.toml" in err


def _row(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"| {start}"))


def test_fitted_numbers_are_not_called_agreement(report):
    """σ0 was fitted to b_min at rest, k_inf/v_c to rig A's threshold, d_eff to rig A's idle time."""
    _, text = report
    assert "**fitted**: σ0 = 814 Pa" in _row(text, "b_min at rest, annular gap")
    threshold = _row(text, "bridging threshold of Fig. 6")
    assert "A **fitted**" in threshold and "A agrees" not in threshold
    idle = _row(text, "idle time t_idle")
    assert "A **fitted**" in idle and "A agrees" not in idle


def test_t_op_below_the_range_is_laid_to_the_fit_on_a_model_value_not_to_the_text(report):
    """Measured 20-30 s; the model's 160/170 mm values, computed here, are below 20 s only because
    d_eff was set to the paper's model idle of 60 s: the row says so and names the text's interval."""
    _, text = report
    t_op = [
        design_scenario(load_scenario(ROOT / "scenarios" / f"rig_a_gap{g}.toml")).t_op_s for g in (160, 170)
    ]
    assert all(t < 20.0 for t in t_op)
    row = _row(text, "operation time t_op")
    assert f"160/170 mm give {t_op[0]:.1f} s/{t_op[1]:.1f} s, below the measured 20-30 s" in row
    assert "no disagreement follows from the text" in row and "A does not agree" not in row


def test_rows_for_t76_regime_mass_flow_limit_floor_and_the_primary_size(report):
    """t76 by hand: at 30 mm/s on the 90 mm gap, 0.030/(9.81·(1 − 45.38/90)) = 6.2 ms; t76·t_idle per
    m³ on rig A 0.8/(0.058535·9.81·(1 − 90.77/273)) = 2.09 s²/m³; Re = 1 at 30 mm/s: pores
    0.722·1.8e-5/(0.03·1.2) = 0.36 mm; the floor A_gap/A_outlet: 0.22117/0.058535 = 3.78."""
    _, text = report
    d = design_scenario(load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml"))
    t76 = _row(text, "incipient time t76")
    assert "tenths of a second to seconds" in t76 and f"outlet {d.outlet.t76_s * 1e3:.2f} ms" in t76
    assert "is kinematic" in t76 and "<= 6.2 ms" in t76 and "2.09 s²/m³ × V" in t76
    assert "because the permeation is laminar" not in text
    regime = _row(text, "permeation regime of Eq. 14")
    assert f"outlet Re {d.outlet.reynolds:.3f} (laminar)" in regime and "pores >= 0.36 mm" in regime
    limit = _row(text, "mass flow at rig A's θ = 30°")
    assert "θ_max,cone 23.4° < 30°: funnel flow at rest" in limit and "φ_e 58.5°" in limit
    assert "1162 mm against Eq. 6's 902 mm" in limit and "plane flow) not checked" in limit
    flows = _row(text, "flows behind 30/60 s")
    assert "A_gap/A_outlet = 3.78 (160 mm), 3.92 (170 mm) for any powder" in flows
    primary = _row(text, "d_eff = the primary size d50 = 2 µm")
    assert "does not agree" in primary


def test_the_committed_report_is_the_generated_one(report):
    """docs/validation.md is generated: every section that does not depend on the number of Fig. 6
    points (all but §2 and §5, built here with fewer) equals a fresh run's, figures aside."""
    _, text = report
    committed = (ROOT / "docs" / "validation.md").read_text(encoding="utf-8")

    def sections(t: str) -> dict[str, str]:
        head, *rest = t.split("\n## ")
        return {"head": head} | {part.split(".", 1)[0]: part for part in rest}

    fresh, kept = sections(text), sections(committed)
    assert fresh.keys() == kept.keys() == {"head", "1", "2", "3", "4", "5", "6", "7"}
    for name in ("head", "1", "3", "4", "6", "7"):
        # The words exactly, the numbers to their printed digits (a last digit may round either way
        # on another CPU: the fits and root finds behind them move by round-off).
        found = text_differences(fresh[name], kept[name])
        assert not found, (name, found)
