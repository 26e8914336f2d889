"""The files of ``pulsectl simulate --out DIR``: one run's set, whole, swapped in at the end.

An :class:`OutputSet` writes, for one run:

- ``trace.csv``: one row per trace row (samples and every event instant), the
  columns of :data:`plant_model.plant.TRACE_COLUMNS`; booleans as 0/1, floats
  at full (repr) precision. Rows are written as the plant makes them, so a run
  holds none of them in memory.
- ``events.jsonl``: one :class:`plant_model.plant.PlantEvent` dict a line, also streamed.
- ``summary.json``: the run's summary (SI units), NaN and infinity as ``null``.
- ``plot.png``: Ψ, drive frequency, ṁ_I and ṁ_II, and the silo mass over time,
  drawn from a second pass over ``trace.csv`` (decimated to the extremes per
  pixel column on long runs, so that peaks survive).

One run's files only
--------------------
An :class:`OutputSet` is a :class:`pulsectl.files.FileSet` whose directory is the run's alone
(``others="refuse"``): all files go into a staging directory beside DIR (same file system),
``.DIR.pulsectl-new.PID.TOKEN``, which is flushed and fsynced before :meth:`OutputSet.commit`
swaps it in with two renames: DIR (an earlier run's set, if any) to
``.DIR.pulsectl-old.PID.TOKEN``, then the staging directory to DIR, then the old set is removed.
DIR therefore holds the old set or the new one, each whole, never a mix, and never a stale
``plot.png`` beside a new trace.

The one window that is not atomic lies between the two renames: there DIR is
missing and both sets are whole under their hidden names. The next run on the
same DIR finds that state and rolls back (renames the old set to DIR), then
removes every leftover of its naming pattern whose process is gone: a killed
run's staging directory or a half-removed old set.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from plant_model.plant import TRACE_COLUMNS
from pulsectl.files import FileSet, atomic_write, dumps_json, new_figure

if TYPE_CHECKING:
    from pulsectl.simulation.run import SimulationResult

__all__ = [
    "FILE_NAMES",
    "OutputSet",
    "PlotStopped",
    "draw_cycle_plot",
    "steady_cycle",
    "write_events_jsonl",
    "write_plot",
    "write_summary_json",
    "write_trace_csv",
]

#: The files of an out directory, by what they hold.
FILE_NAMES = {
    "trace": "trace.csv",
    "events": "events.jsonl",
    "summary": "summary.json",
    "plot": "plot.png",
}

#: Below this duration the plot's time axis is in seconds, above it in minutes.
_MINUTES_FROM_S = 600.0
#: Up to this many trace rows the plot draws every row; above, the extremes per pixel column.
PLOT_EXACT_ROWS = 20_000
#: Time buckets of a decimated plot: about one per pixel column of its axes.
PLOT_BUCKETS = 1200
#: The probe written before a run, to find a full or read-only ``--out`` early.
_PROBE_BYTES = 64 * 1024


def _trace_rows(trace: Mapping[str, np.ndarray], columns: Sequence[str]) -> Iterator[list[Any]]:
    """The trace's rows as CSV cells: floats as Python floats (csv writes their repr), booleans 0/1."""
    cells = []
    for name in columns:
        column = np.asarray(trace[name])
        values = column.tolist()
        if column.dtype == np.bool_:
            values = [int(v) for v in values]
        cells.append(values)
    for row in zip(*cells, strict=True):
        yield list(row)


def write_trace_csv(
    path: str | os.PathLike[str], trace: Mapping[str, np.ndarray], columns: Sequence[str]
) -> None:
    """``trace.csv``: header ``columns``, then one line per trace row."""
    with atomic_write(path) as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows(_trace_rows(trace, columns))


def write_events_jsonl(path: str | os.PathLike[str], events: Iterable[Mapping[str, Any]]) -> None:
    """``events.jsonl``: one event dict (``PlantEvent.to_dict()``) per line."""
    with atomic_write(path) as f:
        for event in events:
            f.write(dumps_json(event))
            f.write("\n")


