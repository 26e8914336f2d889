"""The README's commands work as written: pulsectl's parse, the python-can and cantools ones run.

The README once told users ``python -m can.player runs/rig_a.blf -i socketcan -c vcan0``,
which python-can 4.6 refuses (its options come before the file). Here every ``pulsectl``
command of the README goes through the real parser, and the replay and decode commands run
on a log this test writes, with python-can's in-process ``virtual`` interface in place of
SocketCAN (no kernel CAN here). The two-process commands (a python-can-remote server on
loopback, ``pulsectl plant`` and ``pulsectl controller`` as its clients) are checked against
each other in the default suite and run as written, on a free port, by a slow test.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest

from pulsectl.canbus.codec import MessageCodec, dbc_text
from pulsectl.cli import build_parser
from pulsectl.commands.options import EXIT_FAULT_STOP

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def shell_lines(prefix: str) -> list[str]:
    """Commands in the README's indented blocks that start with ``prefix`` (a leading ``$ `` dropped)."""
    out = []
    for line in README.splitlines():
        m = re.match(rf"^ {{4}}(?:\$ )?({re.escape(prefix)}.*)$", line)
        if m:
            out.append(re.split(r"\s{2,}#", m[1])[0].strip())
    return out


def inline(prefix: str) -> list[str]:
    """Commands quoted inline in backticks that start with ``prefix``."""
    return re.findall(rf"`({re.escape(prefix)}[^`]*)`", README)


def test_every_pulsectl_command_of_the_readme_parses_and_names_files_that_exist():
    commands = shell_lines("pulsectl ")
    assert len(commands) >= 8
    for command in commands:
        argv = shlex.split(command.split(" > ")[0])[1:]
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # argparse's way to refuse
            pytest.fail(f"README command does not parse ({exc.code}): {command}")
        scenario = getattr(args, "scenario", None)
        if scenario is not None:
            assert (ROOT / scenario).is_file(), command


@pytest.fixture
def small_log(tmp_path) -> Path:
    """A BLF of three protected frames, 10 ms apart."""
    codec = MessageCodec()
    path = tmp_path / "rig_a.blf"
    with can.Logger(str(path)) as logger:
        for k in range(3):
            frame_id, data = codec.encode(
                "DriveCommand", DC_RunRequest=1, DC_FaultReset=0, DC_TargetFrequency=25.0
            )
            logger(
                can.Message(
                    timestamp=1.0 + 0.01 * k, arbitration_id=frame_id, data=data, is_extended_id=False
                )
            )
    return path


def run(argv: list[str], **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=ROOT, **kwargs)


def test_the_readme_replay_command_runs_on_the_virtual_interface(small_log):
    (command,) = [c for c in shell_lines("python -m can.player ")]
    argv = shlex.split(command)
    assert argv[-1] == "runs/rig_a.blf"
    argv[argv.index("socketcan")] = "virtual"
    argv[argv.index("vcan0")] = f"readme-{uuid.uuid4().hex}"
    argv[-1] = str(small_log)
    done = run([sys.executable, *argv[1:]])
    assert done.returncode == 0, done.stderr
    # The order the README once gave is the one python-can refuses: the check can fail.
    wrong = [
        sys.executable,
        "-m",
        "can.player",
        str(small_log),
        "-i",
        "virtual",
        "-c",
        argv[argv.index("-c") + 1],
    ]
    assert run(wrong).returncode != 0


def test_the_readme_logconvert_and_cantools_decode_commands_run(small_log, tmp_path):
    (convert,) = inline("python -m can.logconvert ")
    (decode,) = inline("cantools decode ")
    assert shlex.split(convert)[3:] == ["runs/rig_a.blf", "runs/rig_a.log"]
    log = tmp_path / "rig_a.log"
    done = run([sys.executable, "-m", "can.logconvert", str(small_log), str(log)])
    assert done.returncode == 0, done.stderr
    dbc = tmp_path / "hopper.dbc"
    dbc.write_text(dbc_text(), encoding="utf-8")
    words = shlex.split(decode)
    assert words[:3] == ["cantools", "decode", "hopper.dbc"] and words[3:] == ["<", "runs/rig_a.log"]
    with log.open(encoding="utf-8") as stdin:
        done = run([sys.executable, "-m", "cantools", "decode", str(dbc)], stdin=stdin)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("DriveCommand(") == 3 and "DC_TargetFrequency: 25.0 Hz" in done.stdout


