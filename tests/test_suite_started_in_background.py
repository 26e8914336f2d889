"""The Ctrl-C tests pass however the suite was started, also from a shell's background job.

A non-interactive shell starts a background command (``nohup python -m pytest ... &``, a job
under some CI runners) with SIGINT ignored; Python keeps an inherited SIG_IGN, and so does a
pulsectl command (a background job must not die of the terminal's Ctrl-C). The tests that send
SIGINT test a Ctrl-C in a terminal, so the suite puts Python's own handler in place for its run
(the root conftest.py); without it these tests fail whenever the suite is started that way.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Tests that send SIGINT in-process, each to a command that must end with status 130.
SIGINT_TESTS = [
    "tests/pulsectl/test_calibrate.py::test_a_ctrl_c_while_the_set_is_written_lands_after_its_last_file",
    "tests/pulsectl/test_output_sets.py::test_a_signal_after_the_run_without_out_still_exits_130",
]


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_the_sigint_tests_pass_in_a_suite_started_with_sigint_ignored():
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:randomly", *SIGINT_TESTS],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        preexec_fn=_ignore_sigint,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert f"{len(SIGINT_TESTS)} passed" in run.stdout  # each ran, none skipped
