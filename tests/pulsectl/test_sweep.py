"""``pulsectl sweep``: --vary, the loader's errors, Fig. 6 regions, ``pulsectl design`` point by point.

Oracles: ``pulsectl design --json`` of a scenario file written with the swept
value (the user's path, not the sweep's), docs/model.md §7's numbers for rig A's
gaps (Table 1), Eq. 30 for A_gap, and Fig. 6's bridging threshold of rig A
(A_gap < 0.08 m²).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pulsectl.analysis.sweep import SweepError, parse_vary, sweep
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.errors import ScenarioError
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
WIDTHS_MM = (40, 90, 160, 170, 250)


@pytest.fixture(scope="module")
def rig_a():
    return load_scenario(RIG_A_160)


@pytest.fixture(scope="module")
def gap_sweep(rig_a):
    return sweep(rig_a, [parse_vary("hopper.gap_width=" + ",".join(f"{w} mm" for w in WIDTHS_MM))])


def design_json_of(tmp_path: Path, capsys, gap_mm: int) -> dict:
    text = RIG_A_160.read_text(encoding="utf-8").replace('gap_width = "160 mm"', f'gap_width = "{gap_mm} mm"')
    path = tmp_path / f"gap{gap_mm}.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["design", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def close(expected):
    """Floats to 1e-12 relative; strings, booleans and None exactly."""
    if isinstance(expected, float):
        return pytest.approx(expected, rel=1e-12)
    return expected


@pytest.mark.parametrize("k", range(len(WIDTHS_MM)))
def test_sweep_equals_pulsectl_design_point_by_point(gap_sweep, tmp_path, capsys, k):
    row = gap_sweep.rows[k]
    d = design_json_of(tmp_path, capsys, WIDTHS_MM[k])
    for name in ("gap", "outlet"):
        for key in ("width_m", "b_min_m", "velocity_m_s", "mass_flow_kg_s", "area_m2", "bridges"):
            assert row[f"{name}_{key}"] == close(d[name][key]), (name, key)
    for key in (
        "limiting",
        "t_op_s",
        "t_idle_s",
        "duty_cycle",
        "mean_throughput_kg_s",
        "silo_discharge_time_s",
    ):
        assert row[key] == close(d[key]), key


def test_validation_md_numbers_of_rig_a_gaps(gap_sweep):
    """docs/model.md §7.1: 40 mm bridges; 90 mm 7.5 mm/s, t_op ≈ 72 s; 160 mm 10.9 mm/s, 19.6 s;
    170 mm 11.1 mm/s, 18.1 s."""
    by_mm = dict(zip(WIDTHS_MM, gap_sweep.rows, strict=True))
    assert by_mm[40]["region"] == "bridging" and by_mm[40]["gap_velocity_m_s"] == 0.0
    for mm, v, t_op in ((90, 7.5e-3, 72.0), (160, 10.9e-3, 19.6), (170, 11.1e-3, 18.1)):
        assert by_mm[mm]["gap_velocity_m_s"] == pytest.approx(v, abs=0.06e-3)
        assert by_mm[mm]["t_op_s"] == pytest.approx(t_op, abs=0.6)
        assert by_mm[mm]["region"] == "II"
    assert by_mm[160]["t_idle_s"] == pytest.approx(60.0, abs=0.5)


def test_fig6_regions_and_the_realised_gap_velocity(rig_a):
    r = sweep(rig_a, [parse_vary("hopper.gap_width=40mm:290mm:26")])
    rows = r.rows
    regions = [row["region"] for row in rows]
    # Along A_gap: bridging first, then region I, then region II, never back.
    order = {"bridging": 0, "I": 1, "II": 2}
    assert [order[x] for x in regions] == sorted(order[x] for x in regions)
    assert set(regions) == {"bridging", "I", "II"}
    rho = rig_a.powder.bulk_density_kg_m3
    for row, w in zip(rows, r.variations[0].si, strict=True):
        assert row["gap_area_m2"] == pytest.approx(math.pi * (0.6 * w - w * w), rel=1e-12)  # Eq. 30
        m1, m2 = row["gap_mass_flow_kg_s"], row["outlet_mass_flow_kg_s"]
        if row["region"] == "II":
            assert row["realised_gap_velocity_m_s"] == pytest.approx(
                m2 / (rho * row["gap_area_m2"]), rel=1e-12
            )
        else:
            assert row["realised_gap_velocity_m_s"] == pytest.approx(row["gap_velocity_m_s"], rel=1e-12)
        assert (row["region"] == "I") == (0.0 < m1 <= m2)
    # Fig. 6: rig A bridges below A_gap = 0.08 m²; the model's threshold is the area at b_gap = b_min.
    b = rows[0]["gap_b_min_m"]
    threshold = math.pi * (0.6 * b - b * b)
    assert 0.075 < threshold < 0.08
    assert all((row["region"] == "bridging") == (row["gap_area_m2"] <= threshold) for row in rows)


def test_schedule_with_ramps_is_evaluated_at_every_point(rig_a):
    r = sweep(rig_a, [parse_vary("drive.ramp_up=0s:6s:3"), parse_vary("drive.ramp_down=0 s,3 s")])
    assert len(r.rows) == 6
    # The grid's first --vary varies slowest.
    assert [p for p in r.points] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    instant = r.rows[0]
    assert instant["schedule_max_psi"] == pytest.approx(0.8, rel=1e-9)
    assert instant["schedule_throughput_kg_s"] == pytest.approx(instant["outlet_mass_flow_kg_s"], rel=1e-9)
    slow_start = r.rows[4]  # 6 s ramp up: less fill per t_op, the outlet starves
    assert slow_start["schedule_max_psi"] < 0.8 and slow_start["schedule_throughput_kg_s"] < 0.446


def test_parse_vary_ranges_lists_and_units():
    v = parse_vary("hopper.gap_width=4cm:30cm:27")
    assert v.written[0] == "4 cm" and v.written[-1] == "30 cm" and v.unit == "m"
    assert_allclose(v.si[1], 0.05, rtol=1e-12)
    assert parse_vary("powder.porosity=0.70:0.74:3").si == (0.70, 0.72, 0.74)
    assert parse_vary("sensors.seed=1:3:3").written == (1, 2, 3)
    assert parse_vary("hopper.outlet_when_idle=keeps_flowing,bridges_below_b_min").si == (None, None)


@pytest.mark.parametrize(
    ("text", "error", "message"),
    [
        ("hopper.gap_width", SweepError, "--vary must be KEY=START:STOP:COUNT or KEY=V1,V2,..."),
        ("gap_width=1:2:3", SweepError, "give the section too"),
        ("hopper.gap_widht=40mm:50mm:2", ScenarioError, "did you mean gap_width"),
        (
            "hopper.gap_width=40:50:2",
            SweepError,
            'must be a length such as "160 mm", got "40" without a unit',
        ),
        ("hopper.gap_width=40mm:50mm:0", SweepError, r"COUNT must be in \[1, 1000000\]"),
        ("hopper.gap_width=40mm:50mm:x", SweepError, "COUNT must be an integer"),
        ("sensors.seed=1:2:3", SweepError, "gives non-integers"),
        ("control.mode=a:b:2", SweepError, "a range needs numbers or quantities"),
        ("sensors.level_switches=0.1,0.2", SweepError, "lists cannot be swept"),
        # A range without its count (a new user's first try) names the form, not the unit.
        ("hopper.gap_width=40mm:290mm", SweepError, r"a range is START:STOP:COUNT .* \(no COUNT\)"),
        ("hopper.gap_width=40mm:290mm:2:3", SweepError, r"\(4 parts\)"),
    ],
)
def test_parse_vary_errors(text, error, message):
    with pytest.raises(error, match=message):
        parse_vary(text)


def test_a_bad_point_gets_the_loaders_one_line_error_before_anything_runs(capsys):
    argv = ["sweep", str(RIG_A_160), "--vary", "hopper.gap_width=40mm:300mm:27"]
    assert main(argv) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "rig_a_gap160.toml with hopper.gap_width = 300 mm: [hopper] gap_width must be < diameter/2" in err


def test_sweep_command_writes_csv_fig6_and_json(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(RIG_A_160), "--vary", "hopper.gap_width=40mm:290mm:6", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "bridging" in text and "sweep of hopper.gap_width (6)" in text
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and rows[0]["hopper.gap_width"] == "40 mm"
    assert float(rows[1]["hopper.gap_width_m"]) == pytest.approx(0.09)
    assert rows[0]["region"] == "bridging" and rows[0]["t_op_s"] == ""
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "sweep.json").read_text())["columns"][0] == "hopper.gap_width"


def test_three_keys_give_a_table_but_no_plot(tmp_path, capsys):
    """No plot of three keys, and an earlier sweep's plot in the folder is removed: one run's set."""
    out = tmp_path / "s3"
    out.mkdir()
    (out / "sweep.png").write_bytes(b"an earlier sweep's plot")
    argv = [
        "sweep",
        str(RIG_A_160),
        "--out",
        str(out),
        "--vary",
        "powder.porosity=0.7,0.72",
        "--vary",
        "drive.frequency=20Hz,25Hz",
        "--vary",
        "control.psi_max=0.7,0.8",
        "--json",
    ]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["rows"]) == 8 and not (out / "sweep.png").exists()


def test_ctrl_c_keeps_the_points_done_and_only_this_sweeps_table(tmp_path, capsys, monkeypatch):
    """Ctrl-C after half the chunks: the table of the points done, whole; an earlier sweep's plot and
    JSON are not left beside it; one line naming what was kept; exit status 130."""
    import pulsectl.commands.sweep as sweep_command
    from pulsectl.analysis.parallel import SerialRunner

    class CtrlCAfter(SerialRunner):
        def map(self, fn, tasks, *, desc=None):
            def task(i, *args):
                if i >= len(tasks) // 2:
                    raise KeyboardInterrupt
                return fn(*args)

            return super().map(task, [(i, *t) for i, t in enumerate(tasks)], desc=desc)

    monkeypatch.setattr(sweep_command, "SerialRunner", CtrlCAfter)
    out = tmp_path / "sweep"
    out.mkdir()
    for name in ("sweep.png", "sweep.json"):
        (out / name).write_text("an earlier sweep's")
    argv = ["sweep", str(RIG_A_160), "--vary", "hopper.gap_width=40mm:290mm:8", "--out", str(out)]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert err == f"pulsectl: interrupted; wrote 4 of 8 points to {out / 'sweep.csv'}\n"
    assert sorted(p.name for p in out.iterdir()) == ["sweep.csv"]
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    done = [float(r["hopper.gap_width_m"]) for r in rows if r["region"]]
    assert done == pytest.approx(np.linspace(0.040, 0.290, 8)[:4], rel=1e-12)
