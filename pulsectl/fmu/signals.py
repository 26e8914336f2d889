"""A run's drive commands as an FMI input signal, for FMPy (``simulate_fmu(input=...)``, ``--input-file``).

:func:`drive_signal` turns the ``command`` events of an in-process run (what its controller
decided, when) into a table of the FMU's inputs with a step at each command: two rows at the
command's time, the values before and after, which is how FMPy marks an input's discontinuity
(it then makes the command's time a communication point); a command at the start is the first
row (FMPy holds a signal's first row, a step there would be lost). :func:`controller_signal` runs the
scenario in process (``pulsectl simulate``'s run) and gives its signal.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from pulsectl.files import write_csv
from pulsectl.fmu.interface import FAULT_RESET, FREQUENCY_SETPOINT, RUN
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.run import Simulation

#: The signal's columns: FMPy's ``time`` and the FMU's inputs.
SIGNAL_COLUMNS = ("time", RUN, FREQUENCY_SETPOINT, FAULT_RESET)
SIGNAL_DTYPE = np.dtype([("time", float), (RUN, bool), (FREQUENCY_SETPOINT, float), (FAULT_RESET, bool)])


def drive_signal(
    events: Iterable[Mapping[str, Any]], *, frequency_hz: float, end_s: float | None = None
) -> np.ndarray:
    """The ``command`` events of a run as the FMU's input signal (a structured array, :data:`SIGNAL_DTYPE`).

    ``frequency_hz`` is the setpoint before the first command (the drive is stopped then);
    ``end_s`` adds a last row that holds the last command to then (FMPy needs two rows at least).

    >>> events = [{"t_s": 0.0, "event": "command", "run": True, "frequency_hz": 25.0},
    ...           {"t_s": 19.6, "event": "command", "run": False, "frequency_hz": 25.0}]
    >>> [(t, run) for t, run, _, _ in drive_signal(events, frequency_hz=25.0).tolist()]
    [(0.0, True), (19.6, True), (19.6, False)]
    """
    rows = [(0.0, False, float(frequency_hz), False)]
    for e in events:
        if e.get("event") != "command":
            continue
        t = float(e["t_s"])
        row = (t, bool(e["run"]), float(e["frequency_hz"]), False)
        if len(rows) == 1 and t == rows[0][0]:
            rows[0] = row  # at the start: FMPy holds a signal's first row, so no step there
            continue
        if rows[-1][0] != t:
            rows.append((t, *rows[-1][1:]))  # the value up to the command: FMPy's step
        rows.append(row)
    if end_s is not None and end_s > rows[-1][0]:
        rows.append((float(end_s), *rows[-1][1:]))
    return np.array(rows, dtype=SIGNAL_DTYPE)


def controller_signal(scenario: Scenario, *, until_s: float | None = None) -> tuple[np.ndarray, float]:
    """The scenario's in-process run (its own controller on its plant): its drive signal and its length, s."""
    result = Simulation(scenario, until_s=until_s).run()
    duration = result.summary["duration_s"]
    return drive_signal(
        result.events or [], frequency_hz=scenario.drive.frequency_hz, end_s=duration
    ), duration


def write_signal(path: str | os.PathLike[str], signal: np.ndarray) -> None:
    """The signal as the CSV ``fmpy simulate --input-file`` reads (booleans 0/1), written whole."""
    write_csv(path, SIGNAL_COLUMNS, [tuple(row) for row in signal.tolist()])
