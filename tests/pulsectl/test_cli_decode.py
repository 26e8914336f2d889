"""``pulsectl decode LOG``: each frame of a log the nodes wrote, decoded with the DBC, judged as E2E does."""

from __future__ import annotations

import json
from pathlib import Path

import can
import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850

from pulsectl.canbus.codec import dbc_text
from pulsectl.canbus.faults import parse_fault
from pulsectl.canbus.loop import CanLoop
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.simulation.run import Simulation

DB = cantools.database.load_string(dbc_text(), database_format="dbc")
#: One HopperSensors frame (100 ms cycle, sent at k·0.1 + 1 ms) with a flipped CRC, and three
#: DriveStatus frames (20 ms cycle) that repeat the alive counter of the one before.
FAULTS = ("HopperSensors:corrupt_crc@1.5-1.55", "DriveStatus:freeze_counter@1.0-1.05")


def expected_verdict(name: str, t_s: float) -> str:
    """From the faults above, not from the codec."""
    if name == "HopperSensors" and 1.5 <= t_s < 1.55:
        return "bad_crc"
    if name == "DriveStatus" and 1.0 <= t_s < 1.05:
        return "counter_repeated"
    return "ok"


def crc_ok(frame: can.Message) -> bool:
    """CRC-8 SAE J1850 over the data ID (low byte, high byte) and bytes 1..n-1, by crccheck."""
    fid, data = frame.arbitration_id, bytes(frame.data)
    return data[0] == Crc8SaeJ1850.calc(bytes((fid & 0xFF, fid >> 8)) + data[1:])


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> Path:
    """A BLF the plant and controller nodes write while they run 2 s of rig A on a virtual bus."""
    from pulsectl.canbus.bus import virtual_bus_pair
    from pulsectl.scenario.load import load_scenario

    root = Path(__file__).resolve().parents[2]
    path = tmp_path_factory.mktemp("decode") / "loop.blf"
    logger = can.Logger(str(path))
    try:
        with virtual_bus_pair() as buses:
            loop = CanLoop(buses, on_frame=logger, faults=[parse_fault(f) for f in FAULTS])
            Simulation(load_scenario(root / "scenarios" / "rig_a_gap160.toml"), until_s=2.0, loop=loop).run()
    finally:
        logger.stop()
    return path


