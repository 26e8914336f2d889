"""``pulsectl simulate``: the four files, the summary, --until, errors, atomic writing, Ctrl-C and SIGTERM."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from plant_model.plant import TRACE_COLUMNS
from pulsectl.cli import EXIT_ERROR, EXIT_INTERRUPTED, main
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation import outputs
from pulsectl.simulation.run import simulate

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
FILES = ("trace.csv", "events.jsonl", "summary.json", "plot.png")
SUMMARY_KEYS = {
    "status",
    "initial_mass_kg",
    "discharged_kg",
    "silo_mass_kg",
    "hopper_mass_kg",
    "mass_balance_error_kg",
    "duration_s",
    "silo_empty_time_s",
    "mean_throughput_kg_s",
    "cycles",
    "max_psi",
    "time_above_psi_max_vibrating_s",
    "time_full_vibrating_s",
    "gap_bridged_time_s",
}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def run_cli(argv: list[str]) -> tuple[int, str]:
    """``main(argv)`` with its stdout captured (usable in a module-scoped fixture, unlike capsys)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(argv)
    return status, buf.getvalue()


@pytest.fixture(scope="module")
def rig_a_run(tmp_path_factory):
    """One full run of rig A 160 mm with --out and --json: (exit status, out dir, stdout)."""
    out = tmp_path_factory.mktemp("rig_a") / "nested" / "run"  # parents are made
    status, stdout = run_cli(["simulate", str(RIG_A_160), "--out", str(out), "--json", "--no-progress"])
    return status, out, stdout


def read_trace(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def test_the_four_files_exist_and_parse_back(rig_a_run):
    status, out, _ = rig_a_run
    assert status == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)  # and no temporary file left
    header, rows = read_trace(out / "trace.csv")
    assert header == list(TRACE_COLUMNS)
    # The same run in-process: one CSV row per trace row.
    result = simulate(load_scenario(RIG_A_160))
    assert len(rows) == len(result.trace["t_s"])
    assert {r["gap_bridged"] for r in rows} <= {"0", "1"} and {r["consolidated"] for r in rows} <= {"0", "1"}
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert events == json.loads(json.dumps(result.events))
    # Every event is a row at its instant (the trace also has a "start" row).
    assert len(events) == sum(1 for r in rows if r["event"] not in ("", "start"))
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= summary.keys()
    assert summary["status"] == "empty"
    assert (out / "plot.png").read_bytes()[:8] == PNG_SIGNATURE


def test_trace_mass_balance_closes_at_every_row(rig_a_run):
    _, out, _ = rig_a_run
    initial = json.loads((out / "summary.json").read_text())["initial_mass_kg"]
    _, rows = read_trace(out / "trace.csv")
    for row in rows:
        total = float(row["silo_mass_kg"]) + float(row["hopper_mass_kg"]) + float(row["discharged_kg"])
        assert_allclose(total, initial, rtol=1e-9, err_msg=f"row at t = {row['t_s']} s")
    assert float(rows[-1]["discharged_kg"]) == pytest.approx(initial, rel=1e-9)


def test_json_output_equals_summary_json(rig_a_run):
    _, out, stdout = rig_a_run
    assert json.loads(stdout) == json.loads((out / "summary.json").read_text())


