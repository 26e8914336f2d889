"""``pulsectl calibrate --can-log``: a CAN log of the DBC read as the load-cell trace, fitted back.

Oracles: hidden parameters of the scenario that ``pulsectl simulate --bus virtual --can-log``
ran (the fit must give them back within two of its standard errors); the plant's own drive
commands in that run's events.jsonl (the drive edges read from the log); the CRC of each
logged frame computed here with the E2E CRC of the DBC (the frames the reader must skip).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import can
import numpy as np
import pytest

from pulsectl.canbus.codec import MessageCodec
from pulsectl.canbus.e2e import frame_crc
from pulsectl.canbus.trace import read_sensor_trace
from pulsectl.cli import main
from pulsectl.files import dumps_toml

ROOT = Path(__file__).resolve().parents[2]
RIG_A = ROOT / "scenarios" / "rig_a_gap160.toml"
HIDDEN = {"powder.permeation_size": 40e-6, "hopper.volume_below_gap": 0.035}
UNTIL = "400s"
FAULT = (100.0, 110.0)  # HopperSensors with a corrupted CRC over this window, s


def hidden_scenario(path: Path) -> Path:
    """Rig A with the hidden values and the noise of real load cells and a level probe on vibrated powder."""
    raw = tomllib.loads(RIG_A.read_text(encoding="utf-8"))
    raw["powder"]["permeation_size"] = f"{HIDDEN['powder.permeation_size'] * 1e6:g} um"
    raw["hopper"]["volume_below_gap"] = f"{HIDDEN['hopper.volume_below_gap']:g} m^3"
    raw["sensors"] = {"mass_noise": "1 kg", "level_noise": 0.02, "seed": 3}
    path.write_text(dumps_toml(raw), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two runs over the simulated-time CAN loop: a clean log (with its --out set) and a faulted one."""
    d = tmp_path_factory.mktemp("can_log")
    scenario = hidden_scenario(d / "hidden.toml")
    common = ["simulate", str(scenario), "--bus", "virtual", "--until", UNTIL, "--no-progress", "--no-plot"]
    assert main([*common, "--can-log", str(d / "clean.blf"), "--out", str(d / "run")]) == 0
    fault = f"HopperSensors:corrupt_crc@{FAULT[0]:g}-{FAULT[1]:g}"
    assert main([*common, "--can-log", str(d / "faulted.asc"), "--fault", fault]) == 0
    return d


def calibrate_json(capsys, log: Path) -> dict:
    capsys.readouterr()
    argv = ["calibrate", str(RIG_A), "--can-log", str(log), "--fit", ",".join(HIDDEN), "--json"]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_a_simulated_log_gives_the_hidden_parameters_back_within_their_standard_errors(logs, capsys):
    result = calibrate_json(capsys, logs / "clean.blf")
    assert result["identifiable"] is True and result["warnings"] == []
    for key, truth in HIDDEN.items():
        p = result["parameters"][key]
        assert p["initial"] != pytest.approx(truth, rel=0.1)  # it had to move
        assert abs(p["value"] - truth) < 2 * p["std_error"], (key, p, truth)
    res = {r["column"]: r for r in result["residuals"]}
    assert res["load_cell_mass_kg"]["kind"] == "load_cell_trace" and res["load_cell_mass_kg"]["n"] == 4000
    # The residuals are the sensor noise of the hidden scenario, not a model error.
    assert res["load_cell_mass_kg"]["rms"] == pytest.approx(1.0, rel=0.05)
    assert res["level_psi"]["rms"] == pytest.approx(0.02, rel=0.05)


def test_drive_edges_from_the_log_are_the_plants_own_commands_within_its_receive_tick(logs):
    events = [json.loads(line) for line in (logs / "run" / "events.jsonl").read_text().splitlines()]
    commands = [(e["t_s"], e["run"]) for e in events if e["event"] == "command"]
    trace = read_sensor_trace(str(logs / "clean.blf"))
    edges = trace.drive_edges[1:]  # the first is the state at the log's start
    assert [on for _, on in edges] == [run for _, run in commands]
    lag = np.array([c for c, _ in commands]) - np.array([t for t, _ in edges])
    assert abs(lag[0]) <= 0.020  # the start sequence: within the DriveStatus cycle
    assert np.all((lag[1:] >= -1e-6) & (lag[1:] <= 0.005 + 1e-6))  # the plant's 5 ms receive tick


def test_frames_with_a_bad_crc_are_skipped_counted_and_warned_of(logs, capsys):
    sensors = MessageCodec().layout("HopperSensors").frame_id
    bad = 0
    with can.LogReader(str(logs / "faulted.asc")) as reader:
        for frame in reader:
            data = bytes(frame.data)
            if frame.arbitration_id == sensors and data[0] != frame_crc(sensors, data):
                bad += 1
    assert bad == pytest.approx((FAULT[1] - FAULT[0]) / 0.1, abs=1)  # HopperSensors' 100 ms cycle
    trace = read_sensor_trace(str(logs / "faulted.asc"))
    assert trace.rejected["bad_crc"] == bad
    assert trace.rejected_by_message["HopperSensors"] == sum(trace.rejected.values())
    t = trace.columns["t_s"]
    assert not np.any((t > FAULT[0] + 0.05) & (t < FAULT[1] - 0.05))  # no row from a rejected frame
    result = calibrate_json(capsys, logs / "faulted.asc")
    [warning] = [w for w in result["warnings"] if "receiver rejects" in w]
    assert f"{bad} bad_crc" in warning and "faulted.asc" in warning
    for key, truth in HIDDEN.items():
        p = result["parameters"][key]
        assert abs(p["value"] - truth) < 2 * p["std_error"], (key, p, truth)


def test_a_log_without_sensor_frames_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "empty.asc"
    with can.Logger(str(path)) as log:
        codec = MessageCodec()
        frame_id, data = codec.encode(
            "DriveCommand", counter=0, DC_RunRequest=0, DC_FaultReset=0, DC_TargetFrequency=25
        )
        log(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=0.0))
    assert main(["calibrate", str(RIG_A), "--can-log", str(path), "--fit", "powder.permeation_size"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0 valid HopperSensors frames of 1 frames" in err[0] and "empty.asc" in err[0]


def test_a_log_with_a_constant_level_leaves_the_level_out_and_says_so(tmp_path, capsys):
    """A rig without a level probe: HS_Level 0 throughout is no measurement of Ψ."""
    codec = MessageCodec()
    path = tmp_path / "no_probe.asc"
    with can.Logger(str(path)) as log:
        for i in range(20):
            frame_id, data = codec.encode(
                "HopperSensors",
                counter=i % 16,
                HS_LevelSwitches=0,
                HS_LoadCellMass=1877.5 - 0.04 * i,
                HS_Level=0,
            )
            log(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=0.1 * i))
    trace = read_sensor_trace(str(path))
    assert "level_psi" not in trace.columns and trace.drive_edges is None
    assert trace.notes == ["HS_Level is 0 in every frame, so the level is not fitted (no level probe?)"]
    result = calibrate_json(capsys, path)
    assert [r["column"] for r in result["residuals"]] == ["load_cell_mass_kg"]
    assert any("no level probe" in w and "no_probe.asc" in w for w in result["warnings"])
