"""python-can's standard bus flags for the commands (``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, ``--bus-kwargs``, :func:`can.cli.add_bus_arguments`), ``virtual`` by default,
and ``--can-log``. Opening the bus they name is :func:`pulsectl.canbus.bus.open_bus`'s.
"""

from __future__ import annotations

import argparse

import can
import can.cli
import can.util

from pulsectl.errors import OptionError

DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "pulsectl"


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus flags, ``virtual`` on channel ``pulsectl`` by default."""
    can.cli.add_bus_arguments(parser, group_title="CAN bus (python-can's flags)")
    parser.set_defaults(interface=DEFAULT_INTERFACE, channel=DEFAULT_CHANNEL)
    # python-can's own help says -i falls back to its configuration files; open_bus never reads them.
    helps = {
        "interface": "python-can interface, e.g. socketcan, pcan, kvaser, vector; python-can's "
        "configuration files (~/.canrc, CAN_INTERFACE, ...) are not read",
        "channel": "channel of the interface, e.g. vcan0 or can0 for socketcan; any name on virtual",
        "bitrate": "bit rate of the bus in bit/s, > 0, e.g. 500000 (default: the interface's own; the "
        "virtual interface has none and ignores it)",
        "data_bitrate": "bit rate of the CAN FD data phase in bit/s, > 0 (the virtual interface ignores it)",
        "fd": "open the bus in CAN FD mode, e.g. to share a bus that carries CAN FD frames; the frames this "
        "node sends keep the format the DBC or the EDS gives them (classical CAN, both)",
    }
    for action in parser._actions:
        if action.dest in helps:
            action.help = helps[action.dest]
        if action.dest == "interface":
            action.metavar = "INTERFACE"  # not the list of every choice; a wrong one still lists them
        if action.dest == "bus_kwargs":
            action.__class__ = BusKwargsAction
            action.metavar = "KEY=VALUE"
            action.help = (
                "keyword arguments of the bus class, e.g. --bus-kwargs app_name=MyCanApp serial=1234 "
                "(values as python-can reads them: 1234 an int, true a bool); each key once, "
                "with a value; repeated --bus-kwargs add up"
            )
    parser.add_argument(
        "--can-log", metavar="FILE", help="record every frame to FILE (.blf or .asc, by extension)"
    )


class BusKwargsAction(argparse.Action):
    """``--bus-kwargs KEY=VALUE ...``, each item checked: a one-line :class:`OptionError` naming the
    item and the rule where it has no ``=``, an empty key or value, a key that is no Python name
    (it becomes a keyword argument) or a key given before. Values as python-can converts them
    (:func:`can.util.cast_from_string`); the items of repeated ``--bus-kwargs`` add up.

    python-can's own action took ``x=`` (an empty string), kept the last of a repeated key and
    answered a bad item without saying what was wrong with it.
    """

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        flag = option_string or "--bus-kwargs"
        kwargs = dict(getattr(namespace, self.dest, None) or {})  # of an earlier --bus-kwargs
        for item in values:
            key, eq, value = item.partition("=")
            rule = ""
            if not eq:
                rule = "has no '=' (each item is KEY=VALUE, e.g. app_name=MyCanApp)"
            elif not key.strip():
                rule = "has an empty key (each item is KEY=VALUE)"
            elif not key.isidentifier():
                rule = "has a key that is not a Python name (letters, digits, _; no digit first)"
            elif not value.strip():
                rule = f"has an empty value (each item is KEY=VALUE: give {key} a value)"
            elif key in kwargs:
                rule = f"repeats the key {key} (given before as {key}={kwargs[key]})"
            if rule:
                raise OptionError(f"{flag} item {item!r} {rule}")
            kwargs[key] = can.util.cast_from_string(value)
        setattr(namespace, self.dest, kwargs)
