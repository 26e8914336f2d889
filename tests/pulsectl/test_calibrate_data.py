"""``pulsectl calibrate`` on bad data files: one line naming file, line, column and rule; exit 2.

Oracles: the physical rules of each column (flows, times and masses >= 0, cycle times > 0,
Ψ in [0, 1], finite, a plausible magnitude for the unit), the file's own line numbers, and the
CSV itself (a byte-order mark, a column named twice).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from pulsectl.analysis import calibration as cal
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
STEADY = "gap_width_m,frequency_hz,amplitude_m,outlet_mass_flow_kg_s\n"
TRACE = "t_s,load_cell_mass_kg,level_psi\n"
CYCLES = "gap_width_m,t_op_s,t_idle_s\n"


def run(tmp_path: Path, text: str, capsys, fit: str = "powder.permeation_size") -> str:
    path = tmp_path / "data.csv"
    path.write_bytes(text.encode("utf-8"))
    assert main(["calibrate", str(RIG_A), "--data", str(path), "--fit", fit]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            STEADY + "0.1,25,0.001,1.0\n0.12,25,0.001,-0.5\n",
            r"line 3 column outlet_mass_flow_kg_s must be >= 0",
        ),
        (CYCLES + "0.16,20,60\n0.2,0,50\n", r"line 3 column t_op_s must be > 0 \(cycle time in s\), got 0"),
        (CYCLES + "0.16,20,-60\n", r"line 2 column t_idle_s must be > 0"),
        (TRACE + "0,1800,0.5\n1,-30,0.5\n", r"line 3 column load_cell_mass_kg must be >= -5 \(mass in kg\)"),
        (TRACE + "0,1800,0.5\n1,1799,5\n", r"line 3 column level_psi must be in \[0, 1\] \(level Ψ\), got 5"),
        (TRACE + "0,1800,0.5\n1,1e308,0.5\n", r"line 3 column load_cell_mass_kg must be at most 1e\+06 kg"),
        (TRACE + "0,1800,0.5\n1,0_8,0.5\n", r'line 3 column load_cell_mass_kg must be a number, got "0_8"'),
        (TRACE + "0,1800,0.5\n1,nan,0.5\n", r"line 3 column load_cell_mass_kg must be finite"),
        (
            STEADY + "160,25,0.001,1.0\n",
            r"line 2 column gap_width_m must be at most 10 m \(a plausible width",
        ),
        # Comment lines count: the line named is the file's own.
        ("# made by hand\n" + TRACE + "# a note\n0,1800,0.5\n1,1800,-0.1\n", r"line 5 column level_psi"),
        (TRACE + "0,1800,0.5\n0,1799,0.5\n", r"line 3 column t_s must start at >= 0 s and increase strictly"),
        (
            "t_s,load_cell_mass_kg,t_s\n0,1800,0\n",
            r"line 1: column t_s is named twice \(columns 1 and 3\)",
        ),
    ],
)
def test_a_bad_file_is_one_line_naming_line_column_and_rule(tmp_path, capsys, text, message):
    err = run(tmp_path, text, capsys)
    assert re.search(message, err), err
    assert "data.csv" in err


def test_a_utf8_byte_order_mark_is_read(tmp_path):
    """A BOM before the header (Excel's "CSV UTF-8") is not part of the first column's name."""
    rig_a = load_scenario(RIG_A)
    plain = tmp_path / "plain.csv"
    bom = tmp_path / "bom.csv"
    text = STEADY + "0.1,25,0.001,1.0\n0.2,25,0.001,1.5\n"
    plain.write_text(text, encoding="utf-8")
    bom.write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    a, b = cal.read_data(plain, rig_a), cal.read_data(bom, rig_a)
    assert a.kind == b.kind == "steady_flows"
    assert a.columns.keys() == b.columns.keys()
    for k in a.columns:
        np.testing.assert_array_equal(a.columns[k], b.columns[k])


@pytest.mark.parametrize("blob", [b"\x00\xff\xfe binary", b't_s,load_cell_mass_kg\n0,"1\n', b""])
def test_no_file_gives_a_traceback(tmp_path, capsys, blob):
    path = tmp_path / "odd.csv"
    path.write_bytes(blob)
    assert (
        main(["calibrate", str(RIG_A), "--data", str(path), "--fit", "powder.permeation_size"]) == EXIT_ERROR
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "odd.csv" in err, err


def test_rows_beyond_one_chunk_name_their_own_line(tmp_path, capsys, monkeypatch):
    """The reader holds one chunk at a time; a fault in a later chunk still names its line."""
    monkeypatch.setattr(cal.data, "CHUNK_BYTES", 20)
    rows = [f"{i},{1800 - i}" for i in range(10)]
    rows[7] = "7,-100"
    err = run(tmp_path, "t_s,load_cell_mass_kg\n" + "\n".join(rows) + "\n", capsys)
    assert "line 9 column load_cell_mass_kg must be >= -5" in err
