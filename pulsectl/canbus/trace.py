"""A CAN log of the project's DBC read back as the load-cell trace of a discharge.

``pulsectl calibrate --can-log FILE.blf|.asc`` fits to what a rig (or ``pulsectl simulate
--bus virtual --can-log``) put on the bus: ``HopperSensors`` gives the load cells
(``HS_LoadCellMass``, silo plus the volume below the gap) and the level Ψ (``HS_Level``) at
each of its frames, ``DriveStatus`` whether the drive runs (``DS_State`` accelerating or
running). Every frame is judged in order as a receiver judges it (:class:`MessageCodec`: CRC,
length, range, alive counter); a rejected frame is skipped and counted by reason, as
``pulsectl decode`` counts it. Times are from the log's first frame.

The drive's edges: the state changed between the last ``DriveStatus`` of one state and the first
of the other (a 20 ms cycle by the DBC). Where the log also holds the controller's
``DriveCommand`` and the first command asking for the new state (``DC_RunRequest``) falls in
that window, the edge is at that command (a drive acts on a command within its receive tick,
a few ms); otherwise half-way through the window.
"""

from __future__ import annotations

import itertools
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from pulsectl.canbus.codec import REJECTIONS, MessageCodec
from pulsectl.canbus.logs import read_log
from pulsectl.errors import PulsectlError, one_line

#: DS_State values in which the drive is on (it was commanded to run and has not stopped).
DRIVE_ON_STATES = ("accelerating", "running")


class CanTraceError(PulsectlError, ValueError):
    """A log that holds no usable load-cell trace; one line naming the file."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


@dataclass
class SensorTrace:
    """The trace of one log: columns at the accepted ``HopperSensors`` frames, drive edges, rejections.

    ``columns`` has ``t_s``, ``load_cell_mass_kg`` and ``level_psi`` (left out where the level is
    the same in every frame: a rig without a level probe), and ``drive_on`` (0/1, the
    drive's state at each row) where the log holds ``DriveStatus`` frames; ``drive_edges`` lists
    (t_s, on) of every change of the drive, the first at the first ``DriveStatus``.
    """

    path: str
    columns: dict[str, np.ndarray]
    drive_edges: list[tuple[float, bool]] | None
    frames: int
    rejected: Counter[str] = field(default_factory=Counter)
    rejected_by_message: Counter[str] = field(default_factory=Counter)
    #: What the reader left out and why, for the fit's warnings: a log cut short or never closed
    #: (:func:`~pulsectl.canbus.logs.read_log`), a level that never changes.
    notes: list[str] = field(default_factory=list)

    def rejection_text(self) -> str:
        """``"12 HopperSensors frames (10 bad_crc, 2 counter_resync)"``, or "" where none was rejected."""
        if not self.rejected:
            return ""
        by_message = ", ".join(f"{n} {m}" for m, n in sorted(self.rejected_by_message.items()))
        reasons = ", ".join(f"{self.rejected[r]} {r}" for r in REJECTIONS if self.rejected[r])
        return f"{sum(self.rejected.values())} frames ({by_message}; {reasons})"


def read_sensor_trace(path: str) -> SensorTrace:
    """Read ``path`` (BLF, ASC, ...) into a :class:`SensorTrace` (see the module)."""
    codec = MessageCodec()
    on_states = {codec.value_of("DriveStatus", "DS_State", s) for s in DRIVE_ON_STATES}
    t0: float | None = None
    rows: list[tuple[float, float, float]] = []
    status: list[tuple[float, bool]] = []
    requests: list[tuple[float, bool]] = []  # DriveCommand: (t, run requested), at each change
    rejected: Counter[str] = Counter()
    by_message: Counter[str] = Counter()
    frames = 0
    incomplete: list[str] = []  # what read_log finds missing from a cut or unfinished log
    for frame in read_log(path, incomplete):
        frames += 1
        if t0 is None:
            t0 = float(frame.timestamp)
        got = codec.receive(
            frame.arbitration_id,
            bytes(frame.data),
            timestamp=frame.timestamp,
            is_remote=frame.is_remote_frame,
            is_error=frame.is_error_frame,
            is_extended_id=frame.is_extended_id,
            is_fd=frame.is_fd,
        )
        if not got.accepted:
            rejected[got.reason] += 1
            by_message[got.name or f"0x{frame.arbitration_id:X}"] += 1
            continue
        t = float(frame.timestamp) - t0
        if got.name == "HopperSensors":
            rows.append((t, got.signals["HS_LoadCellMass"], got.signals["HS_Level"]))
        elif got.name == "DriveStatus":
            status.append((t, int(got.signals["DS_State"]) in on_states))
        elif got.name == "DriveCommand":
            run = bool(got.signals["DC_RunRequest"])
            if not requests or requests[-1][1] != run:
                requests.append((t, run))
    if len(rows) < 2:
        raise CanTraceError(
            f"{path}: the log has {len(rows)} valid HopperSensors frame{'s' if len(rows) != 1 else ''} "
            f"of {frames} frames; a load-cell trace needs at least 2"
        )
    t, mass, level = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
    if np.any(np.diff(t) <= 0):  # two frames of one instant: keep the last
        keep = np.r_[t[1:] > t[:-1], True]
        t, mass, level = t[keep], mass[keep], level[keep]
    columns = {"t_s": t, "load_cell_mass_kg": mass}
    notes = list(incomplete)
    if np.ptp(level) > 0:
        columns["level_psi"] = level
    else:  # a rig without a level probe sends a constant: no measurement to fit
        notes.append(f"HS_Level is {level[0]:g} in every frame, so the level is not fitted (no level probe?)")
    edges = None
    if status:
        edges = [(0.0, status[0][1])]
        for (t_prev, before), (t_now, now) in itertools.pairwise(status):
            if now != before:
                edges.append((_edge_time(t_prev, t_now, now, requests), now))
        times = np.array([e[0] for e in edges])
        states = np.array([e[1] for e in edges], dtype=float)
        columns["drive_on"] = states[np.searchsorted(times, t, side="right") - 1]
    return SensorTrace(path, columns, edges, frames, rejected, by_message, notes)


def _edge_time(t_prev: float, t_now: float, on: bool, requests: list[tuple[float, bool]]) -> float:
    """When the drive changed to ``on`` between two DriveStatus frames (see the module)."""
    asked = [t for t, run in requests if run == on and t_prev <= t <= t_now]
    return asked[0] if asked else 0.5 * (t_prev + t_now)


__all__ = ["DRIVE_ON_STATES", "CanTraceError", "SensorTrace", "read_sensor_trace"]