def write_summary_json(path: str | os.PathLike[str], summary: Mapping[str, Any]) -> None:
    """``summary.json``: the summary, indent 2, NaN and infinity as null."""
    with atomic_write(path) as f:
        f.write(dumps_json(summary, indent=2))
        f.write("\n")


def write_plot(path: str | os.PathLike[str], result: SimulationResult) -> None:
    """``plot.png`` of an in-memory result (see :func:`draw_plot`), written whole or not at all."""
    series = {name: np.asarray(result.trace[name]) for name in _PLOT_COLUMNS}
    with atomic_write(path, binary=True) as f_png:
        draw_plot(f_png, series, result.summary)


#: The trace columns the plot draws.
_PLOT_COLUMNS = (
    "t_s",
    "psi",
    "frequency_hz",
    "gap_flow_kg_s",
    "outlet_flow_kg_s",
    "drive_state",
    "silo_mass_kg",
)


class PlotStopped(Exception):
    """Drawing the plot was abandoned because ``stop()`` became true."""


def draw_plot(
    f_png: IO[bytes],
    trace: Mapping[str, np.ndarray],
    summary: Mapping[str, Any],
    *,
    stop: Callable[[], bool] | None = None,
) -> None:
    """Draw Ψ with Ψ_max, drive frequency, ṁ_I and ṁ_II, silo mass, on one time axis, as PNG into ``f_png``.

    Ψ and the silo mass are drawn as lines through the rows (Ψ is linear between
    them at constant frequency, and every turning point is a row); the frequency
    holds between rows or ramps linearly where the drive was ramping, and so
    are the flows drawn (exact at constant frequency, chords on a ramp). For
    these, of the rows at one instant (an event and the command it triggers)
    only the last is drawn: the others held for no time and would show as spikes.
    Where the run has two drive starts or more, a column on the right zooms on one steady cycle
    (:func:`steady_cycle`, the one at half the run): Ψ with Ψ_max, the drive's frequency with its
    ramps, ṁ_I and ṁ_II, and its t_op, t_idle and peak Ψ in numbers; it draws the rows the plot has
    (every row up to :data:`PLOT_EXACT_ROWS`, else the extremes of each span).
    ``stop`` is asked between the steps; when true, :class:`PlotStopped` is raised.
    """
    # The object-oriented API on the Agg canvas: no pyplot, no global backend switch.
    def check() -> None:
        if stop is not None and stop():
            raise PlotStopped

    t_s = np.asarray(trace["t_s"], dtype=float)
    duration = float(t_s[-1]) if t_s.size else 0.0
    scale, unit = (60.0, "min") if duration >= _MINUTES_FROM_S else (1.0, "s")
    t = t_s / scale
    psi = np.asarray(trace["psi"], dtype=float)
    psi_max = float(summary["psi_max"])

    check()
    cycle = steady_cycle(t_s, np.asarray(trace["drive_state"]))
    fig = new_figure((15.5, 9.0) if cycle is not None else (11.0, 9.0))
    if cycle is not None:
        grid = fig.add_gridspec(4, 2, width_ratios=(2.3, 1.0), height_ratios=(1.3, 0.8, 1.0, 0.9))
        ax_psi = fig.add_subplot(grid[0, 0])
        ax_f, ax_q, ax_m = (fig.add_subplot(grid[i, 0], sharex=ax_psi) for i in (1, 2, 3))
        z_psi = fig.add_subplot(grid[0, 1])
        z_f, z_q = (fig.add_subplot(grid[i, 1], sharex=z_psi) for i in (1, 2))
        z_text = fig.add_subplot(grid[3, 1])
        for ax in (ax_psi, ax_f, ax_q, z_psi, z_f):
            ax.tick_params(labelbottom=False)
    else:
        ax_psi, ax_f, ax_q, ax_m = fig.subplots(4, 1, sharex=True, height_ratios=(1.3, 0.8, 1.0, 0.9))

    last = _last_at_each_instant(t_s)
    ramping = np.isin(np.asarray(trace["drive_state"])[last], ("accelerating", "decelerating"))
    gap = np.asarray(trace["gap_flow_kg_s"], dtype=float)[last]
    out = np.asarray(trace["outlet_flow_kg_s"], dtype=float)[last]
    freq = np.asarray(trace["frequency_hz"], dtype=float)[last]
    _draw_panels(
        (ax_psi, ax_f, ax_q), t, psi, psi_max, t[last], freq, gap, out, ramping, legends=True
    )

    ax_m.plot(t, np.asarray(trace["silo_mass_kg"], dtype=float), color="tab:brown", lw=1.2)
    ax_m.set_ylabel("silo mass (kg)")
    ax_m.set_ylim(bottom=0.0)
    ax_m.set_xlabel(f"time ({unit})")
    ax_m.set_xlim(0.0, max(duration / scale, 1e-9))
    for ax in (ax_psi, ax_f, ax_q, ax_m):
        ax.grid(True, alpha=0.3)

    if cycle is not None:
        t0, t1 = cycle
        rows = (t_s >= t0) & (t_s <= t1)
        keep = rows[last]
        _draw_panels(
            (z_psi, z_f, z_q),
            t_s[rows] - t0,
            psi[rows],
            psi_max,
            t_s[last][keep] - t0,
            freq[keep],
            gap[keep],
            out[keep],
            ramping[keep],
            legends=False,
        )
        z_q.set_xlabel("time in the cycle (s)")
        z_q.tick_params(labelbottom=True)
        z_psi.set_xlim(0.0, t1 - t0)
        z_psi.set_title(f"one cycle, from the drive start at {t0 / scale:.1f} {unit}", fontsize="medium")
        for ax in (z_psi, z_f, z_q):
            ax.grid(True, alpha=0.3)
        z_text.axis("off")
        z_text.text(
            0.0, 1.0, _cycle_text(t_s[rows] - t0, psi[rows], np.asarray(trace["drive_state"])[rows], psi_max),
            va="top", ha="left", fontsize="small", family="monospace", transform=z_text.transAxes,
        )
    fig.suptitle(
        f"{summary['scenario']}: {summary['status']}, "
        f"mean throughput {summary['mean_throughput_kg_s']:.3f} kg/s, max Ψ {summary['max_psi']:.3f}",
        fontsize="large",
    )
    check()
    fig.savefig(f_png, format="png")


