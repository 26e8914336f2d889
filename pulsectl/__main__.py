"""The ``pulsectl`` command and ``python -m pulsectl``: :func:`pulsectl.cli.main`, imported here.

Importing the commands (numpy, scipy, matplotlib, SimPy, cantools) takes seconds on a loaded
machine, and a user who presses Ctrl-C then gets what a Ctrl-C during a run gives: one line
and exit status 130, not a traceback of the imports. So the console script points here, at a
module with nothing to import but the standard library, and not at ``pulsectl.cli``.
"""

from __future__ import annotations

import signal
import sys

#: As :data:`pulsectl.commands.options.EXIT_INTERRUPTED`, which cannot be imported before the
#: imports this module guards (tests/pulsectl/test_cli_robust.py holds the two equal).
EXIT_INTERRUPTED = 130


def main() -> int:
    """Import the command line and run it; a Ctrl-C while importing is one line and status 130."""
    try:
        from pulsectl.cli import main as cli_main
    except KeyboardInterrupt:
        print("pulsectl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    status = cli_main()
    if status == EXIT_INTERRUPTED:
        # Stopped by a signal: a second one that comes while the interpreter shuts down (GNU timeout
        # sends SIGTERM to the command and then to its group) is let go, as during the clean-up; with
        # the default action back it killed the process and its 130 became -15 (seen under load).
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)
    return status


if __name__ == "__main__":
    sys.exit(main())
