"""``simulate --out``: one run's whole set or the earlier one, checked --out errors, streamed rows, stops.

The crash tests break a run at every file-system step it takes (counted, not
timed, so they are deterministic): SIGKILL in a forked child, and ENOSPC raised
in-process. After each, the out directory holds the earlier run's set whole or
the new one whole, and nothing of the run stays behind once the next run has
looked at the directory.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import gzip
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from golden_compare import GOLDEN, differences
from numpy.testing import assert_allclose

from plant_model.plant import TRACE_COLUMNS
from pulsectl.cli import EXIT_ERROR, EXIT_INTERRUPTED, main
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation import outputs
from pulsectl.simulation.outputs import OutputSet, plot_series
from pulsectl.simulation.run import CyclePeaks, Simulation, cycle_peaks, simulate

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
#: tests/golden holds rig A 160 mm's trace.csv, events.jsonl and summary as written before rows were
#: streamed (main at 2af7b71, `pulsectl simulate scenarios/rig_a_gap160.toml --out DIR` from the repository
#: root). They are compared to round-off (golden_compare): the plant's clamping of round-off below zero
#: (issue 8) moves masses by up to 1e-12 kg; anything of physical size would show.


def run_main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    return status, out.getvalue(), err.getvalue()


def files_of(directory: Path) -> dict[str, bytes] | None:
    if not directory.exists():
        return None
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


# -- item 7: the same bytes as before, streamed; bounded memory ------------------------------------------


@pytest.fixture(scope="module")
def rig_a_streamed(tmp_path_factory):
    """rig A 160 mm, whole run, --out from the repository root (the summary's source is then relative)."""
    out = tmp_path_factory.mktemp("golden") / "run"
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        status, _, err = run_main(
            ["simulate", "scenarios/rig_a_gap160.toml", "--out", str(out), "--no-progress"]
        )
    finally:
        os.chdir(cwd)
    assert status == 0, err
    return out


def _numbers(row: dict[str, str]) -> dict[str, object]:
    """A CSV row with its numbers as floats, to compare to round-off."""

    def number(text: str) -> object:
        try:
            return float(text)
        except ValueError:
            return text

    return {key: number(value) for key, value in row.items()}


def test_rig_a_160_files_are_the_in_memory_writer_of_before(rig_a_streamed):
    """The streamed files hold what the in-memory writer wrote: every row, column and event, to round-off."""
    with gzip.open(GOLDEN / "simulate_rig_a_gap160_trace.csv.gz", "rt", encoding="utf-8", newline="") as f:
        before = list(csv.DictReader(f))
    with open(rig_a_streamed / "trace.csv", newline="") as f:
        now = list(csv.DictReader(f))
    assert not differences([_numbers(row) for row in before], [_numbers(row) for row in now])
    with gzip.open(GOLDEN / "simulate_rig_a_gap160_events.jsonl.gz", "rt", encoding="utf-8") as f:
        events_before = [json.loads(line) for line in f]
    events_now = [json.loads(line) for line in (rig_a_streamed / "events.jsonl").read_text().splitlines()]
    assert not differences(events_before, events_now)
    golden = json.loads((GOLDEN / "simulate_rig_a_gap160.json").read_text(encoding="utf-8"))
    assert not differences(golden, json.loads((rig_a_streamed / "summary.json").read_text()))
    assert (rig_a_streamed / "summary.json").read_text().endswith("\n")


@pytest.mark.parametrize(
    ("label", "kwargs"),
    [
        ("schedule 0.1 s samples", {"until_s": 900.0, "sample_interval_s": 0.1}),
        ("until mid-cycle", {"until_s": 130.0}),
    ],
)
def test_streamed_files_equal_the_column_writer_and_the_offline_cycle_peaks(tmp_path, label, kwargs):
    """Streamed trace.csv equals the column-wise writer's of the in-memory trace; peaks equal cycle_peaks."""
    scenario = load_scenario(RIG_A_160)
    mem_sim = Simulation(scenario, **kwargs)
    in_memory = mem_sim.run()
    streamed = simulate(scenario, out_dir=tmp_path / "run", plot=False, **kwargs)
    assert streamed.trace is None and streamed.rows == len(in_memory.trace["t_s"])
    outputs.write_trace_csv(tmp_path / "columns.csv", in_memory.trace, in_memory.columns)
    assert (tmp_path / "run" / "trace.csv").read_bytes() == (tmp_path / "columns.csv").read_bytes()
    lines = (tmp_path / "run" / "events.jsonl").read_text().splitlines()
    assert [json.loads(x) for x in lines] == json.loads(json.dumps(in_memory.events))
    offline = cycle_peaks(in_memory.trace["t_s"], in_memory.trace["psi"], mem_sim.cycle_starts_s)
    assert len(offline) >= 2
    assert in_memory.summary["cycle_peak_psi"] == offline
    assert streamed.summary == in_memory.summary


def test_cycle_peaks_running_equals_offline_with_starts_registered_late():
    """Starts registered after rows of their own instant, two starts between rows, equal times: as offline."""
    rng = np.random.default_rng(20261215)
    for _ in range(200):
        n = int(rng.integers(1, 40))
        t = np.sort(rng.choice(np.arange(0.0, 12.0, 0.5), size=n))  # repeated instants are likely
        psi = rng.random(n)
        # Each start at a clock reading; registered at the moment the clock reaches it.
        starts_at = np.sort(rng.choice(np.arange(0.0, 13.0, 0.5), size=int(rng.integers(0, 6))))
        starts: list[float] = []
        running = CyclePeaks(starts)
        pending = list(starts_at)
        for i in range(n):
            # Some rows of an instant come before its start is registered, some after.
            while pending and (pending[0] < t[i] or (pending[0] == t[i] and rng.random() < 0.5)):
                starts.append(float(pending.pop(0)))
            running.add(float(t[i]), float(psi[i]), now_s=float(t[i]))
        starts.extend(float(s) for s in pending)
        assert running.result() == cycle_peaks(t, psi, starts)


def test_a_streamed_run_holds_no_rows_and_only_the_present_instant(tmp_path):
    """The invariant behind bounded memory: rows kept by plant and aggregates stay few, counted, not bytes."""
    scenario = load_scenario(RIG_A_160)
    held = []
    with OutputSet(tmp_path / "run") as out:
        sim = Simulation(scenario, until_s=600.0, sample_interval_s=0.05, recorder=out)
        add = sim.peaks.add

        def add_and_count(*args, **kwargs):
            add(*args, **kwargs)
            held.append(sim.peaks.waiting)

        sim.peaks.add = add_and_count
        result = sim.run()
        out.finish(result.summary, plot=False)
    assert result.rows > 12_000 and len(held) == result.rows
    assert sim.plant.rows == [] and sim.plant.events == []
    assert max(held) <= 4  # the rows of one instant: a sample, an edge and its command
    lines = (tmp_path / "run" / "trace.csv").read_text().count("\n")
    assert lines == result.rows + 1


@pytest.mark.parametrize("chunk_rows", [65_536, 997], ids=["one chunk", "many chunks"])
def test_the_decimated_plot_keeps_every_extreme_and_few_rows(tmp_path, monkeypatch, chunk_rows):
    scenario = load_scenario(RIG_A_160)
    result = simulate(scenario, until_s=1200.0, sample_interval_s=0.05)
    outputs.write_trace_csv(tmp_path / "t.csv", result.trace, result.columns)
    monkeypatch.setattr(outputs, "PLOT_BUCKETS", 100)
    monkeypatch.setattr(outputs, "_CHUNK_ROWS", chunk_rows)
    with (tmp_path / "t.csv").open(newline="") as f:
        import csv

        series = plot_series(csv.reader(f), rows=outputs.PLOT_EXACT_ROWS + 1, duration_s=1200.0)
    n = len(series["t_s"])
    assert n <= 12 * (100 + result.rows // chunk_rows + 1) < result.rows / 2
    assert np.all(np.diff(series["t_s"]) >= 0.0)
    # Ψ and the silo mass over every row; frequency and flows over the last row of each instant (as drawn).
    last = outputs._last_at_each_instant(np.asarray(result.trace["t_s"]))
    for name in ("psi", "silo_mass_kg", "frequency_hz", "gap_flow_kg_s", "outlet_flow_kg_s"):
        full = np.asarray(result.trace[name], dtype=float)
        if name not in ("psi", "silo_mass_kg"):
            full = full[last]
        assert series[name].max() == full.max() and series[name].min() == full.min(), name
    assert series["t_s"][0] == 0.0 and series["t_s"][-1] == result.trace["t_s"][-1]


# -- item 4: one run's files only, at every step of a crash ------------------------------------------------


OLD_ARGS = ["--until", "2min"]  # with plot.png
NEW_ARGS = ["--until", "3min", "--no-plot"]  # without: a stale plot.png would show


@pytest.fixture(scope="module")
def reference_sets(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("refs")
    sets = {}
    for label, extra in (("old", OLD_ARGS), ("new", NEW_ARGS)):
        status, _, err = run_main(
            ["simulate", str(RIG_A_160), "--out", str(tmp / label), "--no-progress", *extra]
        )
        assert status == 0, err
        sets[label] = files_of(tmp / label)
    assert "plot.png" in sets["old"] and "plot.png" not in sets["new"]
    return tmp, sets


class StepCounter:
    """Counts the file-system steps of a run and acts (kill, raise) at step ``at``."""

    def __init__(self, at: int, action) -> None:
        self.at, self.action, self.n = at, action, 0

    def step(self, what: str) -> None:
        self.n += 1
        if self.n == self.at:
            self.action(what)


def install_steps(monkeypatch, counter: StepCounter, *, rmtree: bool = True) -> None:
    """Wrap the calls by which a set is written, swapped and removed; of the writes, every 40th."""
    targets = [(os, "mkdir"), (os, "rename"), (os, "replace"), (os, "fsync"), (os, "unlink"), (os, "rmdir")]
    targets += [(os, "chmod")] + ([(shutil, "rmtree")] if rmtree else [])
    for owner, name in targets:
        real = getattr(owner, name)

        def wrapped(*args, _real=real, _name=name, **kwargs):
            counter.step(_name)
            return _real(*args, **kwargs)

        monkeypatch.setattr(owner, name, wrapped)
    real_open = open

    class CountedFile:
        """A file whose every 40th write is a step: rows and events are written as they are made."""

        def __init__(self, f) -> None:
            self._f, self._writes = f, 0

        def write(self, data):
            self._writes += 1
            if self._writes % 40 == 1:
                counter.step("write")
            return self._f.write(data)

        def __getattr__(self, name):
            return getattr(self._f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return self._f.__exit__(*exc)

    def counted_open(*args, **kwargs):
        return CountedFile(real_open(*args, **kwargs))

    monkeypatch.setattr(outputs, "open", counted_open, raising=False)


def count_steps(monkeypatch, out: Path) -> int:
    counter = StepCounter(0, lambda what: None)
    with monkeypatch.context() as m:
        install_steps(m, counter)
        status, _, err = run_main(["simulate", str(RIG_A_160), "--out", str(out), "--no-progress", *NEW_ARGS])
    assert status == 0, err
    return counter.n


def fresh_out(tmp: Path, reference: Path) -> Path:
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    shutil.copytree(reference, tmp / "out")
    return tmp / "out"


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_sigkill_at_every_step_leaves_the_old_or_the_new_set_whole(tmp_path, reference_sets, monkeypatch):
    refs, sets = reference_sets
    steps = count_steps(monkeypatch, fresh_out(tmp_path / "count", refs / "old"))
    assert steps >= 15
    seen = {"old": 0, "new": 0, "missing": 0}
    for k in range(1, steps + 1):
        out = fresh_out(tmp_path / "kill", refs / "old")
        pid = os.fork()
        if pid == 0:  # the child: die by SIGKILL at step k
            code = 3
            try:
                install_steps(monkeypatch, StepCounter(k, lambda what: os.kill(os.getpid(), signal.SIGKILL)))
                code = run_main(["simulate", str(RIG_A_160), "--out", str(out), "--no-progress", *NEW_ARGS])[
                    0
                ]
            finally:
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        state = files_of(out)
        if os.WIFSIGNALED(status):
            assert os.WTERMSIG(status) == signal.SIGKILL
            assert state in (sets["old"], sets["new"], None), f"step {k}: a mixed set {sorted(state or ())}"
        else:
            assert os.WEXITSTATUS(status) == 0 and state == sets["new"], f"step {k}"
        seen["missing" if state is None else "old" if state == sets["old"] else "new"] += 1
        # The next run on the same --out: rolls a half-done swap back, removes the killed run's leftovers.
        OutputSet(out).abort()
        assert files_of(out) in (sets["old"], sets["new"]), f"step {k}: not recovered"
        assert [p.name for p in out.parent.iterdir()] == ["out"], f"step {k}: leftovers"
    # The crash points cover writing, the window between the renames and the removal of the old set.
    assert seen["old"] > 0 and seen["new"] > 0 and seen["missing"] == 1, seen


def test_enospc_at_every_step_is_one_line_naming_out_and_keeps_the_old_set(
    tmp_path, reference_sets, monkeypatch
):
    refs, sets = reference_sets
    steps = count_steps(monkeypatch, fresh_out(tmp_path / "count", refs / "old"))
    failed = 0
    for k in range(1, steps + 1):
        out = fresh_out(tmp_path / "full", refs / "old")

        def no_space(what, out=out):
            hidden = str(out.parent / ".out.pulsectl-new.1.ab")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), hidden)

        with monkeypatch.context() as m:
            install_steps(m, StepCounter(k, no_space), rmtree=False)
            status, stdout, err = run_main(
                ["simulate", str(RIG_A_160), "--out", str(out), "--no-progress", *NEW_ARGS]
            )
        if status == 0:
            assert files_of(out) == sets["new"], f"step {k}"
        else:
            failed += 1
            assert status == EXIT_ERROR and stdout == "", f"step {k}"
            lines = err.splitlines()
            assert len(lines) == 1, f"step {k}: {err!r}"
            assert re.fullmatch(
                rf"pulsectl: error: --out {re.escape(str(out))}: cannot .+: No space left on device", lines[0]
            ), f"step {k}"
            assert ".pulsectl-" not in lines[0] and ".tmp" not in lines[0]
            assert files_of(out) == sets["old"], f"step {k}"
        OutputSet(out).abort()  # the next run on the same --out removes what an I/O error left
        assert [p.name for p in out.parent.iterdir()] == ["out"], f"step {k}: leftovers"
    assert failed >= steps // 2


# -- item 5: --out errors before the run, naming --out -----------------------------------------------------


@pytest.fixture
def no_run(monkeypatch):
    """Fail the test if a simulation starts: the error must come before the run."""

    def refuse(self):
        raise AssertionError("the run started")

    monkeypatch.setattr(Simulation, "run", refuse)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p.write_text("x") and p, r"--out {p}: is a file, not a directory"),
        (lambda p: (p.mkdir(), (p / "notes.txt").write_text("mine")) and p, r"--out {p}: holds 'notes.txt'"),
        (lambda p: (p.write_text("x"), p / "sub")[1], r"--out {p}: cannot make its parent directory: "),
    ],
    ids=["a file", "foreign files", "parent is a file"],
)
def test_bad_out_is_one_line_before_the_run(tmp_path, no_run, make, match):
    target = make(tmp_path / "o")
    status, stdout, err = run_main(["simulate", str(RIG_A_160), "--out", str(target), "--no-progress"])
    assert status == EXIT_ERROR and stdout == ""
    assert len(err.splitlines()) == 1
    assert re.match("pulsectl: error: " + match.format(p=re.escape(str(target))), err), err
    assert "Errno" not in err