def draw_cycle_plot(f_png: IO[bytes], trace: Mapping[str, np.ndarray], summary: Mapping[str, Any]) -> bool:
    """One steady cycle alone (:func:`steady_cycle`), as PNG into ``f_png``; False where there is none.

    The right-hand column of :func:`draw_plot` as a figure of its own, for the design report.
    """
    t_s = np.asarray(trace["t_s"], dtype=float)
    state = np.asarray(trace["drive_state"])
    cycle = steady_cycle(t_s, state)
    if cycle is None:
        return False
    t0, t1 = cycle
    psi = np.asarray(trace["psi"], dtype=float)
    rows = (t_s >= t0) & (t_s <= t1)
    last = _last_at_each_instant(t_s)
    keep = rows[last]
    ramping = np.isin(state[last], ("accelerating", "decelerating"))
    fig = new_figure((8.0, 6.4))
    axes = fig.subplots(3, 1, sharex=True, height_ratios=(1.3, 0.8, 1.0))
    _draw_panels(
        axes,
        t_s[rows] - t0,
        psi[rows],
        float(summary["psi_max"]),
        t_s[last][keep] - t0,
        np.asarray(trace["frequency_hz"], dtype=float)[last][keep],
        np.asarray(trace["gap_flow_kg_s"], dtype=float)[last][keep],
        np.asarray(trace["outlet_flow_kg_s"], dtype=float)[last][keep],
        ramping[keep],
        legends=True,
    )
    axes[-1].set_xlabel("time in the cycle (s)")
    axes[0].set_xlim(0.0, t1 - t0)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{summary['scenario']}: one cycle, from the drive start at {t0:.1f} s", fontsize="medium")
    fig.savefig(f_png, format="png")
    return True


