"""The architecture as the folders show it, held against every import the code makes.

Every import counts: at the top of a module, inside a function (a lazy import),
relative (``from . import x``) and through a package (``from pulsectl import
x``). The rooms and what each may import:

- ``plant_model``: the physics and the plant; nothing of pulsectl, can or cantools;
- base (``pulsectl.errors``, ``pulsectl.units``, ``pulsectl.files``): nothing of the other rooms;
- ``control``: the controller and the in-process loop; no bus library;
- ``scenario``: the loader and the adapters to plant and controller;
- ``simulation``: one run; it does not know CAN (the CAN loop is handed to it);
- ``canbus``: the CAN side; it does not know the simulation that may run it;
- ``analysis``, ``report``: on top of the simulation, without CAN;
- ``fmu``: the plant as an FMU, on the simulation, without CAN;
- ``commands`` and ``cli``: wire everything together.

Within ``canbus``, exactly one module speaks cantools (``codec``) and one
opens python-can buses (``bus``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUS_LIBRARIES = {"can", "cantools"}
BASE = {"errors", "units", "files", "__init__"}
#: What each room may import, besides itself and the standard and third-party libraries.
ALLOWED = {
    "plant_model": set(),
    "base": {"plant_model"},
    "control": {"plant_model", "base"},
    "scenario": {"plant_model", "base", "control"},
    "simulation": {"plant_model", "base", "control", "scenario"},
    "canbus": {"plant_model", "base", "control", "scenario"},
    "analysis": {"plant_model", "base", "control", "scenario", "simulation"},
    "report": {"plant_model", "base", "control", "scenario", "simulation", "analysis"},
    "fmu": {"plant_model", "base", "control", "scenario", "simulation"},
    "commands": {"plant_model", "base", "control", "scenario", "simulation", "canbus", "analysis", "report"}
    | {"fmu"},
    "cli": {"plant_model", "base", "commands"},
}
#: Rooms that may import a bus library at all.
BUS_ROOMS = {"canbus", "commands"}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room_of(module: str) -> str | None:
    """The room of a module of this project; None for other libraries."""
    parts = module.split(".")
    if parts[0] == "plant_model":
        return "plant_model"
    if parts[0] != "pulsectl":
        return None
    if len(parts) == 1 or parts[1] in BASE:
        return "base"
    if parts[1] in ("cli", "__main__"):
        return "cli"
    return parts[1]


def is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports, wherever in the file, as absolute dotted names."""
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            found.add(module)
            for alias in node.names:  # `from pulsectl import budget`: the module pulsectl.budget
                if is_module(f"{module}.{alias.name}"):
                    found.add(f"{module}.{alias.name}")
    return found


SOURCES = sorted([*(ROOT / "plant_model").rglob("*.py"), *(ROOT / "pulsectl").rglob("*.py")])


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_each_module_imports_only_what_its_room_may(path):
    room = room_of(module_name(path))
    allowed = ALLOWED[room] | {room}
    wrong = sorted(m for m in imports_of(path) if room_of(m) not in (None, *allowed))
    assert not wrong, f"{room} may not import {wrong}"
    if room not in BUS_ROOMS:
        assert not {m.split(".")[0] for m in imports_of(path)} & BUS_LIBRARIES


def test_plant_model_imports_neither_pulsectl_nor_can():
    for path in (ROOT / "plant_model").rglob("*.py"):
        tops = {m.split(".")[0] for m in imports_of(path)}
        assert not tops & (BUS_LIBRARIES | {"pulsectl"}), path


def test_one_module_speaks_cantools_and_one_opens_buses():
    speaks = {module_name(p) for p in SOURCES if any(m.split(".")[0] == "cantools" for m in imports_of(p))}
    assert speaks == {"pulsectl.canbus.codec"}
    opens = set()
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                if node.func.attr in ("Bus", "ThreadSafeBus", "create_bus_from_namespace"):
                    opens.add(module_name(path))
    assert opens == {"pulsectl.canbus.bus"}