def test_until_10_min_ends_with_status_until(capsys):
    assert main(["simulate", str(RIG_A_160), "--until", "10min", "--json", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "until"
    assert_allclose(summary["duration_s"], 600.0, rtol=1e-12)


def test_without_out_writes_nothing_and_prints_the_table(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", str(RIG_A_160), "--until", "10 min", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []
    assert re.search(r"^status +until: ", text, re.M)
    assert re.search(r"^max Ψ +0\.800 ", text, re.M)
    assert "files" not in text


@pytest.mark.parametrize(
    ("flag", "value", "match"),
    [
        ("--until", "abc", r"--until must be a time"),
        ("--until", "5", r"--until must be a time .* without a unit"),
        ("--until", "0 s", r"--until must be > 0 s"),
        ("--sample-interval", "1 mm", r"--sample-interval must be a time"),
    ],
)
def test_bad_time_option_is_one_line_and_exit_2(capsys, flag, value, match):
    assert main(["simulate", str(RIG_A_160), flag, value, "--no-progress"]) == EXIT_ERROR
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("pulsectl: error: ")
    assert re.search(match, lines[0])


def test_a_writer_that_fails_midway_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    """A second Ctrl-C while the CSV is half written: the old trace.csv stays whole, no temp file remains."""
    result = simulate(load_scenario(RIG_A_160), until_s=600.0)
    target = tmp_path / "trace.csv"
    target.write_text("old\n")
    real_rows = outputs._trace_rows

    def rows_then_interrupt(trace, columns):
        for i, row in enumerate(real_rows(trace, columns)):
            if i == 50:
                raise KeyboardInterrupt
            yield row

    monkeypatch.setattr(outputs, "_trace_rows", rows_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        outputs.write_trace_csv(target, result.trace, result.columns)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]


def test_a_failed_replace_leaves_no_file(tmp_path, monkeypatch):
    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(outputs.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        outputs.write_summary_json(tmp_path / "summary.json", {"status": "empty", "x": float("nan")})
    assert list(tmp_path.iterdir()) == []


def test_summary_json_writes_nan_and_inf_as_null(tmp_path):
    outputs.write_summary_json(tmp_path / "s.json", {"a": float("nan"), "b": [float("inf"), 1.5]})
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": None, "b": [None, 1.5]}


@pytest.fixture(scope="module")
def signalled_runs(tmp_path_factory):
    """Two long runs side by side, stopped by SIGINT and SIGTERM: {signal: (status, stdout, stderr, out)}.

    Rig A with 100 times the powder and 0.5 s samples takes several seconds of
    wall time if left alone; each process gets its signal 0.5 s after it logs
    (with -v) that the run has started, when its handlers are in place.
    """
    tmp = tmp_path_factory.mktemp("signalled")
    text = RIG_A_160.read_text()
    assert "[simulation]" not in text
    text = re.sub(r'(?m)^fill_volume = "[^"]*"', 'fill_volume = "250 m^3"', text)
    scenario = tmp / "long.toml"
    # 0.5 s samples: 0.05 s over the ~4e5 s to empty would be 8e6 rows, over the run budget.
    scenario.write_text(text + '\n[simulation]\nsample_interval = "0.5 s"\n')
    procs = {}
    try:
        for signum in (signal.SIGINT, signal.SIGTERM):
            out = tmp / signum.name
            procs[signum] = (
                subprocess.Popen(
                    [sys.executable, "-m", "pulsectl", "-v", "simulate", str(scenario), "--out", str(out)],
                    cwd=ROOT,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                ),
                out,
            )
        for proc, _ in procs.values():
            started = proc.stderr.readline()
            assert "simulating" in started, started
        time.sleep(0.5)
        results = {}
        for signum, (proc, _) in procs.items():
            assert proc.poll() is None, "the run ended before the signal; make the scenario longer"
            proc.send_signal(signum)
        for signum, (proc, out) in procs.items():
            stdout, stderr = proc.communicate(timeout=60)
            results[signum] = (proc.returncode, stdout, stderr, out)
    finally:
        for proc, _ in procs.values():
            proc.kill()
            proc.wait()
    return results


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_the_run_and_writes_every_file_whole(signalled_runs, signum):
    status, stdout, stderr, out = signalled_runs[signum]
    assert status == EXIT_INTERRUPTED, stderr
    assert re.search(r"^status +interrupted: ", stdout, re.M)
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    raw = (out / "trace.csv").read_text(encoding="utf-8")
    assert raw.endswith("\n")
    header, rows = read_trace(out / "trace.csv")
    assert header == list(TRACE_COLUMNS)
    assert rows and all(len(r) == len(TRACE_COLUMNS) and None not in r.values() for r in rows)
    for line in (out / "events.jsonl").read_text().splitlines():
        json.loads(line)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert 0.0 < summary["duration_s"] < summary["design"]["silo_discharge_time_s"]
    assert float(rows[-1]["t_s"]) == pytest.approx(summary["duration_s"], rel=1e-12)
    # Stopped at a sample tick, so the state is whole: the balance closes in the last row too.
    last = rows[-1]
    total = float(last["silo_mass_kg"]) + float(last["hopper_mass_kg"]) + float(last["discharged_kg"])
    assert_allclose(total, summary["initial_mass_kg"], rtol=1e-9)
    assert (out / "plot.png").read_bytes()[:8] == PNG_SIGNATURE
