"""Start-up: ``pulsectl`` imports only the module of the command it runs (issue 24 item 1).

What a process imports is deterministic, unlike its time (benchmarks/bench_startup.py prints that).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from tolerances import ROUNDOFF, assert_close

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
        assert not {"can", "cantools", "canopen", "matplotlib", "tqdm"} & set(got["top"])


def test_design_imports_numpy_and_neither_scipy_nor_pint_nor_simpy():
    """The closed form is numpy; scipy (the ODE, root finders, the shear fit), pint (units
    outside pulsectl.units.KNOWN_UNITS) and simpy (the plant's runs) are imported where used."""
    got = imported("design", "scenarios/rig_a_gap160.toml")
    assert got["status"] == 0
    assert "numpy" in got["top"]
    assert not {"scipy", "pint", "simpy", "dask"} & set(got["top"])


def test_a_scenario_in_units_outside_the_table_imports_pint_and_designs_rig_a_the_same(tmp_path):
    """The table is a shortcut, not a limit: rig A in m, cm and inches is read by pint, and its
    design is rig A's to round-off (the widths are the same lengths, multiplied out differently)."""
    text = (ROOT / "scenarios/rig_a_gap160.toml").read_text(encoding="utf-8")
    written = {
        'diameter = "600 mm"': f'diameter = "{0.6 / 0.0254!r} in"',
        'gap_width = "160 mm"': 'gap_width = "0.16 m"',
        'outlet_width = "273 mm"': 'outlet_width = "27.3 cm"',
    }
    for old, new in written.items():
        assert text.count(old) == 1
        text = text.replace(old, new)
    odd = tmp_path / "rig_a_other_units.toml"
    odd.write_text(text, encoding="utf-8")
    got = imported("design", str(odd))
    assert got["status"] == 0 and "pint" in got["top"]

    def design_json(path: str) -> dict:
        done = subprocess.run(
            [sys.executable, "-m", "pulsectl", "design", path, "--json"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        )
        return json.loads(done.stdout)

    def numbers(tree: object, at: str = "") -> dict[str, float]:
        if isinstance(tree, dict):
            return {k: v for key, sub in tree.items() for k, v in numbers(sub, f"{at}.{key}").items()}
        return {at: tree} if isinstance(tree, float) else {}

    ours = numbers(design_json("scenarios/rig_a_gap160.toml"))
    theirs = numbers(design_json(str(odd)))
    assert len(ours) > 20 and theirs.keys() == ours.keys()
    for key, value in ours.items():
        assert_close(theirs[key], value, ROUNDOFF, key)


_NODE_CHILD = """
import sys
import pulsectl.commands.node as node
from pulsectl.cli import main

def open_bus(args):  # the node's bus opens: what has it imported by then?
    print(sorted(m for m in ("scipy.optimize", "scipy.interpolate", "scipy.integrate") if m in sys.modules))
    raise SystemExit(0)

node.open_bus = open_bus
main(sys.argv[1:])
"""


@pytest.mark.parametrize("node", ["plant", "controller"])
def test_a_node_imports_what_the_model_defers_before_its_bus_opens(node):
    """A real-time node must not stall mid-run on scipy's first import (the plant's event times are
    brentq roots; under load the import outlasted the peer's 1 s timeout): it is done before the bus."""
    done = subprocess.run(
        [sys.executable, "-c", _NODE_CHILD, node, "scenarios/rig_a_gap160.toml", "-i", "virtual"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    deferred = "['scipy.integrate', 'scipy.interpolate', 'scipy.optimize']"
    assert done.stdout.strip().splitlines()[-1] == deferred, done.stdout + done.stderr
