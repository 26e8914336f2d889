"""``tune --out`` and ``calibrate --out`` (and sweep, truths) hold the old set or the new one, whole.

Issue 19.6: 20 SIGKILLs at random times of ``tune --out`` left a mixed set 9 times (a new grid
beside the old heatmap and JSON), with stray ``.tmp`` files; a full disk did the same and printed a
bare ``[Errno 28]``. Here: SIGKILL of a ``pulsectl`` subprocess at seeded random times (a bounded
count), and ENOSPC injected into the writes (monkeypatch). Oracle: the files of the set before the
run, byte for byte, and a complete set made by an uninterrupted run of the same command (the
commands are deterministic: the new set is byte-equal to it, except the PNG's, which are checked
whole by their end chunk).
"""

from __future__ import annotations

import errno
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pulsectl.cli import EXIT_ERROR, main

ROOT = Path(__file__).resolve().parents[2]
RIG_A_RAMPS = ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml"
TUNE_FILES = ("tune_grid.csv", "tune_heatmap.png", "tune.json")
TUNE_ARGS = ["tune", str(RIG_A_RAMPS), "--grid", "3", "--no-verify"]
KILLS = 10


def files_of(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def png_whole(data: bytes) -> bool:
    return data[:8] == b"\x89PNG\r\n\x1a\n" and data[-12:-8] == b"\x00\x00\x00\x00" and data[-8:-4] == b"IEND"


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), e.get("PYTHONPATH", "")) if p)
    return e


@pytest.fixture(scope="module")
def tune_sets(tmp_path_factory):
    """Two whole sets: an old one (another grid) and the one TUNE_ARGS makes."""
    base = tmp_path_factory.mktemp("tune_sets")
    old, new = base / "old", base / "new"
    assert main(["tune", str(RIG_A_RAMPS), "--grid", "2", "--no-verify", "--out", str(old)]) == 0
    assert main([*TUNE_ARGS, "--out", str(new)]) == 0
    return files_of(old), files_of(new)


def judge(out: Path, old: dict[str, bytes], new: dict[str, bytes]) -> str:
    """'old' or 'new' where ``out`` holds that set whole (and nothing else), else fail."""
    got = files_of(out)
    assert sorted(got) == sorted(old), f"files {sorted(got)}: not one set ({sorted(old)})"
    if got == old:
        return "old"
    for name, data in got.items():
        if name.endswith(".png"):
            assert png_whole(data) and data != old[name], f"{name} is not this run's whole figure"
        else:
            assert data == new[name], f"{name} is not this run's (a mixed set)"
    return "new"


@pytest.mark.slow
def test_sigkill_at_random_times_of_tune_leaves_the_old_or_the_new_set_whole(tune_sets, tmp_path):
    old, new = tune_sets
    # How long a run takes here: kill times are drawn over it (seeded: the same times every run).
    out = tmp_path / "timed"
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "pulsectl", *TUNE_ARGS, "--out", str(out)], env=env(), check=True,
                   capture_output=True)
    duration = time.monotonic() - t0
    rng = random.Random(19)
    seen = []
    for k in range(KILLS):
        out = tmp_path / f"kill{k}"
        out.mkdir()
        for name, data in old.items():
            (out / name).write_bytes(data)
        proc = subprocess.Popen(
            [sys.executable, "-m", "pulsectl", *TUNE_ARGS, "--out", str(out)],
            env=env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(rng.uniform(0.3, 1.1) * duration)
        proc.kill()
        proc.wait(timeout=60)
        seen.append(judge(out, old, new))
        assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    # The next run on it removes what the killed one left beside it, and writes its set whole.
    assert main([*TUNE_ARGS, "--out", str(out)]) == 0
    assert judge(out, old, new) == "new"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(f".{out.name}.")]
    print(f"{KILLS} kills: {seen.count('old')} left the old set, {seen.count('new')} the new one")


