"""Start-up: ``pulsectl`` imports only the module of the command it runs (issue 24 item 1).

What a process imports is deterministic, unlike its time (benchmarks/bench_startup.py prints that).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("numpy", "scipy", "pint", "can", "cantools", "canopen", "simpy", "matplotlib", "dask", "tqdm")

_CHILD = """
import contextlib, io, json, sys
from pulsectl.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        status = main(sys.argv[1:])
    except SystemExit as exc:
        status = exc.code
top = sorted({m.split(".")[0] for m in sys.modules})
ours = sorted(m for m in sys.modules if m.startswith("pulsectl."))
print(json.dumps({"status": status, "top": top, "pulsectl": ours}))
"""


def imported(*argv: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_help_imports_no_command_and_no_library():
    got = imported("--help")
    assert got["status"] == 0
    assert not [
        m for m in got["pulsectl"] if m.startswith("pulsectl.commands.") and m != "pulsectl.commands.options"
    ]
    assert not set(HEAVY) & set(got["top"])


@pytest.mark.parametrize("command", ["design", "dbc"])
def test_a_command_imports_its_own_module_and_not_the_others(command):
    argv = [command, "scenarios/rig_a_gap160.toml"] if command == "design" else [command]
    got = imported(*argv)
    assert got["status"] == 0
    commands = {m for m in got["pulsectl"] if m.startswith("pulsectl.commands.")} - {
        "pulsectl.commands.options"
    }
    assert commands == {f"pulsectl.commands.{command}"}
    assert not {"pulsectl.analysis", "pulsectl.simulation"} & {m.rpartition(".")[0] for m in got["pulsectl"]}
    if command == "design":  # the closed form needs no bus library, no plot, no progress bar
        assert not {"can", "cantools", "canopen", "matplotlib", "tqdm"} & set(got["top"])  # (pint takes dask)