def test_json_lines_decode_every_frame_with_the_dbc_and_judge_it(capsys, log_path):
    frames = list(can.LogReader(str(log_path)))
    assert main(["decode", str(log_path), "--json"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(frames) > 200

    def no_constants(token):
        raise AssertionError(f"not strict JSON: {token}")

    seen = set()
    for line, frame in zip(lines, frames, strict=True):
        record = json.loads(line, parse_constant=no_constants)
        msg = DB.get_message_by_frame_id(frame.arbitration_id)
        assert record["message"] == msg.name and record["id"] == frame.arbitration_id
        assert record["t_s"] == pytest.approx(frame.timestamp, abs=1e-9)
        assert record["signals"] == pytest.approx(
            dict(DB.decode_message(frame.arbitration_id, frame.data, decode_choices=False))
        )
        assert record["units"] == {s.name: s.unit or "" for s in msg.signals}
        named = DB.decode_message(frame.arbitration_id, frame.data)  # VAL_ names where the DBC has them
        assert record["labels"] == {k: v.name for k, v in named.items() if hasattr(v, "name")}
        verdict = expected_verdict(msg.name, frame.timestamp)
        assert record["e2e"] == verdict, (msg.name, frame.timestamp)
        assert crc_ok(frame) == (verdict != "bad_crc")
        seen.add(verdict)
    assert seen == {"ok", "bad_crc", "counter_repeated"}


def test_text_lines_show_time_message_signals_units_and_verdict(capsys, log_path):
    frames = list(can.LogReader(str(log_path)))
    assert main(["decode", str(log_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(frames) + 1
    first = lines[0].split()
    assert float(first[0]) == pytest.approx(frames[0].timestamp, abs=1e-6)
    assert first[1] == DB.get_message_by_frame_id(frames[0].arbitration_id).name
    command = next(line for line in lines if " DriveCommand " in line)
    assert "DC_TargetFrequency=25 Hz" in command and command.endswith("e2e ok")
    # The last one: the drive starts after the controller's start sequence (about 0.2 s), not at once.
    status = [line for line in lines if " DriveStatus " in line][-1]
    assert "DS_State=2 (running)" in status and "DS_ActualFrequency=25 Hz" in status
    verdicts = [
        expected_verdict(DB.get_message_by_frame_id(f.arbitration_id).name, f.timestamp) for f in frames
    ]
    n_ok = verdicts.count("ok")
    assert lines[-1] == (
        f"{len(frames)} frames: {n_ok} ok, rejected {verdicts.count('bad_crc')} bad_crc, "
        f"{verdicts.count('counter_repeated')} counter_repeated"
    )


def test_a_frame_the_dbc_does_not_know_is_shown_raw(capsys, tmp_path):
    path = tmp_path / "foreign.blf"
    with can.Logger(str(path)) as logger:
        logger(can.Message(timestamp=0.5, arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False))
    assert main(["decode", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[1:] == ["0x7FF", "data", "0102", "e2e", "unknown_id"]
    assert out[1] == "1 frames: 0 ok, rejected 1 unknown_id"


def test_a_directory_is_named_as_one_not_as_a_log_format(capsys, tmp_path):
    runs = tmp_path / "runs.blf"  # even with a log's extension
    runs.mkdir()
    assert main(["decode", str(runs)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err == f"pulsectl: error: cannot read the CAN log {runs}: is a directory, not a log file\n"


def test_an_unknown_extension_lists_every_format_python_can_reads(capsys, tmp_path):
    path = tmp_path / "frames.xyz"
    path.write_bytes(b"")
    assert main(["decode", str(path)]) == EXIT_ERROR
    listed = capsys.readouterr().err.split("read are ", 1)[1].split(", or one")[0].split(", ")
    assert set(listed) == set(can.io.MESSAGE_READERS) and listed == sorted(listed)


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("missing.blf", None, "No such file"),
        ("garbage.blf", b"not a blf file at all, " * 4, "cannot read the CAN log"),
        ("frames.xyz", b"", 'unknown log format ".xyz"; read are .asc, .blf, '),
        ("frames", b"", "unknown log format (no extension); read are .asc, .blf, "),
    ],
)
def test_an_unreadable_log_is_one_line_and_exit_2(capsys, tmp_path, name, content, match):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    assert main(["decode", str(path)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"pulsectl: error: cannot read the CAN log {path}")
    assert match in err


def _all_records(capsys, log_path) -> list[dict]:
    assert main(["decode", str(log_path), "--json"]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_a_terminal_gets_the_summary_not_every_frame(capsys, log_path, monkeypatch):
    records = _all_records(capsys, log_path)
    monkeypatch.setattr("sys.stdout.isatty", lambda: True)
    assert main(["decode", str(log_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    # One row a message: its frame count and first/last time, counted from the full --json decode.
    by_name: dict[str, list[float]] = {}
    for r in records:
        by_name.setdefault(r["message"], []).append(r["t_s"])
    rows = {line.split()[0]: line.split() for line in out[1 : 1 + len(by_name)]}
    assert set(rows) == set(by_name)
    for name, times in by_name.items():
        assert int(rows[name][1]) == len(times)
        assert float(rows[name][2]) == pytest.approx(min(times), abs=1e-6)  # printed to 1 µs
        assert float(rows[name][3]) == pytest.approx(max(times), abs=1e-6)
    assert len(out) < 12 and "--frames" in out[-1]
    # --frames prints them all on a terminal too.
    assert main(["decode", str(log_path), "--frames"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == len(records) + 1


def test_id_from_and_until_select_frames(capsys, log_path):
    records = _all_records(capsys, log_path)
    argv = ["decode", str(log_path), "--json", "--id", "DriveStatus", "--id", "0x100", "--from", "0.5 s"]
    assert main([*argv, "--until", "1 s"]) == 0
    got = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    ids = {r["id"] for r in records if r["message"] == "DriveStatus"} | {0x100}
    want = [r for r in records if r["id"] in ids and 0.5 <= r["t_s"] <= 1.0]
    assert want and got == want
    assert main(["decode", str(log_path), "--from", "0"]) == EXIT_ERROR
    assert "--from" in capsys.readouterr().err
