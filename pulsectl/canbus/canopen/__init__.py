"""The vibrator drive as a CANopen device: a CiA 402 frequency converter in velocity mode ("vl").

- ``drive.eds``: its electronic data sheet (CiA 306), the contract a PLC master imports;
- :mod:`.state_machine`: the CiA 402 power state machine, a pure step function;
- :mod:`.drive`: the node itself, on ``canopen.LocalNode`` over a python-can bus.

Velocities are in rpm of the motor shaft, i.e. the vibration frequency in Hz × 60.
"""

from __future__ import annotations

from importlib.resources import files
from typing import Any

from pulsectl.errors import OptionError, PulsectlError

EDS_NAME = "drive.eds"
#: rpm of the motor shaft per Hz of vibration (one unbalance revolution per vibration period).
RPM_PER_HZ = 60.0


def eds_path() -> str:
    """The path of the shipped EDS (what ``canopen.objectdictionary.import_od`` reads)."""
    return str(files(__package__).joinpath(EDS_NAME))


def eds_text() -> str:
    """The EDS of the simulated drive, as ``pulsectl eds`` prints it."""
    return files(__package__).joinpath(EDS_NAME).read_text(encoding="utf-8")


class ProfileError(PulsectlError, ValueError):
    """A scenario asks for something the CiA 402 profile does not carry."""


def refuse_dbc_faults(scenario: Any) -> None:
    """``[can] faults`` name DBC messages: with the CiA 402 profile they are an error, not ignored."""
    if scenario.can.faults:
        raise ProfileError(
            f"{scenario.source}: [can] faults act on the DBC's messages and do not apply with "
            f"--profile cia402, got {list(scenario.can.faults)}"
        )


def node_id_option(text: str, flag: str = "--node-id") -> int:
    """The value of ``--node-id``: an integer 1-127 (decimal or 0x hex); a one-line OptionError.

    >>> node_id_option("0x10")
    16
    >>> node_id_option("200")
    Traceback (most recent call last):
    ...
    pulsectl.errors.OptionError: --node-id must be a CANopen node id 1-127, got "200"
    """
    try:
        value = int(text, 0)
    except ValueError:
        value = 0
    if not 1 <= value <= 127:
        raise OptionError(f'{flag} must be a CANopen node id 1-127, got "{text}"')
    return value
