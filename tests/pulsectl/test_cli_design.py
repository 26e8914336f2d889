"""``pulsectl design``: the table, the JSON contract of issue 2, and clean one-line errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from pulsectl.cli import EXIT_ERROR, main

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"

BOTTLENECK_KEYS = {"b_min_m", "velocity_m_s", "mass_flow_kg_s", "area_m2", "t76_s"}
TOP_KEYS = {
    "gap",
    "outlet",
    "b_min_rest",
    "peak_velocity_m_s",
    "hopper_volume_m3",
    "limiting",
    "t_op_s",
    "t_idle_s",
    "duty_cycle",
    "mean_throughput_kg_s",
    "silo_discharge_time_s",
}


def run_json(capsys, path: Path) -> dict:
    assert main(["design", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_has_the_contract_keys_in_si(capsys):
    out = run_json(capsys, RIG_A_160)
    assert TOP_KEYS <= out.keys()
    assert BOTTLENECK_KEYS <= out["gap"].keys() and BOTTLENECK_KEYS <= out["outlet"].keys()
    assert set(out["b_min_rest"]) == {"wedge_m", "cone_m"}
    # docs/model.md §7, rig A 160 mm at 25 Hz x 1 mm: t_op ≈ 19.6 s, t_idle ≈ 60 s, outlet-limited.
    assert out["limiting"] == "outlet"
    assert_allclose(out["t_op_s"], 19.6, atol=0.05)
    assert_allclose(out["t_idle_s"], 60.0, atol=0.5)
    assert_allclose(out["peak_velocity_m_s"], 2 * math.pi * 25 * 1e-3, rtol=1e-12)
    # Eq. 6 at rest, in metres: 452 mm and 903 mm in the paper (0.3 %).
    assert_allclose(out["b_min_rest"]["wedge_m"], 0.452, rtol=3e-3)
    assert_allclose(out["b_min_rest"]["cone_m"], 0.903, rtol=3e-3)
    # The schedule sustains ṁ_II; duty cycle t_op/(t_op + t_idle).
    assert_allclose(out["mean_throughput_kg_s"], out["outlet"]["mass_flow_kg_s"], rtol=1e-12)
    assert_allclose(out["duty_cycle"], out["t_op_s"] / (out["t_op_s"] + out["t_idle_s"]), rtol=1e-12)
    # Eq. 23 through the outlet for 2.5 m³ ≈ ρ_b·V/ṁ_II since t76 is a few ms.
    assert_allclose(out["silo_discharge_time_s"], 2.5 * 751 / out["outlet"]["mass_flow_kg_s"], rtol=1e-5)


def test_bridging_gap_gives_nulls_and_says_so(capsys):
    path = ROOT / "scenarios" / "rig_a_gap40.toml"
    out = run_json(capsys, path)
    assert out["gap_bridges"] is True
    assert out["gap"]["t76_s"] is None and out["gap"]["mass_flow_kg_s"] == 0.0
    assert out["t_op_s"] is None and out["silo_discharge_time_s"] is None
    assert main(["design", str(path)]) == 0
    assert "THE GAP BRIDGES" in capsys.readouterr().out


def test_gap_limited_schedule_runs_continuously(capsys, tmp_path):
    """ṁ_I <= ṁ_II: t_op is null (the drive may run continuously), duty cycle 1."""
    text = RIG_A_160.read_text().replace('gap_width = "160 mm"', 'gap_width = "60 mm"')
    path = tmp_path / "narrow.toml"
    path.write_text(text)
    out = run_json(capsys, path)
    assert out["limiting"] == "gap"
    assert out["t_op_s"] is None and out["duty_cycle"] == 1.0
    assert 0.0 < out["gap"]["mass_flow_kg_s"] <= out["outlet"]["mass_flow_kg_s"]
    assert_allclose(out["mean_throughput_kg_s"], out["gap"]["mass_flow_kg_s"], rtol=1e-12)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (None, "No such file"),
        ("name = 1\n", "name"),
        ("[hopper\n", "invalid TOML"),
        ("[hopper]\ndiameter =\n", "invalid TOML: Invalid value (at line 2, column 11): diameter ="),
        # Not a key given twice (a key under one that holds a value): tomllib's words and the line only.
        ("[hopper]\nd = 1\nd.x = 2\n", "TOML: Cannot overwrite a value (at line 3, column 8): d.x = 2"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, text, match):
    path = tmp_path / "bad.toml"
    if text is not None:
        path.write_text(text)
    assert main(["design", str(path)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pulsectl: error: ")
    assert match in err and "bad.toml" in err
    assert "Traceback" not in err


def test_python_dash_m_runs_without_traceback(tmp_path):
    """``python -m pulsectl`` is the same command; a bad value exits 2 with one line on stderr."""
    bad = tmp_path / "wide_gap.toml"
    bad.write_text(RIG_A_160.read_text().replace('gap_width = "160 mm"', 'gap_width = "325 mm"'))
    proc = subprocess.run(
        [sys.executable, "-m", "pulsectl", "design", str(bad)], capture_output=True, text=True, check=False
    )
    assert proc.returncode == EXIT_ERROR
    assert proc.stderr.strip().endswith("got 325 mm") and proc.stderr.count("\n") == 1
    assert "gap_width" in proc.stderr and "wide_gap.toml" in proc.stderr


def test_a_key_written_twice_names_the_file_the_key_and_the_line(capsys, tmp_path):
    lines = (ROOT / "scenarios" / "rig_a_gap160.toml").read_text(encoding="utf-8").splitlines()
    first = next(n for n, line in enumerate(lines) if line.startswith("gap_width"))
    lines.insert(first + 2, 'gap_width = "170 mm"')  # two lines below the first, in [hopper]
    path = tmp_path / "twice.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert main(["design", str(path)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"pulsectl: error: {path}: invalid TOML: [hopper] gap_width is given twice")
    assert f"(at line {first + 3}, column " in err and err.rstrip().endswith(': gap_width = "170 mm"')
