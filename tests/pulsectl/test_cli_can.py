"""The CAN commands: ``pulsectl dbc``, the nodes' bus errors, ``simulate --bus virtual``."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import can
import cantools
import pytest

from pulsectl.canbus.codec import dbc_text
from pulsectl.canbus.nodes import BusError, PollingSource
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.commands.options import EXIT_FAULT_STOP

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = str(ROOT / "scenarios" / "rig_a_gap160.toml")


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pulsectl: error: "), err
    return err


def test_dbc_prints_the_shipped_wire_contract(capsys):
    assert main(["dbc"]) == 0
    out = capsys.readouterr().out
    assert out == dbc_text()
    db = cantools.database.load_string(out, database_format="dbc")
    assert {m.name for m in db.messages} == {
        "DriveCommand",
        "DriveStatus",
        "HopperSensors",
        "HopperWeight",
        "ControllerStatus",
    }


@pytest.mark.parametrize("node", ["plant", "controller"])
def test_an_interface_that_cannot_be_opened_is_one_line(capsys, node):
    """No kernel CAN here (and on machines without vcan0): socketcan cannot open."""
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("vcan0 exists here")
    assert main([node, RIG_A_160, "-i", "socketcan", "-c", "vcan0", "--duration", "1 s"]) == EXIT_ERROR
    err = one_error_line(capsys)
    assert "cannot open the CAN bus" in err and "socketcan" in err and "vcan0" in err
    # This kernel has no CAN at all (errno 97): the line says what to use instead.
    assert "this kernel has no SocketCAN" in err and "scripts/socketcan_qemu.sh" in err


def test_a_node_that_ends_in_a_safe_stop_exits_with_its_own_status(capsys):
    """A plant whose DriveStatus stops at 0.5 s (an injected fault) and its controller, on one virtual
    channel: the controller stops on the silent drive and the plant's drive trips once the commands
    end; each run ends in a safe stop, and each exit status says so (a test rig's script sees it)."""
    import threading

    channel = f"safe-stop-{uuid.uuid4().hex[:8]}"
    bus = ["-i", "virtual", "-c", channel]
    codes: dict[str, int] = {}
    argv = ["plant", RIG_A_160, *bus, "--fault", "DriveStatus:drop@0.5-60", "--duration", "2 s"]
    plant = threading.Thread(target=lambda: codes.setdefault("plant", main(argv)), daemon=True)
    plant.start()
    codes["controller"] = main(["controller", RIG_A_160, *bus, "--duration", "1.5 s"])
    plant.join(timeout=30)
    err = capsys.readouterr().err
    assert codes == {"controller": EXIT_FAULT_STOP, "plant": EXIT_FAULT_STOP}, (codes, err)
    assert "pulsectl controller: safe stop: stop reason drive_silent" in err
    assert "pulsectl plant: safe stop: the drive tripped" in err


def test_a_log_of_unknown_format_is_refused_before_the_bus_opens(capsys, tmp_path):
    assert (
        main(["plant", RIG_A_160, "--can-log", str(tmp_path / "frames.txt"), "--duration", "1 s"])
        == EXIT_ERROR
    )
    assert "--can-log must end in .blf or .asc" in one_error_line(capsys)


@pytest.mark.parametrize("command", [["plant", "--duration", "1 s"], ["simulate", "--bus", "virtual"]])
def test_a_log_whose_folder_cannot_be_made_names_can_log(capsys, tmp_path, command):
    """The folder of --can-log is made if missing; where it cannot be (a file in the way), one line."""
    (tmp_path / "a_file").write_text("not a folder", encoding="utf-8")
    log = tmp_path / "a_file" / "run" / "frames.blf"
    assert main([command[0], RIG_A_160, "--can-log", str(log), *command[1:]]) == EXIT_ERROR
    err = one_error_line(capsys)
    assert err.startswith(f"pulsectl: error: --can-log: cannot write {log}: "), err
    assert not log.parent.exists()


@pytest.mark.parametrize("node", ["plant", "controller"])
def test_a_bus_that_cannot_be_opened_leaves_no_log_file(capsys, tmp_path, node):
    """The bus is opened before --can-log makes its file: no empty log of a run that never was."""
    log = tmp_path / "frames.blf"
    argv = [node, RIG_A_160, "-i", "socketcan", "-c", "nosuchcan0", "--can-log", str(log)]
    argv += ["--duration", "1 s"]
    assert main(argv) == EXIT_ERROR
    assert "cannot open the CAN bus" in one_error_line(capsys)
    assert not log.exists()


def test_faults_need_the_virtual_bus(capsys):
    assert main(["simulate", RIG_A_160, "--until", "5 s", "--fault", "DriveCommand:drop"]) == EXIT_ERROR
    assert "need --bus virtual" in one_error_line(capsys)


def test_a_bad_fault_spec_is_one_line(capsys):
    assert main(["simulate", RIG_A_160, "--bus", "virtual", "--fault", "DriveCommand:explode"]) == EXIT_ERROR
    assert "fault kind must be one of" in one_error_line(capsys)


def test_simulate_over_the_virtual_bus_with_a_fault_and_a_log(capsys, tmp_path):
    log = tmp_path / "loop.asc"
    code = main(
        [
            "simulate",
            RIG_A_160,
            "--bus",
            "virtual",
            "--until",
            "3 s",
            "--no-progress",
            "--json",
            "--can-log",
            str(log),
            "--fault",
            "DriveCommand:drop@1",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["bus"] == "virtual"
    assert summary["can"]["drive_faults"][0]["code"] == 1  # the command timeout
    frames = list(can.LogReader(str(log)))
    assert len(frames) > 100 and all(f.arbitration_id in (0x101, 0x181, 0x201, 0x301) for f in frames)


class VanishingBus(can.BusABC):
    """A bus whose device went away: every receive raises, as python-can's interfaces do."""

    def __init__(self):
        super().__init__(channel="gone")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("device disconnected")

    def _recv_internal(self, timeout):
        raise can.CanOperationError("device disconnected")


def test_a_bus_that_goes_away_is_a_bus_error():
    bus = VanishingBus()
    try:
        with pytest.raises(BusError, match="device disconnected"):
            PollingSource(bus).drain()
    finally:
        bus.shutdown()


@pytest.mark.parametrize("node", ["plant", "controller"])
@pytest.mark.parametrize(("flag", "value"), [("-b", "0"), ("--bitrate", "-500000"), ("--data-bitrate", "0")])
def test_a_bit_rate_not_above_zero_is_one_line_and_leaves_no_log(capsys, tmp_path, node, flag, value):
    log = tmp_path / "frames.blf"
    args = [node, RIG_A_160, flag, value, "--fd", "--can-log", str(log), "--duration", "0.1 s"]
    assert main(args) == EXIT_ERROR
    name = "-b/--bitrate" if flag in ("-b", "--bitrate") else "--data-bitrate"
    err = one_error_line(capsys)
    assert err == f"pulsectl: error: {name} must be a bit rate > 0 bit/s, e.g. 500000, got {int(value)}\n"
    assert not log.exists()


def test_bit_rate_and_fd_on_the_virtual_bus_are_taken_and_the_frames_stay_classical(capsys, tmp_path):
    """virtual ignores -b; --fd opens the bus in FD mode, and what the node sends keeps the DBC's format."""
    log = tmp_path / "frames.blf"
    args = ["plant", RIG_A_160, "-b", "250000", "--fd", "--can-log", str(log), "--duration", "0.3 s"]
    assert main([*args, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "until"
    frames = list(can.LogReader(str(log)))
    assert frames and not any(f.is_fd for f in frames)
    assert main(["decode", str(log)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"{len(frames)} frames: {len(frames)} ok"
