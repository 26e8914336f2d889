"""``pulsectl plant --profile cia402 --node-id N`` and ``pulsectl eds`` from the command line."""

from __future__ import annotations

import json
import threading
import time
import uuid
from pathlib import Path

import can
import canopen
import pytest

from pulsectl.canbus.canopen import eds_path
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.commands.options import EXIT_FAULT_STOP

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = str(ROOT / "scenarios" / "rig_a_gap160.toml")


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pulsectl: error: "), err
    return err


@pytest.mark.parametrize("node_id", ["0", "128", "x7"])
def test_a_bad_node_id_is_one_line(capsys, node_id):
    args = ["plant", RIG_A_160, "--profile", "cia402", "--node-id", node_id, "-i", "virtual", "-c", "x"]
    assert main(args) == EXIT_ERROR
    assert f'--node-id must be a CANopen node id 1-127, got "{node_id}"' in one_error_line(capsys)


def test_dbc_faults_do_not_apply_to_the_cia402_profile(capsys):
    args = ["plant", RIG_A_160, "--profile", "cia402", "--fault", "DriveStatus:drop"]
    args += ["-i", "virtual", "-c", "x"]
    assert main(args) == EXIT_ERROR
    assert "does not apply with --profile cia402" in one_error_line(capsys)


def test_the_plant_command_plays_the_cia402_drive_on_its_node_id(capsys):
    """The command on a virtual channel in this process; a canopen master sees node 7 boot and answer."""
    channel = f"pulsectl-test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.1
    master = canopen.RemoteNode(7, eds_path())
    network.add_node(master)
    bootups = []
    network.subscribe(0x707, lambda cob, data, ts: bootups.append(bytes(data)))
    network.connect()
    args = ["plant", RIG_A_160, "--profile", "cia402", "--node-id", "7", "-i", "virtual", "-c", channel]
    result = {}
    args += ["--duration", "2 s", "--json"]
    runner = threading.Thread(target=lambda: result.setdefault("code", main(args)))
    try:
        runner.start()
        deadline = time.monotonic() + 10
        while bytes([0]) not in bootups and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bytes([0]) in bootups, "no boot-up message from node 7"
        assert master.sdo[0x1000].raw == 0x00010192
        # The ramps of [drive] (0 s: at once, delta time 0) and a max amount that holds 25 Hz.
        assert master.sdo[0x6048][2].raw == 0
        assert master.sdo[0x6046][2].raw >= 25 * 60
        runner.join(timeout=20)
        assert not runner.is_alive()
    finally:
        network.disconnect()
    assert result["code"] == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["node_id"] == 7 and stats["nmt_state"] == "PRE-OPERATIONAL"
    assert stats["sent"]["heartbeat"] >= 1 and stats["sent"]["sdo_tx"] >= 3


@pytest.mark.parametrize(
    ("node_id", "why"),
    [
        ("0", "must be a CANopen node id 1-127"),
        ("x", "must be a CANopen node id 1-127"),
        ("1", "must not be the master's own node id 1"),
    ],
)
def test_a_bad_drive_node_id_of_the_master_is_one_line(capsys, node_id, why):
    args = [
        "controller",
        RIG_A_160,
        "--profile",
        "cia402",
        "--drive-node-id",
        node_id,
        "-i",
        "virtual",
        "-c",
        "x",
    ]
    assert main(args) == EXIT_ERROR
    assert f"--drive-node-id {why}" in one_error_line(capsys)


@pytest.mark.parametrize(
    ("node_id", "why"),
    [
        ("128", '--node-id must be a CANopen node id 1-127, got "128"'),
        ("5", "--drive-node-id must not be the master's own node id 5 (--node-id)"),
    ],
)
def test_a_bad_node_id_of_the_master_is_one_line(capsys, node_id, why):
    args = ["controller", RIG_A_160, "--profile", "cia402", "--node-id", node_id, "-i", "virtual", "-c", "x"]
    assert main(args) == EXIT_ERROR
    assert why in one_error_line(capsys)


#: [can] timeouts of the real-time commissioning test: room for a loaded scheduler. Both nodes share
#: this process (and its GIL) with pytest; at load 5-7 on 2 cores a drive tick came 126 ms late,
#: past the DBC's native 60 ms RPDO deadline, and the drive was not yet operation enabled. What the
#: native 60/100 ms deadlines do is shown in simulated time, with the same node code
#: (tests/pulsectl/test_canopen_reactions.py, test_canopen_master.py). Lateness beyond these is
#: not a commissioning question: the failure message gives the nodes' measured lateness.
LOADED_CAN = '\n[can]\ncommand_timeout = "1 s"\nstatus_timeout = "2 s"\n'


