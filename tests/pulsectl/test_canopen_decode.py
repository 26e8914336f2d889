"""``pulsectl decode LOG --profile cia402``: CANopen traffic named with the EDS.

The oracle for the PDOs is the EDS's documented default mapping unpacked with ``struct`` (RPDO1:
controlword u16, vl target velocity i16; TPDO1: statusword u16, velocity actual i16, demand i16),
for the SDOs the bytes of CiA 301's expedited transfer.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import can
import pytest

from pulsectl.cli import main

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = str(ROOT / "scenarios" / "rig_a_gap160.toml")


@pytest.fixture(scope="module")
def simulated_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("cia402") / "run.blf"
    argv = ["simulate", RIG_A_160, "--bus", "virtual", "--profile", "cia402", "--until", "25 s"]
    assert main([*argv, "--no-progress", "--can-log", str(log)]) == 0
    return log


def decoded(capsys, log, *extra):
    capsys.readouterr()
    assert main(["decode", str(log), "--profile", "cia402", "--json", *extra]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_a_simulated_run_decodes_whole_and_as_the_eds_maps_it(capsys, simulated_log):
    frames = list(can.LogReader(str(simulated_log)))
    records = decoded(capsys, simulated_log)
    assert len(records) == len(frames) and {r["e2e"] for r in records} == {"ok"}
    for frame, r in zip(frames, records, strict=True):
        data = bytes(frame.data)
        if r["message"] == "TPDO1":
            sw, actual, demand = struct.unpack("<Hhh", data)
            assert r["signals"] == {
                "Statusword": sw,
                "vl_velocity_actual_value": actual,
                "vl_velocity_demand": demand,
            }
        elif r["message"] == "RPDO1":
            cw, target = struct.unpack("<Hh", data)
            assert r["signals"] == {"Controlword": cw, "vl_target_velocity": target}
        elif r["message"] == "TPDO2":
            mass, level, switches = struct.unpack("<fHB", data)
            assert r["signals"]["Hopper_level"] == level and r["signals"]["Hopper_level_switches"] == switches
            assert r["signals"]["Hopper_mass"] == pytest.approx(mass, rel=1e-7)
    kinds = {r["message"] for r in records}
    assert {
        "NMT",
        "Heartbeat_5",
        "Heartbeat_1",
        "SDO_request",
        "SDO_answer",
        "TPDO1",
        "TPDO2",
        "RPDO1",
    } <= kinds
    writes = {
        (r["signals"]["index"], r["signals"]["subindex"]): r["signals"]["value"]
        for r in records
        if r["message"] == "SDO_request" and r["labels"]["command"] == "download"
    }
    assert writes[(0x6060, 0)] == 2 and writes[(0x1016, 1)] == (1 << 16) | 60
    assert {r["labels"]["Statusword"] for r in records if r["message"] == "TPDO1"} >= {
        "switch on disabled",
        "ready to switch on",
        "switched on",
        "operation enabled",
    }
    nmt = [r for r in records if r["message"] == "NMT"]
    assert [r["labels"]["command"] for r in nmt] == ["start"] and nmt[0]["signals"]["node"] == 5
    # Without --json: one line a frame and the count.
    assert main(["decode", str(simulated_log), "--profile", "cia402"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == f"{len(frames)} frames: {len(frames)} ok"
    assert any("Statusword=0x0637 (operation enabled)" in line for line in out)


def test_emcy_abort_and_frames_the_eds_does_not_have(capsys, tmp_path):
    log = tmp_path / "odd.blf"
    frames = [
        can.Message(arbitration_id=0x085, data=struct.pack("<HB5x", 0x8130, 0x11), is_extended_id=False),
        can.Message(arbitration_id=0x085, data=struct.pack("<HB5x", 0x0000, 0x00), is_extended_id=False),
        can.Message(  # SDO abort of a write of 0x6060:00
            arbitration_id=0x585, data=struct.pack("<BHBL", 0x80, 0x6060, 0, 0x06090030), is_extended_id=False
        ),
        can.Message(arbitration_id=0x185, data=bytes(5), is_extended_id=False),  # a byte short
        can.Message(arbitration_id=0x705, data=bytes([5]), is_extended_id=True),
        can.Message(arbitration_id=0x586, data=bytes(8), is_extended_id=False),  # another node's SDO
    ]
    with can.Logger(str(log)) as logger:
        for i, msg in enumerate(frames):
            msg.timestamp = 0.01 * i
            logger.on_message_received(msg)
    records = decoded(capsys, log)
    assert [r["e2e"] for r in records] == ["ok", "ok", "ok", "wrong_length", "wrong_format", "unknown_id"]
    assert records[0]["signals"] == {"code": 0x8130, "register": 0x11}
    assert records[0]["labels"]["code"] == "Monitoring"  # canopen's description of 0x81xx
    assert records[1]["labels"]["code"] == "error reset"
    assert records[2]["signals"]["abort_code"] == 0x06090030
    assert "Value range of parameter exceeded" in records[2]["labels"]["abort_code"]
    assert records[2]["labels"]["index"] == "Modes of operation"
    # Another node id: node 6's SDO is decoded against this EDS, node 5's are not.
    other = decoded(capsys, log, "--node-id", "6")
    assert [r["e2e"] for r in other][:3] == ["unknown_id"] * 3 and other[5]["e2e"] == "ok"


HINT = "a CiA 402 log? decode it with --profile cia402"


def test_a_cia402_log_decoded_with_the_dbc_suggests_the_profile(capsys, simulated_log):
    frames = list(can.LogReader(str(simulated_log)))
    ids = {f.arbitration_id for f in frames}
    # Node 5's PDOs, SDOs and heartbeat, node 1's heartbeat, NMT: none is a DBC identifier.
    assert ids.isdisjoint({0x101, 0x181, 0x201, 0x202, 0x301}) and {0x000, 0x705} <= ids
    capsys.readouterr()
    assert main(["decode", str(simulated_log)]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[-1] == f"{len(frames)} frames: 0 ok, rejected {len(frames)} unknown_id"
    assert captured.err.count("\n") == 1 and captured.err.startswith(f"pulsectl: warning: {simulated_log}: ")
    assert HINT in captured.err
    assert main(["decode", str(simulated_log), "--json"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(frames) + 1
    last = json.loads(lines[-1])
    assert list(last) == ["warnings"] and len(last["warnings"]) == 1 and HINT in last["warnings"][0]
    assert main(["decode", str(simulated_log), "--profile", "cia402"]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    ("frames", "hinted"),
    [
        ([(0x000, b"\x01\x05"), (0x705, b"\x05"), (0x585, bytes(8))], True),  # NMT, heartbeat, SDO
        ([(0x705, b"\x05"), (0x7FF, b"\x01")], False),  # 0x7FF is no COB-ID of the connection set
        ([(0x705, b"\x05"), (0x201, bytes(4))], False),  # 0x201 is in the DBC (DriveCommand)
        ([(0x705, b"\x05"), (0x185, bytes(6), True)], False),  # a 29-bit frame is no CANopen frame
    ],
)
def test_the_hint_only_where_no_frame_is_in_the_dbc_and_all_are_canopen(capsys, tmp_path, frames, hinted):
    log = tmp_path / "mixed.blf"
    with can.Logger(str(log)) as logger:
        for i, (can_id, data, *extended) in enumerate(frames):
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=bool(extended))
            msg.timestamp = 0.1 * i
            logger(msg)
    assert main(["decode", str(log)]) == 0
    assert (HINT in capsys.readouterr().err) is hinted
