"""The sub-commands of ``pulsectl``: one module each, with ``add_parser(subparsers)`` setting ``run``.

:data:`COMMANDS` names each command's module and its one line of ``pulsectl --help``, so that the
CLI imports only the module of the command it runs (``pulsectl --help`` imports none): a module
imports what its command uses. A new command is one module and one entry here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType


@dataclass(frozen=True)
class Command:
    """Where a sub-command lives and what ``pulsectl --help`` says of it."""

    module: str
    summary: str


#: The sub-commands, in the order of ``pulsectl --help``.
COMMANDS: dict[str, Command] = {
    "design": Command(
        "pulsectl.commands.design", "b_min, both bottlenecks and the Ψ_max pulse schedule, in closed form"
    ),
    "simulate": Command(
        "pulsectl.commands.simulate",
        "simulate the pulsed discharge over time and write its trace, events, summary and plot",
    ),
    "plant": Command(
        "pulsectl.commands.node", "the simulated vibrator drive and hopper sensors, in real time"
    ),
    "controller": Command("pulsectl.commands.node", "the pulse controller, in real time"),
    "dbc": Command(
        "pulsectl.commands.dbc", "print the DBC of the CAN message set (pulsectl dbc > hopper.dbc)"
    ),
    "eds": Command(
        "pulsectl.commands.eds", "print the EDS of the simulated CiA 402 drive (pulsectl eds > drive.eds)"
    ),
    "decode": Command(
        "pulsectl.commands.decode",
        "decode a CAN log (.blf, .asc) with the DBC: signals, units and E2E verdict of every frame",
    ),
    "tune": Command(
        "pulsectl.commands.tune",
        "the t_op/t_idle of highest mean throughput with Ψ <= psi_max in every cycle",
    ),
    "sweep": Command(
        "pulsectl.commands.sweep",
        "the closed-form design over ranges of scenario keys (Fig. 6 for hopper.gap_width)",
    ),
    "calibrate": Command(
        "pulsectl.commands.calibrate",
        "fit scenario keys to your own measurements, with standard errors and identifiability",
    ),
    "report": Command(
        "pulsectl.commands.report", "a one-page, self-contained HTML design report (report.html)"
    ),
    "fmu": Command(
        "pulsectl.commands.fmu",
        "build the plant as an FMI 2.0 co-simulation FMU (for Simulink, CANoe, OpenModelica, FMPy)",
    ),
}


def summary(name: str) -> str:
    """The line ``pulsectl --help`` shows for command ``name`` (its module's parser takes it too)."""
    return COMMANDS[name].summary


def module_of(name: str) -> ModuleType:
    """The module of command ``name``, imported on first use."""
    return importlib.import_module(COMMANDS[name].module)


def modules() -> list[ModuleType]:
    """Every command's module, once each, in the order of :data:`COMMANDS`."""
    return list({command.module: module_of(name) for name, command in COMMANDS.items()}.values())