def test_the_readme_cia402_excerpt_is_what_the_commands_print(tmp_path, capsys):
    """The decoded CANopen lines of the simulated run in the README are those the code prints now."""
    from pulsectl.cli import main

    (sim,) = [c for c in shell_lines("pulsectl simulate ") if "--profile cia402" in c]
    (dec,) = [c for c in shell_lines("pulsectl decode ") if "--profile cia402" in c and "cia402.blf" in c]
    log = tmp_path / "cia402.blf"
    argv = [str(log) if a == "runs/cia402.blf" else a for a in shlex.split(sim)[1:]]
    assert "runs/cia402.blf" in sim and main([*argv, "--no-progress"]) == 0
    capsys.readouterr()
    assert main([str(log) if a == "runs/cia402.blf" else a for a in shlex.split(dec)[1:]]) == 0
    printed = set(capsys.readouterr().out.splitlines())
    excerpt = [
        line[4:]
        for line in README.splitlines()
        if re.match(r"^ {4}\s+\d{1,3}\.\d{6}  0x[0-9A-F]{3}  ", line)  # simulated times, not wall-clock
    ]
    assert len(excerpt) >= 15
    missing = [line for line in excerpt if line not in printed]
    assert not missing, missing


def test_the_readme_fmu_walk_through_runs(tmp_path):
    """Build, inspect, simulate and plot as the README's FMU section writes them (runs/ in a temporary
    folder): the FMU is made, fmpy reads and runs it on the input file, the plot is drawn."""
    pytest.importorskip("pythonfmu")
    pytest.importorskip("fmpy")
    import csv

    def here(command: str) -> list[str]:
        return [str(tmp_path / w) if w.startswith("runs/") else w for w in shlex.split(command)[1:]]

    (build,) = shell_lines("pulsectl fmu ")
    (info,) = shell_lines("fmpy info ")
    (simulate,) = shell_lines("fmpy simulate ")
    for argv in (
        [sys.executable, "-m", "pulsectl", *here(build)],
        [sys.executable, "-m", "fmpy", *here(info)],
    ):
        done = run(argv)
        assert done.returncode == 0, done.stderr
    assert "drive.run" in done.stdout and "Co-Simulation" in done.stdout
    done = run([sys.executable, "-m", "fmpy", *here(simulate)])
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "runs" / "rig_a_fmu.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["time"]) == pytest.approx(400.0)
    assert max(float(r["psi"]) for r in rows) > 0.5  # it pulsed
    lines = README.splitlines()
    start = lines.index("    import csv")
    end = next(i for i in range(start, len(lines)) if lines[i].startswith("    fig.savefig("))
    script = "\n".join(line[4:] for line in lines[start : end + 1]).replace('"runs/', f'"{tmp_path}/runs/')
    exec(compile(script, "README.md", "exec"), {})
    assert (tmp_path / "runs" / "rig_a_fmu.png").stat().st_size > 0


def two_process_commands() -> tuple[list[str], list[str], list[str]]:
    """The README's server, plant and controller commands of the two-process run, as words."""
    (server,) = shell_lines("python -m can_remote ")
    nodes = {
        node: [c for c in shell_lines("pulsectl ") if f" {node} " in c and " -i remote " in c]
        for node in ("plant", "controller")
    }
    assert [len(v) for v in nodes.values()] == [1, 1], nodes
    return shlex.split(server), shlex.split(nodes["plant"][0]), shlex.split(nodes["controller"][0])


def option(words: list[str], flag: str) -> str:
    return words[words.index(flag) + 1]