def test_can_log_inside_out_is_refused(tmp_path, no_run):
    out = tmp_path / "run"
    argv = [
        "simulate",
        str(RIG_A_160),
        "--bus",
        "virtual",
        "--out",
        str(out),
        "--can-log",
        str(out / "a.blf"),
    ]
    status, _, err = run_main(argv)
    assert status == EXIT_ERROR
    assert re.fullmatch(
        r"pulsectl: error: --can-log .*a\.blf must not be inside --out .*run, which a run replaces\n", err
    )


def test_a_file_that_appears_in_out_during_the_run_is_kept(reference_sets, tmp_path, monkeypatch):
    refs, sets = reference_sets
    out = fresh_out(tmp_path, refs / "old")
    real_run = Simulation.run

    def run_and_drop_a_note(self):
        (out / "note.txt").write_text("mine")
        return real_run(self)

    monkeypatch.setattr(Simulation, "run", run_and_drop_a_note)
    status, _, _ = run_main(["simulate", str(RIG_A_160), "--out", str(out), "--no-progress", *NEW_ARGS])
    assert status == 0
    assert files_of(out) == {**sets["new"], "note.txt": b"mine"}


def test_empty_out_is_an_error(no_run):
    status, _, err = run_main(["simulate", str(RIG_A_160), "--out", "", "--no-progress"])
    assert status == EXIT_ERROR
    assert err == "pulsectl: error: --out must name a directory, got the empty string\n"


