"""The README's commands work as written: pulsectl's parse, the python-can and cantools ones run.

The README once told users ``python -m can.player runs/rig_a.blf -i socketcan -c vcan0``,
which python-can 4.6 refuses (its options come before the file). Here every ``pulsectl``
command of the README goes through the real parser, and the replay and decode commands run
on a log this test writes, with python-can's in-process ``virtual`` interface in place of
SocketCAN (no kernel CAN here).
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import uuid
from pathlib import Path

import can
import pytest

from pulsectl.canbus.codec import MessageCodec, dbc_text
from pulsectl.cli import build_parser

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