def test_the_readme_two_process_commands_meet_on_one_loopback_server():
    """The nodes' ``-c ws://HOST:PORT/`` is the server's ``-H``/``-p``, and the server binds loopback only."""
    server, plant, controller = two_process_commands()
    assert server[:3] == ["python", "-m", "can_remote"]
    assert option(server, "-i") == "virtual" and option(server, "-H") == "127.0.0.1"
    url = f"ws://127.0.0.1:{int(option(server, '-p'))}/"
    for words in (plant, controller):
        assert option(words, "-i") == "remote" and option(words, "-c") == url, words
    # The plant outlives the controller: the README's exit status 3 needs the plant's trip.
    durations = [shlex.split(option(w, "--duration")) for w in (plant, controller)]
    minutes = [float(n) for n, unit in durations if unit == "min"]
    assert len(minutes) == 2 and minutes[0] > minutes[1], durations


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_the_readme_two_process_run_works_as_written(tmp_path):
    """Server, plant and controller as the README writes them (a free port, a fresh channel, runs/ in a
    temporary folder, shorter durations): every command the controller sent reaches the plant, the
    controller ends on its --duration (or, on a machine too loaded for the DBC's 60/100 ms timeouts, in a
    safe stop it names), and the plant, which outlives it, trips on the command timeout and exits 3."""
    pytest.importorskip("can_remote", reason="no python-can-remote here (pip install python-can-remote)")
    import cantools

    startup_s = float(os.environ.get("PULSECTL_TEST_STARTUP_S", "7"))
    controller_s = 6.0
    plant_s = controller_s + 4 * startup_s
    server, plant, controller = two_process_commands()
    port, channel = str(free_loopback_port()), f"readme-{uuid.uuid4().hex[:12]}"
    readme_port = option(server, "-p")

    def here(words: list[str], duration_s: float | None = None) -> list[str]:
        out = [w.replace(f":{readme_port}/", f":{port}/") for w in words]
        out = [str(tmp_path / w) if w.startswith("runs/") else w for w in out]
        if duration_s is not None:
            out[out.index("--duration") + 1] = f"{duration_s} s"
        return out

    server_argv = here(server)
    server_argv[server_argv.index("-p") + 1] = port
    server_argv[server_argv.index("-c") + 1] = channel
    procs: list[subprocess.Popen] = []
    paths = [str(ROOT), os.environ.get("PYTHONPATH")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))

    def start(argv: list[str], name: str) -> subprocess.Popen:
        with (tmp_path / f"{name}.out").open("wb") as out, (tmp_path / f"{name}.err").open("wb") as err:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, cwd=ROOT, env=env)
        procs.append(proc)
        return proc

    def text(name: str) -> str:
        return (tmp_path / name).read_text(encoding="utf-8", errors="replace")

    drive_status = cantools.database.load_string(dbc_text(), database_format="dbc").get_message_by_name(
        "DriveStatus"
    )
    try:
        srv = start([sys.executable, *server_argv[1:]], "server")
        deadline = time.monotonic() + 30.0
        while True:
            assert srv.poll() is None, f"the server exited with {srv.returncode}: {text('server.err')}"
            try:
                socket.create_connection(("127.0.0.1", int(port)), timeout=0.2).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "the server accepted no connection in 30 s"
                time.sleep(0.05)
        plant_proc = start([sys.executable, "-m", "pulsectl", *here(plant, plant_s)[1:]], "plant")
        url = f"ws://127.0.0.1:{port}/"
        monitor = can.Bus(interface="remote", channel=url, ignore_config=True)
        try:
            deadline = time.monotonic() + max(30.0, 5 * startup_s)
            while True:
                assert plant_proc.poll() is None, f"the plant exited early: {text('plant.err')}"
                assert time.monotonic() < deadline, "the plant sent no DriveStatus (PULSECTL_TEST_STARTUP_S)"
                msg = monitor.recv(timeout=0.2)
                if msg is not None and msg.arbitration_id == drive_status.frame_id:
                    break
        finally:
            monitor.shutdown()
        ctl = start([sys.executable, "-m", "pulsectl", *here(controller, controller_s)[1:]], "controller")
        ctl_code = ctl.wait(timeout=controller_s + 10 * startup_s + 60.0)
        if plant_proc.poll() is not None:
            pytest.fail(f"the plant's {plant_s} s ended before the controller did (PULSECTL_TEST_STARTUP_S)")
        plant_code = plant_proc.wait(timeout=plant_s + 60.0)
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)

    plant_err, ctl_err = text("plant.err"), text("controller.err")
    assert plant_code == EXIT_FAULT_STOP, f"plant exited {plant_code}:\n{plant_err[-2000:]}"
    # DS_FaultCode 1: no valid DriveCommand within the command timeout.
    assert "safe stop: the drive tripped" in plant_err and "(code 0x0001)" in plant_err, plant_err[-2000:]
    stats = json.loads(text("controller.out"))
    if ctl_code == 0:
        assert stats["status"] == "until" and stats["stop_reason_name"] == "none", stats
    else:  # the DBC's 60/100 ms timeouts missed on a loaded scheduler: a safe stop, said so
        assert ctl_code == EXIT_FAULT_STOP and "safe stop" in ctl_err, (ctl_code, ctl_err[-2000:])
    (log,) = [w for w in here(plant) if w.endswith(".blf")]
    drive_command = cantools.database.load_string(dbc_text(), database_format="dbc").get_message_by_name(
        "DriveCommand"
    )
    received = [m for m in can.LogReader(log) if m.arbitration_id == drive_command.frame_id]
    assert stats["sent"]["DriveCommand"] == len(received) > 0.8 * controller_s / 0.02