def test_the_controller_command_commissions_the_drive_command_as_cia402_master(capsys, tmp_path):
    """Both commands in this process on one virtual channel, in real time: the master boots node 9.

    The drive runs 8 s, the master 3 s half a second later: the drive outlives the master's run
    by seconds however long a loaded machine takes to start it.
    """
    scenario = tmp_path / "rig_a_loaded.toml"
    scenario.write_text(Path(RIG_A_160).read_text(encoding="utf-8") + LOADED_CAN, encoding="utf-8")
    channel = f"pulsectl-test-{uuid.uuid4().hex}"
    plant_args = [
        "plant",
        str(scenario),
        "--profile",
        "cia402",
        "--node-id",
        "9",
        "-i",
        "virtual",
        "-c",
        channel,
    ]
    result = {}
    runner = threading.Thread(
        target=lambda: result.setdefault("code", main([*plant_args, "--duration", "8 s"])), daemon=True
    )
    runner.start()
    time.sleep(0.5)  # the drive first: the master waits for its heartbeat either way
    args = ["controller", str(scenario), "--profile", "cia402", "--drive-node-id", "9", "--node-id", "3"]
    assert main([*args, "-i", "virtual", "-c", channel, "--duration", "3 s", "--json"]) == 0
    runner.join(timeout=60)
    # The drive outlives its master: it loses the connection (0x8130) and takes its safe stop,
    # which its exit status says (EXIT_FAULT_STOP), as a test rig's script would see it.
    assert not runner.is_alive() and result["code"] == EXIT_FAULT_STOP
    captured = capsys.readouterr()
    assert "pulsectl plant: safe stop: the drive tripped" in captured.err
    assert "(code 0x8130)" in captured.err
    out = captured.out
    stats = json.loads(out[out.index("{") : out.rindex("}") + 1])
    late = f"max lateness: master {stats['max_lateness_s']} s"
    assert stats["drive_node_id"] == 9 and stats["node_id"] == 3 and stats["boot"] == "done", (stats, late)
    assert stats["drive_power_state"] == "operation enabled", (
        stats["drive_power_state"],
        stats["reason"],
        late,
    )
    assert stats["drive_nmt_state"] == "OPERATIONAL", late
    assert stats["stop_reason_name"] == "none" and stats["phase"] == "operation", (stats["reason"], late)
    assert stats["sent"]["sdo_rx"] == stats["accepted"]["sdo_tx"] >= 10  # every SDO answered
    assert stats["rejected"] == {}


def test_scenario_faults_of_the_dbc_are_refused_with_the_cia402_profile(capsys, tmp_path):
    text = Path(RIG_A_160).read_text(encoding="utf-8")
    assert "[can]" not in text
    scenario = tmp_path / "faulty.toml"
    scenario.write_text(text + '\n[can]\nfaults = ["DriveCommand:drop@5"]\n', encoding="utf-8")
    for args in (
        ["simulate", str(scenario), "--bus", "virtual", "--profile", "cia402", "--until", "1 s"],
        ["controller", str(scenario), "--profile", "cia402", "-i", "virtual", "-c", "x", "--duration", "1 s"],
        ["plant", str(scenario), "--profile", "cia402", "-i", "virtual", "-c", "x", "--duration", "1 s"],
    ):
        assert main(args) == EXIT_ERROR
        assert "[can] faults act on the DBC's messages and do not apply with --profile cia402" in (
            one_error_line(capsys)
        )


@pytest.mark.parametrize(
    ("node", "flag"),
    [("plant", "--node-id"), ("controller", "--node-id"), ("controller", "--drive-node-id")],
)
def test_a_node_id_without_the_cia402_profile_is_refused_not_ignored(capsys, node, flag):
    for profile in ([], ["--profile", "dbc"]):
        args = [node, RIG_A_160, *profile, flag, "7", "-i", "virtual", "-c", uuid.uuid4().hex]
        assert main([*args, "--duration", "0.1 s"]) == EXIT_ERROR
        err = one_error_line(capsys)
        assert err == (
            f"pulsectl: error: {flag} applies only with --profile cia402 (a CANopen node id; the dbc "
            'profile has none), got "7" with --profile dbc\n'
        )