@pytest.mark.parametrize(
    ("code", "text"), [(errno.EROFS, "Read-only file system"), (errno.ENOSPC, "No space left on device")]
)
def test_read_only_or_full_out_is_found_by_the_probe_before_the_run(
    tmp_path, no_run, monkeypatch, code, text
):
    """A file system that refuses writes: found when the staging directory's probe is written."""
    real_open = open

    def refusing_open(path, mode="r", *args, **kwargs):
        if "w" in mode:
            raise OSError(code, os.strerror(code), str(path))  # names the hidden file, as the OS does
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(outputs, "open", refusing_open, raising=False)
    out = tmp_path / "runs" / "a"
    status, _, err = run_main(["simulate", str(RIG_A_160), "--out", str(out), "--no-progress"])
    assert status == EXIT_ERROR
    assert err == f"pulsectl: error: --out {out}: cannot write a file there: {text}\n"
    assert list((tmp_path / "runs").iterdir()) == []  # the staging directory is gone again


def test_no_plot_over_an_earlier_run_leaves_no_stale_plot(reference_sets, tmp_path):
    refs, sets = reference_sets
    out = fresh_out(tmp_path, refs / "old")
    status, _, _ = run_main(["simulate", str(RIG_A_160), "--out", str(out), "--no-progress", *NEW_ARGS])
    assert status == 0 and files_of(out) == sets["new"]