def test_the_checks_see_lazy_relative_and_package_imports(tmp_path, monkeypatch):
    """The import reader finds what the first round's test missed: an import inside a function."""
    package = tmp_path / "pulsectl" / "simulation"
    package.mkdir(parents=True)
    (tmp_path / "pulsectl" / "canbus").mkdir()
    (tmp_path / "pulsectl" / "canbus" / "nodes.py").write_text("")
    (tmp_path / "pulsectl" / "canbus" / "__init__.py").write_text("")
    source = package / "run.py"
    source.write_text(
        "def start():\n    from pulsectl.canbus.nodes import PlantNode\n"
        "from . import outputs\nfrom pulsectl import canbus\n"
    )
    (package / "outputs.py").write_text("")
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    found = imports_of(source)
    assert {"pulsectl.canbus.nodes", "pulsectl.simulation.outputs", "pulsectl.canbus"} <= found
    assert room_of("pulsectl.canbus.nodes") not in ALLOWED["simulation"]


# -- the seams of the contracts and registries ---------------------------------------------


def _calls(path: Path):
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            yield node


def _receiver(node: ast.Attribute) -> str:
    """The last name of what a method is called on: ``self.controller.update`` -> "controller"."""
    value = node.value
    if isinstance(value, ast.Attribute):
        return value.attr
    return value.id if isinstance(value, ast.Name) else ""


def test_no_module_outside_control_runs_a_control_loop():
    """Only control/ asks a controller to decide (``update``) or walks its guard (``decide``): every
    loop, in-process, over the DBC's bus and as a CANopen master, is control.loop.control_process."""
    found = []
    for path in SOURCES:
        if module_name(path).startswith("pulsectl.control"):
            continue
        for call in _calls(path):
            receiver = _receiver(call.func)
            if call.func.attr == "update" and ("controller" in receiver or receiver == "c"):
                found.append(f"{module_name(path)}:{call.lineno} {receiver}.update")
            if call.func.attr == "decide" and "guard" in receiver:
                found.append(f"{module_name(path)}:{call.lineno} {receiver}.decide")
    assert not found, found


def profile_names_in(path: Path) -> list[str]:
    """Each profile name a command's code holds (``pulsectl dbc``'s own sub-command name aside)."""
    from pulsectl.canbus.profiles import PROFILES

    tree = ast.parse(path.read_text(encoding="utf-8"))
    # The sub-command's own name is let pass where it names the sub-command: given to add_parser,
    # to summary() (its help line), or as a key of the COMMANDS table of pulsectl.commands.
    own_name = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and (
            (isinstance(node.func, ast.Attribute) and node.func.attr == "add_parser")
            or (isinstance(node.func, ast.Name) and node.func.id == "summary")
        ):
            own_name.update(id(a) for a in node.args[:1])
        targets = (
            node.targets
            if isinstance(node, ast.Assign)
            else [node.target]
            if isinstance(node, ast.AnnAssign)
            else []
        )
        if any(isinstance(t, ast.Name) and t.id == "COMMANDS" for t in targets) and isinstance(
            node.value, ast.Dict
        ):
            own_name.update(id(k) for k in node.value.keys)
    hits = [
        (node.lineno, node.col_offset, node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and node.value in PROFILES and id(node) not in own_name
    ]
    return [f"{path.name}:{line} {value!r}" for line, _, value in sorted(hits)]


def test_no_command_names_a_profile():
    """The commands ask canbus.profiles.PROFILES: no profile's name stands in a command's code."""
    found = [
        hit
        for path in sorted((ROOT / "pulsectl" / "commands").glob("*.py"))
        for hit in profile_names_in(path)
    ]
    assert not found, found


def test_the_profile_check_can_fail(tmp_path):
    """It sees ``== "cia402"`` and a ``choices`` tuple, and lets a sub-command called dbc pass."""
    source = tmp_path / "cmd.py"
    source.write_text(
        'sub.add_parser("dbc")\nif args.profile == "cia402":\n    pass\nchoices = ("dbc", "cia402")\n'
        'help = summary("dbc")\nCOMMANDS = {"dbc": 1}\nOTHER = {"dbc": 1}\n'
    )
    assert profile_names_in(source) == [
        "cmd.py:2 'cia402'",
        "cmd.py:4 'dbc'",
        "cmd.py:4 'cia402'",
        "cmd.py:7 'dbc'",
    ]


def test_no_capability_is_probed_on_a_controller_or_a_link():
    """The Controller protocol and the links declare what they have: no getattr/hasattr on them."""
    found = []
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                if node.func.id in ("getattr", "hasattr") and node.args:
                    target = ast.unparse(node.args[0])
                    if "controller" in target or target in ("link", "self.link"):
                        found.append(f"{module_name(path)}:{node.lineno} {ast.unparse(node)}")
    assert not found, found
