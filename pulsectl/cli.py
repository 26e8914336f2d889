"""The ``pulsectl`` command: one sub-command a module in :mod:`pulsectl.commands`.

``main(argv) -> int``: expected errors (a bad scenario, a missing file, a bus
that cannot be opened) become one line on stderr and a non-zero exit status;
``--debug`` shows their traceback too. Bugs still show theirs.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from pulsectl import __version__
from pulsectl.commands import COMMANDS, module_of, summary
from pulsectl.commands.options import (
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    DefaultsHelpFormatter,
    stop_on_signal,
)
from pulsectl.errors import OptionError, PulsectlError

log = logging.getLogger("pulsectl")


def build_parser(command: str | None = None, *, every: bool = True) -> argparse.ArgumentParser:
    """The parser of ``pulsectl``: every command's in full, or (``every=False``) only ``command``'s
    (None: none), the others as their line of ``pulsectl --help``, so that only the module of the
    command that runs is imported (start-up: ``pulsectl --help`` imports no command module)."""
    parser = argparse.ArgumentParser(
        prog="pulsectl",
        description="Simulate and control the pulsed discharge of cohesive powder from a vibrating hopper.",
    )
    parser.add_argument("--version", action="version", version=f"pulsectl {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of expected errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    if command is not None and not every:
        module_of(command).add_parser(sub)
    for name in COMMANDS:
        if name in sub.choices:
            continue  # added already, by a module with several commands (plant, controller)
        if every:
            module_of(name).add_parser(sub)
        else:
            sub.add_parser(name, help=summary(name), add_help=False)
    for command in (parser, *sub.choices.values()):
        command.formatter_class = DefaultsHelpFormatter  # every option's default in its --help
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``pulsectl`` command line; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_in(argv), every=False)
    try:
        args, extras = parser.parse_known_args(argv)
    except OptionError as exc:  # an option whose action checks its items (--bus-kwargs)
        print(f"pulsectl: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_ERROR
    if extras:
        parser.error(f"unrecognized arguments: {' '.join(extras)}{_hint(parser, args.command, extras)}")
    import numpy as np  # after the arguments: --help and usage errors need neither numpy nor the model

    from plant_model.errors import ModelError
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        with stop_on_signal():
            if args.debug:
                return int(args.run(args) or 0)
            # Overflow in the model is answered by the loader's bounds or by one error line, not by
            # numpy's warnings (--debug shows them).
            with np.errstate(all="ignore"):
                return int(args.run(args) or 0)
    except BrokenPipeError:
        # The reader went away (`pulsectl ... | head`): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except (PulsectlError, OSError) as exc:
        return _error(args, _one_line(exc))
    except (ModelError, ArithmeticError) as exc:
        # The model met a value it cannot compute with (the loader admits what it can check).
        return _error(args, _model_failure(args, exc))
    except (RuntimeError, ValueError) as exc:
        if not _raised_in(exc, _NUMERIC_LIBRARIES):
            raise  # a bug of ours: its traceback
        return _error(args, _model_failure(args, exc))
    except KeyboardInterrupt:
        print("pulsectl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _hint(parser: argparse.ArgumentParser, command: str, extras: Sequence[str]) -> str:
    """What an unrecognized option was likely meant to be: the command's option given before the
    command (``pulsectl --json design``), or the command's option it is close to (``--output``)."""
    import difflib

    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    known = [o for o in sub._option_string_actions if o.startswith("--")]
    hints = []
    for extra in extras:
        if not extra.startswith("-"):
            continue
        name = extra.split("=", 1)[0]
        if name in sub._option_string_actions:
            hints.append(f"{name} is an option of {command}: it goes after it, pulsectl {command} ... {name}")
            continue
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        if close:
            hints.append(f"{name}: did you mean {close[0]}? (pulsectl {command} --help lists the options)")
    return "".join(f"; {h}" for h in hints)


def _command_in(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names: its first argument that is not an option (the top level's options
    take no value), where that is a command; else None."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


#: Packages whose RuntimeError or ValueError means "the numbers went out of range", not a bug of ours.
_NUMERIC_LIBRARIES = ("scipy", "numpy")


def _error(args: argparse.Namespace, text: str) -> int:
    if args.debug:
        log.exception("pulsectl %s failed", args.command)
    print(f"pulsectl: error: {text}", file=sys.stderr)
    return EXIT_ERROR


def _model_failure(args: argparse.Namespace, exc: BaseException) -> str:
    """One line: which command on which scenario, what failed, and what to do."""
    scenario = getattr(args, "scenario", None)
    subject = f"{args.command} {scenario}" if isinstance(scenario, str) else args.command
    return (
        f"{subject}: the model could not compute this scenario ({type(exc).__name__}: {_one_line(exc)}); "
        "some value is outside the range the equations hold for (--debug shows where)"
    )


def _raised_in(exc: BaseException, packages: tuple[str, ...]) -> bool:
    """True where ``exc``, or an exception it was raised from, was raised inside one of ``packages``.

    SimPy re-raises a process's exception as a copy caused by the original, so the chain counts.
    """
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        tb = current.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        if tb is not None and tb.tb_frame.f_globals.get("__name__", "").split(".")[0] in packages:
            return True
        current = current.__cause__ or current.__context__
    return False


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return " ".join(text.split())
