"""The one module of pulsectl that opens python-can buses.

Commands take python-can's standard bus flags (:mod:`pulsectl.canbus.options`), ``virtual`` by
default. Nodes and links never open a bus: they get one. The simulated-time bus is
:mod:`pulsectl.canbus.simbus`'s, the CAN logs :mod:`pulsectl.canbus.logs`'.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import uuid
from collections.abc import Iterator

import can
import can.cli

from pulsectl.errors import OptionError, PulsectlError


class BusOpenError(PulsectlError, OSError):
    """A bus could not be opened (no such interface or channel, no driver, no permission)."""


def _check_bus_options(args: argparse.Namespace) -> None:
    """A one-line :class:`OptionError` where ``-b/--bitrate`` or ``--data-bitrate`` is not > 0.

    Whichever the interface: python-can passes the number on unchecked (``virtual`` ignores it,
    as its ``--help`` says; a real interface fails in its own words or not at all).
    """
    for dest, flag in (("bitrate", "-b/--bitrate"), ("data_bitrate", "--data-bitrate")):
        value = getattr(args, dest, None)
        if value is not None and value <= 0:
            raise OptionError(f"{flag} must be a bit rate > 0 bit/s, e.g. 500000, got {value}")


def open_bus(args: argparse.Namespace, **kwargs) -> can.BusABC:
    """The bus the flags name; one line of error where it cannot be opened.

    python-can's configuration files (~/.canrc, CAN_INTERFACE, ...) are not read:
    what the command line says is what is opened. The flags are checked first
    (:func:`_check_bus_options`).
    """
    _check_bus_options(args)
    try:
        return can.cli.create_bus_from_namespace(args, ignore_config=True, **kwargs)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError, ImportError) as exc:
        cause = exc.__cause__ or exc
        where = f"interface {getattr(args, 'interface', None)!r}, channel {getattr(args, 'channel', None)!r}"
        hint = _socketcan_hint(args, cause)
        text = f"cannot open the CAN bus ({where}): {' '.join(str(cause).split())}"
        raise BusOpenError(text + (f"; {hint}" if hint else "")) from exc


def _socketcan_hint(args: argparse.Namespace, cause: BaseException) -> str:
    """What to do where SocketCAN cannot be opened: a kernel without CAN, or no such interface.

    >>> ns = argparse.Namespace(interface="socketcan", channel="vcan0")
    >>> _socketcan_hint(ns, OSError(97, "Address family not supported by protocol")).split(":")[0]
    'this kernel has no SocketCAN (no CAN address family)'
    >>> _socketcan_hint(argparse.Namespace(interface="virtual", channel="x"), OSError(97, "x"))
    ''
    """
    if getattr(args, "interface", None) != "socketcan" or not isinstance(cause, OSError):
        return ""
    setup = (
        f"set up a virtual CAN interface with `sudo modprobe vcan && sudo ip link add dev "
        f"{getattr(args, 'channel', None) or 'vcan0'} type vcan && sudo ip link set up "
        f"{getattr(args, 'channel', None) or 'vcan0'}`"
    )
    if cause.errno == errno.EAFNOSUPPORT:
        return (
            "this kernel has no SocketCAN (no CAN address family): use -i virtual in one process, "
            "-i remote over python-can-remote between processes, or scripts/socketcan_qemu.sh for a "
            "kernel with CAN under QEMU"
        )
    if cause.errno in (errno.ENODEV, errno.ENXIO):
        return f"no such interface: {setup}"
    return ""


@contextlib.contextmanager
def virtual_bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two ends of a fresh in-process ``virtual`` channel that keep the senders' (simulated) timestamps."""
    channel = f"pulsectl-{uuid.uuid4().hex}"
    buses = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True, ignore_config=True)
        for _ in range(2)
    ]
    try:
        yield buses[0], buses[1]
    finally:
        for bus in buses:
            bus.shutdown()