def enospc(*_args):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("where", ["fsync", "replace"])
def test_a_full_disk_under_tune_is_one_line_naming_the_option_and_file_and_keeps_the_old_set(
    tune_sets, tmp_path, monkeypatch, capsys, where
):
    old, _ = tune_sets
    out = tmp_path / "full"
    out.mkdir()
    for name, data in old.items():
        (out / name).write_bytes(data)
    monkeypatch.setattr(os, where, enospc)
    code = main([*TUNE_ARGS, "--out", str(out)])
    monkeypatch.undo()
    err = capsys.readouterr().err.strip()
    assert code == EXIT_ERROR
    assert err == f"pulsectl: error: --out {out}: cannot write tune_grid.csv: No space left on device"
    assert files_of(out) == old
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_full_disk_under_calibrate_keeps_the_old_set(tmp_path, monkeypatch, capsys):
    """The third file fails: the first two, already staged, never reach --out."""
    data = ROOT / "scenarios" / "data" / "rig_a_steady_flows.csv"
    argv = ["calibrate", str(ROOT / "scenarios" / "rig_a_gap160.toml"), "--data", str(data)]
    argv += ["--fit", "powder.permeation_size"]
    out = tmp_path / "cal"
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    import pulsectl.files

    real = pulsectl.files.save_png

    def full(fig, path):
        real(fig, path)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pulsectl.files, "save_png", full)
    monkeypatch.setattr("pulsectl.commands.calibrate.save_png", full)
    (out / "calibration.json").write_text('{"earlier": true}\n')  # an earlier set, told apart
    before = files_of(out)
    assert main([*argv, "--out", str(out), "--no-progress"]) == EXIT_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"pulsectl: error: --out {out}: cannot write calibration.png: No space left on device"
    assert files_of(out) == before
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_set_killed_between_its_two_renames_is_rolled_back_by_the_next(tmp_path, monkeypatch):
    """The one window of the swap: DIR renamed away, the new set not yet in. A kill there leaves both
    whole under hidden names; the next set opened on DIR restores the old one first."""
    from pulsectl.files import FileSet

    out = tmp_path / "set"
    out.mkdir()
    (out / "a.csv").write_text("old a\n")
    (out / "notes.txt").write_text("the user's\n")
    files = FileSet(out, ["a.csv", "b.json"])
    files.write_text("a.csv", "new a\n")
    files.write_text("b.json", "{}\n")
    real = os.rename
    calls = []

    def killed_after_first(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:
            raise KeyboardInterrupt  # stands for the SIGKILL: nothing after the first rename runs
        return real(src, dst)

    monkeypatch.setattr(os, "rename", killed_after_first)
    with pytest.raises(KeyboardInterrupt):
        files.commit()
    monkeypatch.undo()
    assert not out.exists()  # the window
    files._committed = True  # a killed process runs no clean-up; forget it was ours
    from pulsectl import files as module

    module._OPEN_SETS.clear()
    again = FileSet(out, ["a.csv", "b.json"])  # opens: restores the old set, removes the leftovers
    assert files_of(out) == {"a.csv": b"old a\n", "notes.txt": b"the user's\n"}
    again.write_text("a.csv", "newer a\n")
    assert again.commit() == [out / "a.csv"]
    # b.json was not written by this run: the set is this run's alone; the user's file stays.
    assert files_of(out) == {"a.csv": b"newer a\n", "notes.txt": b"the user's\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]


def test_an_out_holding_a_directory_is_refused_before_the_run(tmp_path, capsys):
    out = tmp_path / "busy"
    (out / "sub").mkdir(parents=True)
    assert main([*TUNE_ARGS, "--out", str(out)]) == EXIT_ERROR
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"pulsectl: error: --out {out}: holds the directory 'sub'") and "\n" not in err


def test_a_set_on_a_file_is_refused_when_opened_and_the_file_kept(tmp_path):
    """The check simulate's set made before its run, now FileSet's own for every command."""
    from pulsectl.errors import OutputError
    from pulsectl.files import FileSet

    out = tmp_path / "taken"
    out.write_text("mine\n")
    with pytest.raises(OutputError, match=r"^--out .*taken: is a file, not a directory$"):
        FileSet(out, ["a.csv"])
    assert out.read_text() == "mine\n" and sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_what_appears_in_out_while_a_set_is_written_is_carried_into_it(tmp_path):
    """A user's file (linked) and a directory (moved: it cannot be linked) made during the run stay."""
    from pulsectl.files import FileSet

    out = tmp_path / "set"
    with FileSet(out, ["a.csv"]) as files:
        files.write_text("a.csv", "new a\n")
        (out / "log").mkdir(parents=True)
        (out / "log" / "x.txt").write_text("during\n")
        (out / "notes.txt").write_text("the user's\n")
        files.commit()
    assert (out / "a.csv").read_text() == "new a\n" and (out / "notes.txt").read_text() == "the user's\n"
    assert (out / "log" / "x.txt").read_text() == "during\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]