# -- item 6: signals within a second, also while the files are finished ------------------------------------


@pytest.fixture(scope="module")
def busy_runs(tmp_path_factory):
    """Two runs side by side that are slow per simulated second, stopped by SIGINT and SIGTERM.

    Ten times rig A's powder, 50 ms pulses and one sample per 100 h: before, a
    stop request waited for the first sample tick, which never comes, so the
    run went on for its whole discharge (minutes of wall time). Each process
    gets its signal 1 s after it logs that it runs.
    """
    tmp = tmp_path_factory.mktemp("busy")
    text = RIG_A_160.read_text()
    text = text.replace("psi_max = 0.8", 'psi_max = 0.8\nt_op = "50 ms"\nt_idle = "50 ms"', 1)
    text = re.sub(r'(?m)^fill_volume = "[^"]*"', 'fill_volume = "25 m^3"', text)
    scenario = tmp / "busy.toml"
    scenario.write_text(text + '\n[simulation]\nsample_interval = "100 h"\n')
    procs = {}
    try:
        for signum in (signal.SIGINT, signal.SIGTERM):
            out = tmp / signum.name
            argv = [
                sys.executable,
                "-m",
                "pulsectl",
                "-v",
                "simulate",
                str(scenario),
                "--out",
                str(out),
                "--json",
            ]
            procs[signum] = subprocess.Popen(
                argv,
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        for proc in procs.values():
            assert "simulating" in proc.stderr.readline()
        time.sleep(1.0)
        for signum, proc in procs.items():
            assert proc.poll() is None
            proc.send_signal(signum)
        results = {}
        for signum, proc in procs.items():
            stdout, stderr = proc.communicate(timeout=30)  # the hang bound
            results[signum] = (proc.returncode, stdout, stderr, tmp / signum.name)
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait()
    return results


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_run_slow_per_simulated_second_obeys_a_signal_at_once(busy_runs, signum):
    returncode, stdout, stderr, out = busy_runs[signum]
    assert returncode == EXIT_INTERRUPTED, stderr
    summary = json.loads(stdout)
    assert summary["status"] == "interrupted"
    assert 0.0 < summary["duration_s"] < summary["design"]["silo_discharge_time_s"]
    assert json.loads((out / "summary.json").read_text()) == summary
    assert sorted(p.name for p in out.iterdir()) == ["events.jsonl", "plot.png", "summary.json", "trace.csv"]
    rows = (out / "trace.csv").read_text().splitlines()
    assert len(rows) - 1 > summary["cycles"]  # every edge is a row
    last = dict(zip(TRACE_COLUMNS, rows[-1].split(","), strict=True))
    assert float(last["t_s"]) == summary["duration_s"]
    total = sum(float(last[k]) for k in ("silo_mass_kg", "hopper_mass_kg", "discharged_kg"))
    assert_allclose(total, summary["initial_mass_kg"], rtol=1e-9)


def _signal_self(real, *, before: bool):
    """``real`` with a SIGINT to this process before or after it."""

    def wrapped(*args, **kwargs):
        if before:
            os.kill(os.getpid(), signal.SIGINT)
        value = real(*args, **kwargs)
        if not before:
            os.kill(os.getpid(), signal.SIGINT)
        return value

    return wrapped


@pytest.mark.parametrize("where", ["after the run", "while plotting"])
def test_a_signal_while_the_files_are_finished_makes_the_run_interrupted(
    tmp_path, monkeypatch, where
):
    """Before, a signal after the simulation was dropped: exit 0 and status "empty" or "until"."""
    if where == "after the run":
        monkeypatch.setattr(Simulation, "run", _signal_self(Simulation.run, before=False))
    else:
        monkeypatch.setattr(outputs, "draw_plot", _signal_self(outputs.draw_plot, before=True))
    out = tmp_path / "out"
    status, stdout, err = run_main(
        ["simulate", str(RIG_A_160), "--until", "5min", "--out", str(out), "--json"]
    )
    assert status == EXIT_INTERRUPTED, err
    summary = json.loads(stdout)
    assert summary["status"] == "interrupted"
    assert json.loads((out / "summary.json").read_text()) == summary
    assert_allclose(summary["duration_s"], 300.0, rtol=1e-12)  # the run itself was complete
    # The plot, drawn for another status, is not part of the set.
    names = sorted(p.name for p in out.iterdir())
    assert names == ["events.jsonl", "summary.json", "trace.csv"]


def test_a_signal_after_the_run_without_out_still_exits_130(monkeypatch):
    monkeypatch.setattr(Simulation, "run", _signal_self(Simulation.run, before=False))
    status, stdout, _ = run_main(["simulate", str(RIG_A_160), "--until", "5min", "--json"])
    assert status == EXIT_INTERRUPTED
    assert json.loads(stdout)["status"] == "interrupted"


def test_a_second_signal_stops_at_once_and_keeps_the_old_set(
    reference_sets, tmp_path, monkeypatch
):
    refs, sets = reference_sets
    out = fresh_out(tmp_path, refs / "old")
    real_add_row = OutputSet.add_row
    rows = [0]

    def add_row_then_two_signals(self, row):
        rows[0] += 1
        if rows[0] == 100:
            os.kill(os.getpid(), signal.SIGINT)  # asks for a stop
            time.sleep(0.01)  # the handler runs (two pending SIGINTs would be one)
            os.kill(os.getpid(), signal.SIGINT)  # and insists: raises here, mid-event
        return real_add_row(self, row)

    monkeypatch.setattr(OutputSet, "add_row", add_row_then_two_signals)
    status, stdout, err = run_main(
        ["simulate", str(RIG_A_160), "--out", str(out), "--no-progress", *NEW_ARGS]
    )
    assert status == EXIT_INTERRUPTED and stdout == ""
    assert err == "pulsectl: interrupted\n"
    assert files_of(out) == sets["old"]
    assert [p.name for p in out.parent.iterdir()] == ["out"]
