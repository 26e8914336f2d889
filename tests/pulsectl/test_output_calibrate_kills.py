"""``calibrate --out`` killed at random times holds the old set or the new one, whole (issue 19.6).

Before the output sets were staged, 20 SIGKILLs at random times of ``calibrate --out`` left a mixed
set 7 times, with stray ``.tmp`` files. Here: 20 SIGKILLs of a ``pulsectl calibrate`` subprocess,
half at seeded random times over its measured duration (in the fit, in the writes or after the
end), half at a random time within its writes (once its staged set appears beside --out: a run
under load need not be as long as the one measured).
Oracle: the set that was in --out before, byte for byte, and the set an
uninterrupted run of the same command makes (calibrate is deterministic but for the minute the
calibrated scenario's first line gives, left out of the comparison; each run is given the same
relative --out, so the JSON's path of the calibrated scenario is the same; the PNG is judged whole
by its end chunk and new by differing from the old one).
"""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "scenarios" / "data" / "rig_a_steady_flows.csv"
FIT = ["--fit", "powder.permeation_size", "--no-progress"]
NEW_ARGS = ["calibrate", str(ROOT / "scenarios" / "rig_a_gap160.toml"), "--data", str(DATA), *FIT]
FILES = ("calibrated.toml", "calibration.json", "calibration.png")
KILLS = 20


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), e.get("PYTHONPATH", "")) if p)
    return e


def files_of(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def png_whole(data: bytes) -> bool:
    return data[:8] == b"\x89PNG\r\n\x1a\n" and data[-12:-8] == b"\x00\x00\x00\x00" and data[-8:-4] == b"IEND"


def calibrate(args: list[str], cwd: Path, **kwargs) -> subprocess.Popen:
    """``pulsectl calibrate ... --out out`` in ``cwd`` (the same relative --out for every run)."""
    return subprocess.Popen(
        [sys.executable, "-m", "pulsectl", *args, "--out", "out"],
        cwd=cwd,
        env=env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        **kwargs,
    )


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """The old set, the new set, and how long an uninterrupted run of the new one took (s)."""
    base = tmp_path_factory.mktemp("calibrate_sets")
    (base / "old").mkdir()
    (base / "new").mkdir()
    # The old set: the same fit on the first half of the rows (another answer in every file).
    lines = DATA.read_text(encoding="utf-8").splitlines(keepends=True)
    header = [line for line in lines if line.startswith("#")] + [lines[2]]
    rows = lines[len(header) :]
    half = base / "old" / "first_rows.csv"
    half.write_text("".join(header + rows[: len(rows) // 2]), encoding="utf-8")
    old_args = [*NEW_ARGS[:3], str(half), *FIT]
    assert calibrate(old_args, base / "old").wait(timeout=600) == 0
    t0 = time.monotonic()
    assert calibrate(NEW_ARGS, base / "new").wait(timeout=600) == 0
    duration = time.monotonic() - t0
    old, new = files_of(base / "old" / "out"), files_of(base / "new" / "out")
    assert sorted(old) == sorted(new) == sorted(FILES)
    assert all(old[name] != new[name] for name in FILES)  # the two sets are told apart file by file
    return old, new, duration


def undated(name: str, data: bytes) -> bytes:
    """The calibrated scenario without its first line, which says when it was made (to the minute)."""
    if name != "calibrated.toml":
        return data
    first, _, rest = data.partition(b"\n")
    assert re.fullmatch(rb"# Calibrated by pulsectl calibrate on \d{4}-\d\d-\d\d \d\d:\d\d UTC", first), first
    return rest


def judge(out: Path, old: dict[str, bytes], new: dict[str, bytes]) -> str:
    """'old' or 'new' where ``out`` holds that set whole (and nothing else), else fail."""
    got = files_of(out)
    assert sorted(got) == sorted(FILES), f"files {sorted(got)}: not one set"
    if got == old:
        return "old"
    for name, data in got.items():
        if name.endswith(".png"):
            assert png_whole(data) and data != old[name], f"{name} is not this run's whole figure"
        else:
            assert undated(name, data) == undated(name, new[name]), f"{name} is not this run's (a mixed set)"
    return "new"


@pytest.mark.slow
def test_sigkill_at_random_times_of_calibrate_leaves_the_old_or_the_new_set_whole(sets, tmp_path):
    old, new, duration = sets
    rng = random.Random(196)
    seen = []
    writing = 0  # kills that came while the set was staged
    for k in range(KILLS):
        cwd = tmp_path / f"kill{k}"
        out = cwd / "out"
        out.mkdir(parents=True)
        for name, data in old.items():
            (out / name).write_bytes(data)
        proc = calibrate(NEW_ARGS, cwd)
        if k % 2 == 0:  # at a random time of the whole run
            time.sleep(rng.uniform(0.1, 1.1) * duration)
        else:  # at a random time of its writes: once the set's staging appears beside --out
            deadline = time.monotonic() + 10.0 * duration
            while proc.poll() is None and time.monotonic() < deadline:
                if any(p.name.startswith(".out.") for p in cwd.iterdir()):
                    time.sleep(rng.uniform(0.0, 0.2))
                    break
                time.sleep(0.001)
            writing += proc.poll() is None
        proc.kill()
        proc.wait(timeout=60)
        seen.append(judge(out, old, new))
        assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
        if k < KILLS - 1:
            shutil.rmtree(cwd)
    # The next run on the last one removes what a killed run left beside it and writes its set whole.
    assert calibrate(NEW_ARGS, cwd).wait(timeout=600) == 0
    assert judge(cwd / "out", old, new) == "new"
    assert not [p.name for p in cwd.iterdir() if p.name != "out"]
    print(
        f"{KILLS} kills ({writing} while the set was staged): {seen.count('old')} left the old set, "
        f"{seen.count('new')} the new one"
    )
    assert writing >= KILLS // 4, f"only {writing} kills came while the set was written"
