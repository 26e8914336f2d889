"""Build a scenario's FMU with pythonfmu: the slave script, the scenario file and its build info inside.

:func:`build_fmu` checks the scenario with the loader first (a bad file is the loader's one-line
error, before anything is written), then lets pythonfmu's ``FmuBuilder`` pack the slave script
(:data:`SLAVE_SCRIPT`, a subclass of :class:`pulsectl.fmu.slave.HopperSlave`), the scenario and
:data:`BUILD_INFO` into ``resources/``, with pythonfmu's prebuilt binaries.
The file is written whole or not at all.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

from pulsectl import __version__
from pulsectl.errors import OutputError, PulsectlError
from pulsectl.scenario.load import load_scenario

#: The module the FMU's binary imports from ``resources/`` (pythonfmu's ``slavemodule.txt``).
SLAVE_MODULE = "pulsectl_hopper"
#: Its text: the class pythonfmu finds is the deepest subclass of Fmi2Slave in it.
SLAVE_SCRIPT = '''"""The pulsectl hopper plant as an FMI 2.0 co-simulation slave (made by `pulsectl fmu`).

Needs a Python with pulsectl installed; the scenario is resources/scenario.toml.
"""

if locals() is not globals():
    # pythonfmu 0.7's loader (findClass) runs this file a second time in this module's namespace, with
    # a fresh locals dict, then releases a reference to the namespace that it does not own (Py_DECREF
    # on PyModule_GetDict's borrowed result): once per instantiation, always after such a run. Take
    # that reference back here, first thing, as an owned reference nobody releases; without it the
    # namespace is freed while the module and its functions still point at it, and the process
    # aborts at exit at the latest (glibc: "corrupted double-linked list"). A reference held in a
    # Python container would not do: it is released again when the container goes at shutdown.
    import ctypes

    ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))

from pulsectl.fmu.slave import HopperSlave


class PulsectlHopper(HopperSlave):
    """The plant of the scenario in this FMU's resources."""
'''
#: The scenario's name inside the FMU.
SCENARIO_FILE = "scenario.toml"
#: The FMU's description of itself in ``resources/``: the scenario file's name and where it came from.
BUILD_INFO = "pulsectl_fmu.json"


class FmuBuildError(PulsectlError, RuntimeError):
    """pythonfmu could not build the FMU (it is missing, or its builder failed)."""


def model_identifier(scenario_path: str | os.PathLike[str]) -> str:
    """The FMU's model identifier: ``pulsectl_`` and the scenario file's stem as a C identifier.

    >>> model_identifier("scenarios/rig_a_gap160.toml")
    'pulsectl_rig_a_gap160'
    >>> model_identifier("my rig-2.toml")
    'pulsectl_my_rig_2'
    """
    return "pulsectl_" + re.sub(r"\W", "_", Path(scenario_path).stem, flags=re.ASCII)


def build_fmu(scenario_path: str | os.PathLike[str], fmu_path: str | os.PathLike[str]) -> Path:
    """Build the FMU of a scenario file at ``fmu_path``; returns that path.

    Raises ScenarioError for a scenario the loader refuses, FmuBuildError where pythonfmu is not
    installed (``pip install pulsectl[fmu]``) or fails, OutputError where the file cannot be written.
    """
    scenario = load_scenario(scenario_path)  # the loader's one-line error before anything is made
    try:
        from pythonfmu import FmuBuilder
    except ImportError as exc:
        raise FmuBuildError(
            "building an FMU needs pythonfmu: pip install 'pulsectl[fmu]' (or pip install pythonfmu)"
        ) from exc
    target = Path(fmu_path)
    if target.suffix != ".fmu":
        raise OutputError(f"-o {target}: an FMU file name must end in .fmu")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = exc.strerror or exc
        raise OutputError(f"-o {target}: cannot make the directory {target.parent}: {reason}") from exc
    with tempfile.TemporaryDirectory(prefix="pulsectl_fmu_") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        script = src / f"{SLAVE_MODULE}.py"
        script.write_text(SLAVE_SCRIPT, encoding="utf-8")
        shutil.copyfile(scenario_path, src / SCENARIO_FILE)
        info = {
            "source": Path(scenario_path).name,
            "scenario": scenario.name,
            "scenario_file": SCENARIO_FILE,
            "model_identifier": model_identifier(scenario_path),
            "pulsectl_version": __version__,
        }
        (src / BUILD_INFO).write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        built = Path(tmp) / f"{info['model_identifier']}.fmu"
        try:
            FmuBuilder.build_FMU(
                script,
                dest=built,
                project_files=[src / SCENARIO_FILE, src / BUILD_INFO],
                canGetAndSetFMUstate=True,
                canSerializeFMUstate=True,
            )
        except (OSError, ValueError, TypeError, ImportError) as exc:
            raise FmuBuildError(f"pythonfmu could not build the FMU of {scenario_path}: {exc}") from exc
        finally:
            # pythonfmu leaves the script's folder on sys.path and its module imported.
            while str(src) in sys.path:
                sys.path.remove(str(src))
            sys.modules.pop(SLAVE_MODULE, None)
        _move_into_place(built, target)
    return target


def _move_into_place(built: Path, target: Path) -> None:
    """Copy the built FMU beside the target and rename it over it: whole or not at all."""
    tmp = target.with_name(f".{target.name}.tmp")
    try:
        shutil.copyfile(built, tmp)
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"-o {target}: cannot write the FMU: {exc.strerror or exc}") from exc
