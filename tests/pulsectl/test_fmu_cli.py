"""``pulsectl fmu``: the FMU written whole, the input file FMPy reads, one-line errors, nothing half-made."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pulsectl.cli import main

pytest.importorskip("pythonfmu")

ROOT = Path(__file__).resolve().parents[2]
RIG_A = str(ROOT / "scenarios" / "rig_a_gap160.toml")


def test_builds_the_fmu_and_the_runs_input_file(tmp_path, capsys):
    """The FMU and the in-process run's commands as an FMPy input file: a start every t_op + t_idle,
    as many as the run's cycles (its summary), the last row at the run's end."""
    from fmpy.util import read_csv
    from fmpy.validation import validate_fmu

    from pulsectl.scenario.load import load_scenario
    from pulsectl.simulation.run import Simulation

    fmu, signal = tmp_path / "out" / "rig_a.fmu", tmp_path / "in.csv"
    assert main(["fmu", RIG_A, "-o", str(fmu), "--input-csv", str(signal)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {fmu}" in out and "FMI 2.0 co-simulation" in out
    assert validate_fmu(str(fmu)) == []
    rows = read_csv(signal)
    assert rows.dtype.names == ("time", "drive.run", "drive.frequency_setpoint", "drive.fault_reset")
    summary = Simulation(load_scenario(RIG_A)).run().summary
    run = rows["drive.run"].astype(bool)
    starts = rows["time"][1:][np.diff(run.astype(int)) == 1]
    assert len(starts) + int(run[0]) == summary["cycles"]
    period = summary["t_op_s"] + summary["t_idle_s"]
    np.testing.assert_allclose(np.diff(starts), period, rtol=1e-9)
    assert rows["time"][-1] == pytest.approx(summary["duration_s"], rel=1e-12)
    assert not list(tmp_path.glob("**/.*.tmp"))


def test_default_name_is_the_scenarios(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["fmu", RIG_A]) == 0
    assert (tmp_path / "pulsectl_rig_a_gap160.fmu").is_file()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fmu", "no/such.toml"], r"no/such.toml: cannot read the scenario file"),
        (["fmu", RIG_A, "-o", "plant.zip"], r"-o plant.zip: an FMU file name must end in .fmu"),
        (["fmu", RIG_A, "--input-csv", ""], r"--input-csv must name a file"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys, argv, message):
    import re

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(message, err), err
    assert not list(tmp_path.iterdir())


def test_a_bad_scenario_is_the_loaders_message(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(RIG_A).read_text(encoding="utf-8").replace('"160 mm"', '"400 mm"'), encoding="utf-8")
    assert main(["fmu", str(bad), "-o", str(tmp_path / "bad.fmu")]) == 2
    err = capsys.readouterr().err
    assert "[hopper] gap_width must be < diameter/2 = 300 mm, got 400 mm" in err
    assert not (tmp_path / "bad.fmu").exists()


def test_without_pythonfmu_the_error_says_what_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pythonfmu", None)  # import pythonfmu raises ImportError
    assert main(["fmu", RIG_A, "-o", str(tmp_path / "x.fmu")]) == 2
    assert "pip install 'pulsectl[fmu]'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