def _draw_panels(axes, t, psi, psi_max, ts, freq, gap, out, ramping, *, legends: bool) -> None:
    """Ψ with Ψ_max, the drive's frequency and the two flows, on the axes (Ψ, frequency, flows)."""
    ax_psi, ax_f, ax_q = axes
    ax_psi.plot(t, psi, color="tab:blue", lw=1.0, label="Ψ")
    ax_psi.axhline(psi_max, color="tab:red", ls="--", lw=1.0, label=f"Ψ_max = {psi_max:g}")
    over = psi > psi_max + 1e-9
    if over.any():
        ax_psi.fill_between(
            t, psi, psi_max, where=over, interpolate=True, color="tab:red", alpha=0.3, label="Ψ > Ψ_max"
        )
    # Room above Ψ = 1 for the legend, so it covers no data.
    ax_psi.set_ylim(0.0, max(1.0, float(np.max(psi, initial=0.0))) * 1.3)
    ax_psi.set_yticks(np.linspace(0.0, 1.0, 6))
    ax_psi.set_ylabel("filling degree Ψ")
    tf, f = _hold_or_ramp(ts, freq, ramping)
    ax_f.plot(tf, f, color="tab:purple", lw=1.0)
    ax_f.set_ylabel("drive (Hz)")
    ax_f.set_ylim(bottom=0.0, top=max(1.0, float(np.max(f, initial=0.0))) * 1.15)
    ax_q.plot(*_hold_or_ramp(ts, gap, ramping), color="tab:orange", lw=0.9, label="ṁ_I, gap")
    ax_q.plot(*_hold_or_ramp(ts, out, ramping), color="tab:green", lw=1.2, label="ṁ_II, outlet")
    ax_q.set_ylabel("flow (kg/s)")
    q_max = max(1e-3, float(np.max(gap, initial=0.0)), float(np.max(out, initial=0.0)))
    ax_q.set_ylim(0.0, q_max * 1.4)
    if legends:
        ax_psi.legend(loc="upper right", fontsize="small", ncols=3)
        ax_q.legend(loc="upper right", fontsize="small", ncols=2)


def steady_cycle(t_s: np.ndarray, drive_state: np.ndarray) -> tuple[float, float] | None:
    """The pulse cycle to zoom on: from the last drive start at or before half the run to the next start.

    A drive start is a row whose state leaves ``off``; None where the run has fewer than two starts
    (continuous vibration, one pulse), since then there is no complete cycle to show.

    >>> st = np.array(["off", "running", "off", "running", "off", "running", "off"])
    >>> steady_cycle(np.array([0.0, 1.0, 20.0, 80.0, 100.0, 160.0, 180.0]), st)
    (80.0, 160.0)
    >>> steady_cycle(np.array([0.0, 1.0, 5.0]), np.array(["off", "running", "running"])) is None
    True
    """
    state = np.asarray(drive_state).astype(str)
    if state.size < 2:
        return None
    on = state != "off"
    starts = t_s[1:][on[1:] & ~on[:-1]]
    if on[0]:
        starts = np.r_[t_s[:1], starts]
    if starts.size < 2:
        return None
    middle = 0.5 * float(t_s[-1])
    k = int(np.searchsorted(starts, middle, side="right")) - 1
    k = min(max(k, 0), starts.size - 2)
    return float(starts[k]), float(starts[k + 1])


def _cycle_text(t: np.ndarray, psi: np.ndarray, state: np.ndarray, psi_max: float) -> str:
    """The zoomed cycle in numbers: t_op (drive not off), t_idle, peak and least Ψ."""
    on = np.asarray(state).astype(str) != "off"
    stop = t[1:][~on[1:] & on[:-1]]
    t_op = float(stop[0]) if stop.size else float(t[-1])
    period = float(t[-1])
    return (
        f"t_op   {t_op:7.1f} s  (drive on, ramps included)\n"
        f"t_idle {period - t_op:7.1f} s\n"
        f"period {period:7.1f} s\n"
        f"peak Ψ {float(np.max(psi)):7.3f}   (Ψ_max {psi_max:g})\n"
        f"least Ψ {float(np.min(psi)):6.3f}"
    )


