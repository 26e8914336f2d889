"""A CAN log cut short or never closed is read up to where it stops, and says so; never silently.

The logs are python-can's own (``BLFWriter``, ``ASCWriter``): closed properly, and "killed" (the
bytes on disk while the writer is still open, after a flush: what a logger killed without
closing leaves, the BLF header's size and object count still the zeros written at the start).
Each is then cut at every byte offset. Oracles: the frames python-can reads from the complete
file (what is read from a cut one must be their first frames, nothing changed), the sizes the
test itself cut to, and the frame lines a cut ASC file still holds whole, counted here.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from pulsectl.canbus.bus import BusOpenError
from pulsectl.canbus.logs import read_log
from pulsectl.cli import EXIT_ERROR, main

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
WRITERS = {".blf": can.BLFWriter, ".asc": can.ASCWriter}


def messages(n: int = 40) -> list[can.Message]:
    return [
        can.Message(
            timestamp=1000.0 + 0.01 * i, arbitration_id=0x100 + i % 7, data=bytes([i % 256] * (i % 9))
        )
        for i in range(n)
    ]


def key(m: can.Message) -> tuple:
    return round(m.timestamp, 6), m.arbitration_id, bytes(m.data), m.is_extended_id


def write_log(path: Path, frames: list[can.Message]) -> tuple[bytes, bytes]:
    """(the closed file, the file as a killed logger leaves it). BLF containers of 256 bytes,
    so that a killed writer has put several on disk."""
    kwargs = {"max_container_size": 256} if path.suffix == ".blf" else {}
    writer = WRITERS[path.suffix](str(path), **kwargs)
    for m in frames:
        writer.on_message_received(m)
    writer.file.flush()
    killed = path.read_bytes()
    writer.stop()
    return path.read_bytes(), killed


def read(path: Path) -> tuple[list[tuple] | None, list[str]]:
    """(frames, warnings) of read_log, or (None, [the error]) where it refuses the file."""
    warnings: list[str] = []
    try:
        frames = [key(m) for m in read_log(str(path), warnings)]
    except BusOpenError as exc:
        text = str(exc)
        assert text.startswith(f"cannot read the CAN log {path}: ") and "\n" not in text
        return None, [text]
    assert len(warnings) <= 1 and all("\n" not in w for w in warnings)
    return frames, warnings


@pytest.fixture(scope="module", params=[".blf", ".asc"])
def log(request, tmp_path_factory) -> tuple[Path, bytes, bytes, list[tuple]]:
    path = tmp_path_factory.mktemp("logs") / f"complete{request.param}"
    full, killed = write_log(path, messages())
    reference = [key(m) for m in can.LogReader(str(path))]
    assert len(reference) == 40 and len(killed) < len(full)
    return path, full, killed, reference


def test_a_complete_log_gives_every_frame_and_no_warning(log):
    path, _, _, reference = log
    assert read(path) == (reference, [])


def whole_frame_lines(text: bytes) -> int:
    """ASC frame lines (``... Rx   d DLC data``) that end with a newline: what a cut file still holds."""
    return sum(1 for line in text.splitlines(keepends=True) if line.endswith(b"\n") and b" Rx " in line)


@pytest.mark.parametrize("state", ["closed", "killed"])
def test_every_cut_warns_or_refuses_and_keeps_the_first_frames_unchanged(log, state, tmp_path):
    path, full, killed, reference = log
    image = full if state == "closed" else killed
    cut_path = tmp_path / f"cut{path.suffix}"
    outcomes = {"refused": 0, "warned": 0}
    for cut in range(len(image) + 1):
        if state == "closed" and cut == len(image):
            continue  # the complete file: test above
        cut_path.write_bytes(image[:cut])
        frames, warnings = read(cut_path)
        if state == "killed" and path.suffix == ".blf" and cut == 144:
            assert (frames, warnings) == ([], [])  # the header alone: a log of no frame (test below)
            continue
        assert warnings, (state, cut)  # never silent
        if frames is None:
            outcomes["refused"] += 1
            continue
        outcomes["warned"] += 1
        assert frames == reference[: len(frames)], (state, cut)
        text = warnings[0]
        assert text.startswith(f"incomplete {path.suffix[1:].upper()} log, {len(frames)} frames read: ")
        if path.suffix == ".asc":
            assert len(frames) == whole_frame_lines(image[:cut]), cut  # a line cut mid-frame is left out
            assert ("the last line is cut" in text) == (cut > 0 and image[cut - 1 : cut] != b"\n")
        elif state == "closed":
            assert f"header says {len(full)} bytes and 40 objects, the file has {cut} bytes" in text
        else:
            assert "header was never completed" in text
    assert outcomes["warned"] > len(image) // 2 and outcomes["refused"] > 0


def test_a_killed_blf_with_nothing_written_yet_reads_as_empty(tmp_path):
    """Only the header on disk: as a closed log of no frame, which is what it holds."""
    path = tmp_path / "young.blf"
    writer = can.BLFWriter(str(path))
    writer.on_message_received(messages(1)[0])
    writer.file.flush()
    frames, warnings = read(path)
    writer.stop()
    assert frames == [] and warnings == []


def test_a_damaged_byte_in_any_object_is_a_warning_a_refusal_or_changes_no_frame(tmp_path):
    """One byte flipped anywhere after the BLF header: a zlib error, a damaged object, a count or
    size short of the header's, or else the very frames of the intact file (what is read after
    damage may be garbage: the warning says the file is damaged)."""
    path = tmp_path / "intact.blf"
    full, _ = write_log(path, messages())
    reference = [key(m) for m in can.LogReader(str(path))]
    bad = tmp_path / "bad.blf"
    seen = []
    for offset in range(144, len(full)):
        damaged = bytearray(full)
        damaged[offset] ^= 0xFF
        bad.write_bytes(bytes(damaged))
        frames, warnings = read(bad)
        if not warnings:  # damage python-can never reads (padding, a field it ignores)
            assert frames == reference, offset
        seen += warnings
    for finding in ("zlib", "cut or damaged", "bytes uncompressed", "objects (python-can wrote it"):
        assert any(finding in w for w in seen), finding


@pytest.mark.parametrize(
    ("name", "content", "rule"),
    [
        ("empty.blf", b"", "the file is empty (0 bytes)"),
        ("empty.asc", b"", "the file is empty (0 bytes)"),
        ("text.blf", b"date Tue Dec 15 15:12:24.62 2026\n" * 8, "not a BLF file (264 bytes, no LOGG header)"),
        ("header.blf", None, "the file is cut inside its header (100 of 144 bytes)"),
        ("binary.asc", bytes(range(256)) * 4, "cannot be read"),
        ("words.asc", b"hello\nworld\n", "not an ASC log"),
    ],
)
def test_a_file_that_is_no_log_is_one_line_and_exit_2(capsys, tmp_path, name, content, rule):
    path = tmp_path / name
    if content is None:
        full, _ = write_log(tmp_path / "whole.blf", messages())
        content = full[:100]
    path.write_bytes(content)
    assert main(["decode", str(path)]) == EXIT_ERROR
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and captured.err.startswith(
        f"pulsectl: error: cannot read the CAN log {path}: "
    )
    assert rule in captured.err


@pytest.fixture(scope="module")
def rig_log(tmp_path_factory) -> Path:
    """60 s of rig A over the simulated-time CAN loop, logged as BLF by ``simulate --can-log``."""
    path = tmp_path_factory.mktemp("rig") / "rig_a.blf"
    argv = ["simulate", str(RIG_A), "--bus", "virtual", "--until", "60s", "--no-progress", "--no-plot"]
    assert main([*argv, "--can-log", str(path)]) == 0
    return path


def test_decode_of_a_cut_log_prints_the_frames_it_has_and_one_warning(capsys, rig_log, tmp_path):
    capsys.readouterr()
    assert main(["decode", str(rig_log), "--json"]) == 0
    complete = capsys.readouterr()
    assert complete.err == ""
    records = complete.out.splitlines()
    assert all("t_s" in json.loads(line) for line in records)

    cut = tmp_path / "cut.blf"
    size = rig_log.stat().st_size * 2 // 3
    cut.write_bytes(rig_log.read_bytes()[:size])
    assert main(["decode", str(cut), "--json"]) == 0
    got = capsys.readouterr()
    *lines, last = got.out.splitlines()
    assert 0 < len(lines) < len(records) and lines == records[: len(lines)]
    warning = f"{cut}: incomplete BLF log, {len(lines)} frames read: the file is cut short: its header says "
    assert json.loads(last)["warnings"][0].startswith(warning) and len(json.loads(last)["warnings"]) == 1
    assert f"the file has {size} bytes" in last
    assert got.err == f"pulsectl: warning: {json.loads(last)['warnings'][0]}\n"

    assert main(["decode", str(cut)]) == 0
    text = capsys.readouterr()
    assert text.out.splitlines()[-1].startswith(f"{len(lines)} frames: ")
    assert text.err == got.err


def calibrate_warnings(capsys, log: Path) -> list[str]:
    capsys.readouterr()
    argv = ["calibrate", str(RIG_A), "--can-log", str(log), "--fit", "powder.permeation_size", "--json"]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)["warnings"]


def test_calibrate_can_log_lists_a_cut_or_unfinished_log_in_its_warnings(capsys, rig_log, tmp_path):
    assert not any("incomplete" in w for w in calibrate_warnings(capsys, rig_log))
    frames = list(can.LogReader(str(rig_log)))
    # The rig's log as a logger killed after 60 s leaves it (containers of 8 KiB written so far).
    killed_path = tmp_path / "killed.blf"
    writer = can.BLFWriter(str(killed_path), max_container_size=8192)
    for m in frames:
        writer.on_message_received(m)
    writer.file.flush()
    killed = killed_path.read_bytes()
    writer.stop()
    killed_path.write_bytes(killed)
    cut_path = tmp_path / "cut.blf"
    cut_path.write_bytes(rig_log.read_bytes()[: rig_log.stat().st_size // 2])
    for path, missing in ((killed_path, "header was never completed"), (cut_path, "the file is cut short")):
        warnings = calibrate_warnings(capsys, path)
        mine = [w for w in warnings if w.startswith(f"{path}: incomplete BLF log, ")]
        assert len(mine) == 1 and missing in mine[0], warnings
        n = int(mine[0].split(", ")[1].split()[0])
        assert 0 < n < len(frames)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_the_can_log_writer_puts_its_frames_on_disk_while_it_runs(tmp_path, suffix):
    """``--can-log``'s writer (period 0: a flush on every frame) has every frame so far on disk
    while it is still open, as a killed node leaves it: python-can's BLFWriter alone holds 128 kB
    in memory (0 bytes on disk after 40 s of a node). Oracle: the frames given, in order."""
    from pulsectl.canbus.logs import open_log

    path = tmp_path / f"open{suffix}"
    log = open_log(str(path))
    log.period_s = 0.0
    frames = messages(25)

    def relative(keys):  # an unclosed BLF header has no start time: times count from the first frame
        return [(round(k[0] - keys[0][0], 6), *k[1:]) for k in keys]

    for i, m in enumerate(frames, start=1):
        log(m)
        got, _ = read(path)
        assert relative(got) == relative([key(f) for f in frames[:i]])
    log.stop()
    got, warnings = read(path)
    assert relative(got) == relative([key(f) for f in frames]) and warnings == []


def test_a_full_disk_under_the_can_log_is_one_line_naming_the_option_and_file(tmp_path, monkeypatch):
    """ENOSPC while the log writes: a LogWriteError naming --can-log and the file, no bare Errno."""
    import errno

    from pulsectl.canbus.logs import LogWriteError, open_log

    path = tmp_path / "full.blf"
    log = open_log(str(path))
    log.period_s = 0.0

    def full(*_args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(log.writer.file, "write", full)
    with pytest.raises(LogWriteError) as exc:
        log(messages(1)[0])
    text = str(exc.value)
    assert text == f"--can-log {path}: cannot write: No space left on device" and "\n" not in text
