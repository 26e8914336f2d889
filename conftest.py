"""Root of the test run: the Hypothesis profiles, and files that pytest must not import.

Two Hypothesis profiles:

- ``default`` (what ``python -m pytest`` and ``.ci/run`` use): ``derandomize=True`` and no
  example database, so every run draws the same examples and nothing found in one run is
  replayed in the next; the suite passes or fails the same way on every machine.
- ``explore`` (``python -m pytest --hypothesis-profile=explore``): random seeds and
  :data:`EXPLORE_FACTOR` times the examples of every test, no deadline. Run it before closing
  work on the plant; a failure prints the seed and a ``@reproduce_failure`` blob to pin.

A test's own ``@settings(max_examples=N)`` is its budget under the default profile; under a
profile with more examples it is scaled by ``profile.max_examples / 100`` (see
:func:`pytest_collection_modifyitems`), so that no test caps the exploring profile at its
everyday budget.
"""

from __future__ import annotations

import signal

import pytest
from hypothesis import settings

collect_ignore = ["pulsectl/__main__.py", "pulsectl/report/__main__.py", "benchmarks"]

#: Hypothesis's own default of max_examples; a profile's max_examples over this scales every test.
BASE_EXAMPLES = 100
#: How many times the examples the exploring profile draws.
EXPLORE_FACTOR = 10

settings.register_profile("default", derandomize=True, database=None, max_examples=BASE_EXAMPLES)
settings.register_profile(
    "explore",
    derandomize=False,
    database=None,
    max_examples=EXPLORE_FACTOR * BASE_EXAMPLES,
    deadline=None,
    print_blob=True,
)
settings.load_profile("default")  # --hypothesis-profile=NAME loads another after this module


@pytest.fixture(scope="session", autouse=True)
def sigint_as_in_a_terminal():
    """SIGINT raises KeyboardInterrupt during the run, however the suite was started.

    A suite started in the background by a non-interactive shell (``nohup ... &``, a job under
    some CI runners) inherits SIGINT ignored, and so do the commands it runs in-process and the
    children it starts; a command keeps an ignored SIGINT ignored (as a background job must), so
    every test of what a Ctrl-C does would fail there. The tests are of a Ctrl-C in a terminal:
    Python's own handler for the session (children then start with the default action), and the
    inherited disposition back at the end.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def pytest_collection_modifyitems(config, items):
    """Scale each Hypothesis test's own max_examples by the loaded profile's factor (x1 by default).

    ``@settings(...)`` on a test takes its unset values from the profile loaded when the test
    module was imported (after ``--hypothesis-profile``), so derandomize, database and deadline
    already follow the profile; only an explicit max_examples would hold the profile back.
    """
    profile = settings.default
    factor = profile.max_examples / BASE_EXAMPLES
    for item in items:
        test = getattr(item, "obj", None)
        if not getattr(test, "_hypothesis_internal_settings_applied", False):
            continue  # no @settings: the test runs on the profile itself
        own = test._hypothesis_internal_use_settings
        if hasattr(test, "_declared_max_examples"):
            continue  # a test collected twice (a parametrised one) is scaled once
        test._declared_max_examples = own.max_examples
        if factor > 1.0:
            test._hypothesis_internal_use_settings = settings(
                own, max_examples=round(own.max_examples * factor)
            )
