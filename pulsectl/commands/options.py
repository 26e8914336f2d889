"""What the sub-commands share: exit statuses, loading a scenario, the parsing of time options."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from pulsectl.errors import OptionError, OutputError, QuantityError

if TYPE_CHECKING:
    from pulsectl.scenario.settings import Scenario

# The options of every command are built for `pulsectl --help`: the loader, the units (pint) and
# the DBC are imported where a command runs, not here (start-up, issue 24).

#: Exit status of an expected error (bad input, missing file).
EXIT_ERROR = 2
#: Exit status after Ctrl-C or SIGTERM, as a shell reports SIGINT.
EXIT_INTERRUPTED = 130
#: ``pulsectl plant`` / ``pulsectl controller``: the node ran to its end but the drive was brought to a
#: safe stop on the way (the plant's drive tripped; the controller stopped for a reason or an alarm that
#: stops the drive), so that a test rig's script sees it without parsing the statistics.
EXIT_FAULT_STOP = 3


def interrupted(kept: tuple[int, int, str, Path] | None = None) -> int:
    """Say on stderr that the command was stopped, and what it kept: ``(done, of, what, file)``.

    ``pulsectl: interrupted; wrote 17 of 20 truths to out/truths.csv``; returns :data:`EXIT_INTERRUPTED`.
    """
    text = "" if kept is None else "; wrote {} of {} {} to {}".format(*kept)
    print(f"pulsectl: interrupted{text}", file=sys.stderr)
    return EXIT_INTERRUPTED


def load_checked(path: str) -> Scenario:
    """:func:`~pulsectl.scenario.load.load_scenario`, and its ``[can] faults`` against the DBC.

    The loader knows no DBC; every command checks the faults here, so that a misspelt
    message is a one-line error whichever command reads the file, not only one on a bus.
    """
    from pulsectl.canbus.faults import scenario_faults
    from pulsectl.scenario.load import load_scenario

    scenario = load_scenario(path)
    scenario_faults(scenario)
    return scenario


def with_plant_faults(scenario, faults, where: str = "--fault"):
    """``scenario`` with the plant's faults of ``--fault`` added to its ``[faults] plant``.

    A fault on a sensor the plant does not have (a fourth level switch, an unweighed hopper) is a
    one-line :class:`OptionError`: it would never apply.
    """
    import dataclasses

    from pulsectl.scenario.settings import FaultSettings

    if not faults:
        return scenario
    n = len(scenario.sensors.level_switches)
    for f in faults:
        index = f.switch_index()
        if f.target.startswith("level_switch") and (n == 0 or (index is not None and index >= n)):
            raise OptionError(
                f"{where} {f.target}:{f.kind}: the scenario's [sensors] level_switches has {n} switch(es), "
                "so the fault would never apply"
            )
        if f.target == "hopper_load_cells" and not scenario.sensors.hopper_load_cells:
            raise OptionError(
                f"{where} {f.target}:{f.kind}: the scenario's [sensors] hopper_load_cells is false, "
                "so the fault would never apply"
            )
    return dataclasses.replace(scenario, faults=FaultSettings(plant=(*scenario.faults.plant, *faults)))


def out_dir_option(text: str | None) -> Path | None:
    """``--out DIR`` of ``tune``, ``sweep``, ``calibrate`` and ``simulate --truths``, made with its
    parents; None without the option. An empty name, a file or a folder that cannot be made is one
    line naming ``--out`` (``simulate``'s one run checks its own, see :mod:`pulsectl.simulation.outputs`).
    """
    if text is None:
        return None
    if not text:
        raise OptionError("--out must name a directory, got the empty string")
    out = Path(text)
    if out.exists() and not out.is_dir():
        raise OptionError(f"--out {text}: is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {text}: cannot make the directory: {exc.strerror or exc}") from exc
    return out


def time_option(flag: str, text: str | None, *, allow_zero: bool = False) -> float | None:
    """The seconds of a time option such as ``--until 2h``; a one-line :class:`OptionError` naming the flag.

    The time must be > 0 s, or >= 0 s with ``allow_zero`` (``tune --resolution "0 s"``: none).

    >>> time_option("--until", "10min")
    600.0
    >>> time_option("--until", "0 s")
    Traceback (most recent call last):
    ...
    pulsectl.errors.OptionError: --until must be > 0 s, got "0 s"
    >>> time_option("--resolution", "-1 s", allow_zero=True)
    Traceback (most recent call last):
    ...
    pulsectl.errors.OptionError: --resolution must be >= 0 s, got "-1 s"
    """
    if text is None:
        return None
    from pulsectl.units import parse_quantity

    try:
        seconds = parse_quantity(text, "time")
    except QuantityError as exc:
        raise OptionError(f"{flag} {exc.reason}") from exc
    if not (seconds >= 0.0 if allow_zero else seconds > 0.0):
        raise OptionError(f'{flag} must be {">=" if allow_zero else ">"} 0 s, got "{text}"')
    return seconds


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Help that ends each option's text with ``(default: X)`` where it has a default.

    Unlike :class:`argparse.ArgumentDefaultsHelpFormatter` it leaves out the defaults that
    mean "not given" (None, False and an empty list), and an option whose help already
    says ``%(default)s`` keeps its own wording.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or not shows_default(action):
            return text
        return f"{text} (default: %(default)s)"


def shows_default(action: argparse.Action) -> bool:
    """True where ``--help`` must show the option's default: not None, False, an empty list or suppressed."""
    default = action.default
    if default is None or default is False or default is argparse.SUPPRESS:
        return False
    return not (isinstance(default, list | tuple) and not default)


@contextlib.contextmanager
def stop_on_signal() -> Iterator[None]:
    """While inside, the first SIGINT or SIGTERM raises KeyboardInterrupt; the next ones are let go.

    Every command stops on SIGTERM as on Ctrl-C: ``finally`` blocks flush and close (a node's CAN
    log, a pool's workers), a command that keeps its partial results keeps them, the exit status
    is :data:`EXIT_INTERRUPTED`. Once stopping, a second signal (``timeout`` sends SIGTERM to the
    command and then to its group; an impatient second Ctrl-C) would break off that clean-up and
    lose what it was saving, so it is noted on stderr and let go (SIGKILL still ends the process).
    Outside the main thread, where no handler can be set, a no-op.
    """
    stopping = False

    def handler(signum, frame):
        nonlocal stopping
        if not stopping:
            stopping = True
            raise KeyboardInterrupt
        print("pulsectl: already stopping (SIGKILL ends it at once)", file=sys.stderr)

    # A SIGINT ignored from the start (a shell's background job) stays ignored.
    signums = [signal.SIGTERM]
    if signal.getsignal(signal.SIGINT) != signal.SIG_IGN:
        signums.append(signal.SIGINT)
    try:
        old = {signum: signal.signal(signum, handler) for signum in signums}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for signum, previous in old.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)


@contextlib.contextmanager
def signals_held(*signums: int) -> Iterator[None]:
    """Hold SIGINT and SIGTERM (or ``signums``) back for the block; each is taken after it.

    For the few writes that make one output set: a Ctrl-C lands before the first file or after
    the last, never between them. The signals are caught by a Python handler (which always runs
    in the main thread, whichever thread the kernel chose) and passed to the handler that was
    there before, once each, when the block ends; a default action is re-raised by the signal
    itself. Outside the main thread, where no handler can be set, a no-op.
    """
    signums = signums or (signal.SIGINT, signal.SIGTERM)
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum: int, _frame) -> None:
        if signum not in caught:
            caught.append(signum)

    previous = {signum: signal.signal(signum, hold) for signum in signums}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        for signum in caught:
            handler = previous[signum]
            if callable(handler):
                handler(signum, None)
            elif handler in (signal.SIG_DFL, None):
                os.kill(os.getpid(), signum)