def _last_at_each_instant(t_s: np.ndarray) -> np.ndarray:
    """Mask of the last row of each run of equal times.

    >>> _last_at_each_instant(np.array([0.0, 1.0, 1.0, 2.0]))
    array([ True, False,  True,  True])
    """
    keep = np.ones(t_s.shape, dtype=bool)
    keep[:-1] = t_s[1:] != t_s[:-1]
    return keep


def _hold_or_ramp(t: np.ndarray, y: np.ndarray, linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact path of a signal that holds after each row, or runs linearly to the next where ``linear``.

    >>> _hold_or_ramp(np.array([0.0, 1.0, 2.0]), np.array([0.0, 5.0, 5.0]), np.array([True, False, False]))
    (array([0., 1., 2., 2.]), array([0., 5., 5., 5.]))
    """
    if t.size < 2:
        return t, y
    # Row i >= 1 adds (t_i, y_{i-1}) where the signal held over [t_{i-1}, t_i], then (t_i, y_i).
    keep = np.column_stack([~np.asarray(linear[:-1], dtype=bool), np.ones(t.size - 1, dtype=bool)])
    xs = np.column_stack([t[1:], t[1:]])[keep]
    ys = np.column_stack([y[:-1], y[1:]])[keep]
    return np.concatenate([t[:1], xs]), np.concatenate([y[:1], ys])


_BOOL_COLUMNS = frozenset(
    i for i, name in enumerate(TRACE_COLUMNS) if name in ("gap_bridged", "consolidated")
)
_TEXT_COLUMNS = frozenset(i for i, name in enumerate(TRACE_COLUMNS) if name in ("drive_state", "event"))


def trace_cells(row: Sequence[Any]) -> list[Any]:
    """A trace row (:data:`TRACE_COLUMNS` order) as CSV cells: floats at repr precision, booleans 0/1.

    >>> trace_cells((0, 1.5, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0, "off", True, False, "start"))
    [0.0, 1.5, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0, 'off', 1, 0, 'start']
    """
    return [
        int(bool(v)) if i in _BOOL_COLUMNS else str(v) if i in _TEXT_COLUMNS else float(v)
        for i, v in enumerate(row)
    ]


class OutputSet(FileSet):
    """The files of one run, staged beside ``out_dir`` and swapped in whole by :meth:`commit`.

    Parameters
    ----------
    out_dir : path
        The directory the user named (``--out``); made with its parents. It
        must not be a file, and may hold only an earlier run's files (it is
        replaced as a whole: :class:`~pulsectl.files.FileSet` with ``others="refuse"``).
    option : str
        The option that named it, for error messages (default ``--out``).

    Notes
    -----
    Opening it checks everything that can be checked before a run: the path,
    the parents, a staging directory and a probe file in it (a read-only or
    full file system fails here, not after the run). Every later write error is
    an :class:`pulsectl.errors.OutputError` naming ``option`` and ``out_dir``,
    never a hidden temporary name. Use it as a context manager: on any
    exception (Ctrl-C included) the staging directory is removed and
    ``out_dir`` keeps its earlier set. See the module docstring for the swap.
    """

    def __init__(self, out_dir: str | os.PathLike[str], *, option: str = "--out") -> None:
        self.rows = 0
        self.events = 0
        self.last_t_s = 0.0
        self._trace: IO[str] | None = None
        self._events: IO[str] | None = None
        super().__init__(out_dir, tuple(FILE_NAMES.values()), option=option, others="refuse")
        try:
            self._probe()
            with self.errors("write trace.csv"):
                self._trace = open(self.staging / FILE_NAMES["trace"], "w", encoding="utf-8", newline="")
                self._writer = csv.writer(self._trace, lineterminator="\n")
                self._writer.writerow(TRACE_COLUMNS)
            with self.errors("write events.jsonl"):
                self._events = open(self.staging / FILE_NAMES["events"], "w", encoding="utf-8")
        except BaseException:
            self.abort()
            raise

    def _probe(self) -> None:
        probe = self.staging / ".probe"
        with self.errors("write a file there"):
            with open(probe, "wb") as f:
                f.write(b"\0" * _PROBE_BYTES)
                f.flush()
                os.fsync(f.fileno())
            os.unlink(probe)

    # -- streaming -------------------------------------------------------------------

    def add_row(self, row: Sequence[Any]) -> None:
        """Append one trace row (:data:`TRACE_COLUMNS` order) to ``trace.csv``."""
        try:
            self._writer.writerow(trace_cells(row))
        except OSError as exc:
            raise self.error("write trace.csv", exc) from exc
        self.rows += 1
        self.last_t_s = float(row[0])

    def add_event(self, event: Mapping[str, Any]) -> None:
        """Append one event dict (``PlantEvent.to_dict()``) to ``events.jsonl``."""
        try:
            self._events.write(dumps_json(event) + "\n")
        except OSError as exc:
            raise self.error("write events.jsonl", exc) from exc
        self.events += 1

    # -- finishing ----------------------------------------------------------------------

    def close_streams(self) -> None:
        """Flush, fsync and close ``trace.csv`` and ``events.jsonl`` (idempotent)."""
        for kind, name in (("_trace", "trace"), ("_events", "events")):
            f = getattr(self, kind)
            if f is None:
                continue
            with self.errors(f"write {FILE_NAMES[name]}"):
                f.flush()
                os.fsync(f.fileno())
                f.close()
            setattr(self, kind, None)

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        """``summary.json`` into the staging directory (replacing an earlier one)."""
        with self.errors("write summary.json"), atomic_write(self.staging / FILE_NAMES["summary"]) as f:
            f.write(dumps_json(summary, indent=2))
            f.write("\n")

    def write_plot(self, summary: Mapping[str, Any], *, stop: Callable[[], bool] | None = None) -> None:
        """``plot.png`` from a second pass over ``trace.csv``; :class:`PlotStopped` when stop() is true."""
        self.close_streams()
        trace = self.read_plot_series(stop=stop)
        with (
            self.errors("write plot.png"),
            atomic_write(self.staging / FILE_NAMES["plot"], binary=True) as f,
        ):
            draw_plot(f, trace, summary, stop=stop)

    def drop_plot(self) -> None:
        """Remove a drawn ``plot.png`` from the set (it no longer matches the summary)."""
        with self.errors("remove plot.png"), contextlib.suppress(FileNotFoundError):
            os.unlink(self.staging / FILE_NAMES["plot"])

    def read_plot_series(self, *, stop: Callable[[], bool] | None = None) -> dict[str, np.ndarray]:
        """The plotted columns of ``trace.csv`` (see :func:`plot_series`)."""
        with (
            self.errors("read trace.csv back"),
            open(self.staging / FILE_NAMES["trace"], encoding="utf-8", newline="") as f,
        ):
            return plot_series(csv.reader(f), rows=self.rows, duration_s=self.last_t_s, stop=stop)

    def commit(self) -> dict[str, Path]:
        """Swap the staged set in for ``out_dir``; returns the files by kind (under the user's path)."""
        self.close_streams()
        super().commit()
        names = sorted(os.listdir(self._target))
        return {kind: self.path / name for kind, name in FILE_NAMES.items() if name in names}

    def finish(self, summary: Mapping[str, Any], *, plot: bool = True) -> dict[str, Path]:
        """Close the streams, write the summary (and the plot), swap the set in; returns the files by kind."""
        self.close_streams()
        if plot:
            self.write_plot(summary)
        self.write_summary(summary)
        return self.commit()

    def abort(self) -> None:
        """Close the streams and remove the staging directory; ``out_dir`` keeps its earlier set."""
        for f in (self._trace, self._events):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()
        self._trace = self._events = None
        super().abort()

    def __enter__(self) -> OutputSet:
        return self


def plot_series(
    reader: Iterable[Sequence[str]],
    *,
    rows: int,
    duration_s: float,
    stop: Callable[[], bool] | None = None,
) -> dict[str, np.ndarray]:
    """The plotted columns of a ``trace.csv`` read as CSV cells (header first), in bounded memory.

    Up to :data:`PLOT_EXACT_ROWS` rows every row is kept. Above, the run is cut
    into :data:`PLOT_BUCKETS` equal spans of time and of each span only these
    rows are kept, in their order: the first and the last, and those where Ψ,
    the silo mass, the frequency or a flow is at its least or greatest, so that
    every peak and trough of the curves survives. For the frequency and the
    flows only the last row of an instant counts (see :func:`draw_plot`). The
    file is read in chunks of :data:`_CHUNK_ROWS` rows (a span cut by a chunk's
    end keeps its extremes on both sides). ``stop`` is asked at every chunk;
    when true, :class:`PlotStopped`.
    """
    it = iter(reader)
    header = list(next(it))
    where = [header.index(name) for name in _PLOT_COLUMNS]
    state = _PLOT_COLUMNS.index("drive_state")
    exact = rows <= PLOT_EXACT_ROWS
    width = duration_s / PLOT_BUCKETS if duration_s > 0.0 else math.inf
    parts: list[list[Any]] = [[] for _ in _PLOT_COLUMNS]
    held: list[Sequence[str]] = []  # the last row of a chunk waits: is it the last of its instant?
    while True:
        if stop is not None and stop():
            raise PlotStopped
        chunk = held + list(itertools.islice(it, _CHUNK_ROWS))
        final = len(chunk) <= len(held)
        if not chunk:
            break
        held = [] if final else chunk[-1:]
        if not final:
            chunk = chunk[:-1]
        cols = [
            [c[j] for c in chunk] if k == state else np.array([float(c[j]) for c in chunk])
            for k, j in enumerate(where)
        ]
        if not exact:
            next_t = float(held[0][where[0]]) if held else math.nan
            keep = _extremes(cols, next_t, width, state)
            cols = [[col[i] for i in keep] if k == state else col[keep] for k, col in enumerate(cols)]
        for part, col in zip(parts, cols, strict=True):
            part.append(col)
        if final:
            break
    return {
        name: np.array([x for part in parts[k] for x in part], dtype=str)
        if k == state
        else np.concatenate(parts[k] or [np.zeros(0)])
        for k, name in enumerate(_PLOT_COLUMNS)
    }


#: Rows read at a time by :func:`plot_series`.
_CHUNK_ROWS = 8192


def _extremes(cols: list[Any], next_t: float, width: float, state: int) -> np.ndarray:
    """Indices of the rows :func:`plot_series` keeps of a chunk, ascending (see there)."""
    t = cols[0]
    n = t.size
    idx = np.arange(n)
    last = np.ones(n, dtype=bool)
    last[:-1] = t[1:] != t[:-1]
    last[-1] = t[-1] != next_t  # nan: the end of the file
    bucket = np.minimum(t / width, PLOT_BUCKETS - 1).astype(np.int64) if math.isfinite(width) else idx * 0
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    seg = np.cumsum(np.r_[False, bucket[1:] != bucket[:-1]])
    keep = [np.maximum.reduceat(np.where(last, idx, -1), starts)]  # the last row of each span
    keep.append(np.minimum.reduceat(np.where(last, idx, n), starts))  # the first
    names = _PLOT_COLUMNS
    for k, name in enumerate(names):
        if k in (0, state):
            continue
        v = cols[k]
        counts = np.ones(n, dtype=bool) if name in ("psi", "silo_mass_kg") else last
        for fill, reduce in ((np.inf, np.minimum), (-np.inf, np.maximum)):
            masked = np.where(counts, v, fill)
            extreme = reduce.reduceat(masked, starts)
            at = counts & (masked == extreme[seg])
            keep.append(np.maximum.reduceat(np.where(at, idx, -1), starts))  # the latest such row
    chosen = np.unique(np.concatenate(keep))
    return chosen[(chosen >= 0) & (chosen < n)]
