"""The sub-commands of ``pulsectl``; each module has ``add_parser(subparsers)`` and sets ``run``."""

from pulsectl.commands import calibrate, dbc, decode, design, eds, fmu, node, report, simulate, sweep, tune

COMMANDS = (design, simulate, node, dbc, eds, decode, tune, sweep, calibrate, report, fmu)
