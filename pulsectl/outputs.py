"""The files of ``pulsectl simulate --out DIR``, each written whole or not at all.

:func:`write_outputs` writes, inside the out directory:

- ``trace.csv``: one row per trace row (samples and every event instant), the
  columns of :data:`plant_model.plant.TRACE_COLUMNS`; booleans as 0/1, floats
  at full (repr) precision.
- ``events.jsonl``: one :class:`plant_model.plant.PlantEvent` dict a line.
- ``summary.json``: the run's summary (SI units), NaN and infinity as ``null``.
- ``plot.png``: Ψ, drive frequency, ṁ_I and ṁ_II, and the silo mass over time.

Every writer goes through :func:`atomic_write`: a temporary file in the same
directory, flushed and fsynced, then :func:`os.replace` onto the final name; on
any exception (a second Ctrl-C included) the temporary file is removed. A
reader therefore sees the old file, the new one, or none, never part of one.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from pulsectl.simulation import SimulationResult

__all__ = [
    "FILE_NAMES",
    "atomic_write",
    "jsonable",
    "write_events_jsonl",
    "write_outputs",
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


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], *, binary: bool = False) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on success it replaces ``path``, on error it is removed.

    The file gets the permissions a plain ``open()`` would give (0666 less the
    umask), not the 0600 of a temporary file.

    >>> import pathlib, shutil, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_write(d / "a.txt") as f:
    ...     _ = f.write("whole")
    >>> (d / "a.txt").read_text(), sorted(p.name for p in d.iterdir())
    ('whole', ['a.txt'])
    >>> shutil.rmtree(d)
    """
    final = Path(path)
    tmp = tempfile.NamedTemporaryFile(
        mode="wb" if binary else "w",
        dir=final.parent,
        prefix=f".{final.name}.",
        suffix=".tmp",
        delete=False,
        **({} if binary else {"encoding": "utf-8", "newline": ""}),
    )
    try:
        with tmp:
            yield tmp
            tmp.flush()
            os.fsync(tmp.fileno())
        os.chmod(tmp.name, 0o666 & ~_umask())
        os.replace(tmp.name, final)
    except BaseException:
        # Also on KeyboardInterrupt: no partial file may stay behind, then re-raise.
        with contextlib.suppress(OSError):
            os.unlink(tmp.name)
        raise
    _fsync_directory(final.parent)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable where the platform allows it (POSIX); best effort."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def jsonable(value: Any) -> Any:
    """``value`` with NaN and infinity as None, numpy scalars and arrays as Python ones, tuples as lists.

    >>> jsonable({"a": float("nan"), "b": (1, np.float64(2.5), np.inf), "c": np.bool_(True)})
    {'a': None, 'b': [1, 2.5, None], 'c': True}
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps_json(value: Any, *, indent: int | None = None) -> str:
    """Strict JSON of ``value`` (see :func:`jsonable`)."""
    return json.dumps(jsonable(value), indent=indent, ensure_ascii=False, allow_nan=False)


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
    """``plot.png``: Ψ with Ψ_max, drive frequency, ṁ_I and ṁ_II, silo mass, on one time axis.

    Ψ and the silo mass are drawn as lines through the rows (Ψ is linear between
    them at constant frequency, and every turning point is a row); the frequency
    holds between rows or ramps linearly where the drive was ramping, and so
    are the flows drawn (exact at constant frequency, chords on a ramp). For
    these, of the rows at one instant (an event and the command it triggers)
    only the last is drawn: the others held for no time and would show as spikes.
    """
    # The object-oriented API on the Agg canvas: no pyplot, no global backend switch.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    trace, summary = result.trace, result.summary
    t_s = np.asarray(trace["t_s"], dtype=float)
    duration = float(t_s[-1]) if t_s.size else 0.0
    scale, unit = (60.0, "min") if duration >= _MINUTES_FROM_S else (1.0, "s")
    t = t_s / scale
    psi = np.asarray(trace["psi"], dtype=float)
    psi_max = float(summary["psi_max"])

    fig = Figure(figsize=(11.0, 9.0), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_psi, ax_f, ax_q, ax_m = fig.subplots(4, 1, sharex=True, height_ratios=(1.3, 0.8, 1.0, 0.9))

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
    ax_psi.legend(loc="upper right", fontsize="small", ncols=3)

    last = _last_at_each_instant(t_s)
    ts = t[last]
    ramping = np.isin(np.asarray(trace["drive_state"])[last], ("accelerating", "decelerating"))
    tf, f = _hold_or_ramp(ts, np.asarray(trace["frequency_hz"], dtype=float)[last], ramping)
    ax_f.plot(tf, f, color="tab:purple", lw=1.0)
    ax_f.set_ylabel("drive (Hz)")
    ax_f.set_ylim(bottom=0.0, top=max(1.0, float(np.max(f, initial=0.0))) * 1.15)

    gap = np.asarray(trace["gap_flow_kg_s"], dtype=float)[last]
    out = np.asarray(trace["outlet_flow_kg_s"], dtype=float)[last]
    ax_q.plot(*_hold_or_ramp(ts, gap, ramping), color="tab:orange", lw=0.9, label="ṁ_I, gap")
    ax_q.plot(*_hold_or_ramp(ts, out, ramping), color="tab:green", lw=1.2, label="ṁ_II, outlet")
    ax_q.set_ylabel("flow (kg/s)")
    q_max = max(1e-3, float(np.max(gap, initial=0.0)), float(np.max(out, initial=0.0)))
    ax_q.set_ylim(0.0, q_max * 1.4)
    ax_q.legend(loc="upper right", fontsize="small", ncols=2)

    ax_m.plot(t, np.asarray(trace["silo_mass_kg"], dtype=float), color="tab:brown", lw=1.2)
    ax_m.set_ylabel("silo mass (kg)")
    ax_m.set_ylim(bottom=0.0)
    ax_m.set_xlabel(f"time ({unit})")
    ax_m.set_xlim(0.0, max(duration / scale, 1e-9))

    for ax in (ax_psi, ax_f, ax_q, ax_m):
        ax.grid(True, alpha=0.3)
    fig.suptitle(
        f"{summary['scenario']}: {summary['status']}, "
        f"mean throughput {summary['mean_throughput_kg_s']:.3f} kg/s, max Ψ {summary['max_psi']:.3f}",
        fontsize="large",
    )
    with atomic_write(path, binary=True) as f_png:
        fig.savefig(f_png, format="png")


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


def write_outputs(
    out_dir: str | os.PathLike[str], result: SimulationResult, *, plot: bool = True
) -> dict[str, Path]:
    """Write the files of a run into ``out_dir`` (made, with its parents); returns their paths by kind."""
    directory = Path(out_dir)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {kind: directory / name for kind, name in FILE_NAMES.items() if plot or kind != "plot"}
    write_trace_csv(paths["trace"], result.trace, result.columns)
    write_events_jsonl(paths["events"], result.events)
    write_summary_json(paths["summary"], result.summary)
    if plot:
        write_plot(paths["plot"], result)
    return paths
