"""Fixtures of the integration tests: a python-can-remote server on loopback, a short schedule scenario.

The server is started as its own OS process (``python -m can_remote``) bound to
127.0.0.1 only (its default is every interface), on a free port and a channel
unique to the test, and stopped after it.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

LOOPBACK = "127.0.0.1"
#: How long the server may take to accept connections (it imports python-can only).
SERVER_START_TIMEOUT_S = 30.0

#: Rig A with the 160 mm gap (scenarios/rig_a_gap160.toml) on a short fixed schedule.
#: 2.5 m^3 of powder discharge at about 0.5 kg/s while vibrated: nothing empties in a minute.
SHORT_SCHEDULE_TOML = """\
# Two-process test: rig A, 160 mm gap, on a 2 s / 3 s schedule.
name = "Rig A, 160 mm gap, short schedule for the two-process test"

[silo]
fill_volume = "2.5 m^3"

[hopper]
diameter = "600 mm"
gap_width = "160 mm"
outlet_width = "273 mm"
half_angle = "30 deg"
outlet_when_idle = "keeps_flowing"

[powder]
bulk_density = "751 kg/m^3"
porosity = 0.722
permeation_size = "33 um"
internal_friction_angle = "32 deg"
stationary_friction_angle = "40 deg"
wall_friction_angle = "22 deg"
tensile_strength = "814 Pa"
flow_factor = 1.35

[air]
density = "1.2 kg/m^3"
viscosity = "1.8e-5 Pa*s"

[drive]
frequency = "25 Hz"
amplitude = "1 mm"
ramp_up = "0 s"
ramp_down = "0 s"

[control]
psi_max = 0.8
mode = "schedule"
t_op = "{t_op_s} s"
t_idle = "{t_idle_s} s"

[can]
command_timeout = "{command_timeout_s} s"
status_timeout = "{status_timeout_s} s"
"""


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def wait_for_port(port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(
                f"python -m can_remote exited with {proc.returncode} before accepting connections"
            )
        try:
            with socket.create_connection((LOOPBACK, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(
        f"python -m can_remote did not accept connections on {LOOPBACK}:{port} in {timeout_s} s"
    )


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """Terminate one process we started (by its handle), kill it if it does not go."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)


@pytest.fixture
def spawn():
    """``spawn(argv, **popen_kwargs) -> Popen``; every process is stopped after the test, by its handle."""
    procs: list[subprocess.Popen] = []

    def start(argv: list[str], **kwargs) -> subprocess.Popen:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, **kwargs)
        procs.append(proc)
        return proc

    try:
        yield start
    finally:
        for proc in reversed(procs):
            stop_process(proc)


@pytest.fixture
def remote_server(tmp_path: Path, spawn):
    """``ws://127.0.0.1:PORT/`` of a python-can-remote server on a fresh ``virtual`` channel."""
    pytest.importorskip(
        "can_remote", reason="python-can-remote is not installed (pip install python-can-remote)"
    )
    port = free_loopback_port()
    channel = f"pulsectl-it-{uuid.uuid4().hex[:12]}"
    with (tmp_path / "can_remote.log").open("wb") as log:
        proc = spawn(
            [
                sys.executable,
                "-m",
                "can_remote",
                "-i",
                "virtual",
                "-c",
                channel,
                "-H",
                LOOPBACK,
                "-p",
                str(port),
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    wait_for_port(port, proc, SERVER_START_TIMEOUT_S)
    return f"ws://{LOOPBACK}:{port}/"


@pytest.fixture
def short_schedule(tmp_path: Path):
    """Write the short-schedule scenario to tmp_path; returns a function of the schedule times (s)."""

    def write(
        *, t_op_s: float, t_idle_s: float, command_timeout_s: float = 0.06, status_timeout_s: float = 0.1
    ) -> Path:
        path = tmp_path / "short_schedule.toml"
        path.write_text(
            SHORT_SCHEDULE_TOML.format(
                t_op_s=t_op_s,
                t_idle_s=t_idle_s,
                command_timeout_s=command_timeout_s,
                status_timeout_s=status_timeout_s,
            ),
            encoding="utf-8",
        )
        return path

    return write
