"""Data files: a CSV read into columns of its kind (:mod:`.kinds`), every row checked."""

from __future__ import annotations

import csv
import os
import re
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.kinds import KINDS, DataKind, LoadCellTrace, column_rule, kind_of
from pulsectl.analysis.calibration.model import MODEL_GRID_S
from pulsectl.analysis.calibration.uncertainty import scatter_sigma
from pulsectl.errors import describe_value
from pulsectl.scenario.settings import Scenario


@dataclass
class DataSet:
    """One data file: its kind, its columns (float arrays) and what is measured in it."""

    path: str
    kind: str
    columns: dict[str, np.ndarray]
    measured: tuple[str, ...]
    #: A load-cell trace's drive edges (t_s, on) where they are known finer than its rows (a CAN log's
    #: DriveStatus); None: from the ``drive_on`` column.
    drive_edges: list[tuple[float, bool]] | None = None
    #: The file's line of each row (for messages); None: rows counted from 1.
    lines: np.ndarray | None = None
    #: Shift of every rising and every falling edge of a ``drive_on`` column, in s (the fit's
    #: propagation of the logger's resolution moves them; 0 otherwise).
    edge_shift_s: tuple[float, float] = (0.0, 0.0)
    #: A long trace kept as bins: the rows in each (its columns are the bins' means); None: rows.
    counts: np.ndarray | None = None
    #: Per measured column of a binned trace: the noise σ its rows showed (their own scatter).
    scatter: dict[str, float] | None = None
    #: The sample interval around sampled drive edges of a binned trace (its edges are kept apart).
    edge_interval_s: float | None = None
    #: Rows read (a binned trace has fewer points than rows); None: ``n``.
    rows: int | None = None

    @property
    def edge_resolution_s(self) -> float | None:
        """How finely the drive's edges are known: the sample interval of a ``drive_on`` column.

        None where no edges are replayed from a column (a CAN log's edges, or no drive state).
        """
        if self.edge_interval_s is not None:
            return self.edge_interval_s
        if self.drive_edges is not None or "drive_on" not in self.columns or self.n < 2:
            return None
        on = self.columns["drive_on"]
        if not np.any(on[1:] != on[:-1]):
            return None
        return float(np.median(np.diff(self.columns["t_s"])))

    @property
    def spec(self) -> DataKind:
        """The kind's class (:data:`.kinds.KINDS`)."""
        return KINDS[self.kind]

    @property
    def n(self) -> int:
        return len(next(iter(self.columns.values())))

    def sigma(self, name: str) -> np.ndarray | None:
        return self.columns.get(f"{name}_sigma")

    def where(self, i: int) -> str:
        """``line 7`` of the file (or ``row 3`` of columns read elsewhere) of row ``i``."""
        return f"line {int(self.lines[i])}" if self.lines is not None else f"row {i + 1}"


#: Bytes of text read at a time: the reader holds one block, never the whole file.
CHUNK_BYTES = 1 << 22
#: A number as a data file may write it: no digit separators (``0_8``), no hex, no words.
_NUMBER = re.compile(r"^\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\s*$")


def read_data(path: str | os.PathLike[str], scenario: Scenario) -> DataSet:
    """Read one CSV data file; its kind from its columns; every row checked against its column's rule.

    The file is read in chunks of :data:`CHUNK_ROWS` rows; a UTF-8 byte-order mark is skipped;
    ``#`` lines are comments. Any fault is one line naming the file, the line, the column and the rule.
    """
    source = os.fspath(path)
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            return _read(source, f, scenario)
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise CalibrationError(f"{source}: cannot read the data file ({reason})") from exc
    except csv.Error as exc:
        raise CalibrationError(f"{source}: not a CSV file ({exc})") from exc


@dataclass
class _Chunk:
    """A block of data lines: their numbers in the file, their texts, and the block's whole text."""

    numbers: np.ndarray
    lines: list[str]
    text: str


_BLANK_LINE = re.compile(r"(?:^|\n)[ \t\r]*\n")


def _chunks(f, start: int) -> Iterator[_Chunk]:
    """Blocks of the lines that are neither blank nor a ``#`` comment, with their line numbers."""
    number = start
    while True:
        block = f.readlines(CHUNK_BYTES)
        if not block:
            return
        text = "".join(block)
        if "#" not in text and not _BLANK_LINE.search(text):
            numbers = np.arange(number + 1, number + 1 + len(block), dtype=np.int64)
            yield _Chunk(numbers, block, text)
        else:
            kept = [
                (number + i, line)
                for i, line in enumerate(block, start=1)
                if line.strip() and not line.lstrip().startswith("#")
            ]
            if kept:
                lines = [line for _, line in kept]
                yield _Chunk(np.array([n for n, _ in kept], dtype=np.int64), lines, "".join(lines))
        number += len(block)


def _fast(chunk: _Chunk, width: int) -> np.ndarray | None:
    """A block of plain numbers, ``width`` per line, parsed at once; None if anything is unusual."""
    text = chunk.text
    if not text.isascii() or any(c in text for c in '"_xX'):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            values = np.fromstring(text.replace("\r", "").replace("\n", ","), sep=",")
        except ValueError:
            return None
    if values.size != len(chunk.lines) * width:
        return None
    return values.reshape(len(chunk.lines), width)


def _read(source: str, f, scenario: Scenario) -> DataSet:
    first = None
    number = 0
    for number, text in enumerate(iter(f.readline, ""), start=1):
        if text.strip() and not text.lstrip().startswith("#"):
            first = (number, text)
            break
    if first is None:
        raise CalibrationError(f"{source}: the data file is empty, a header line is needed")
    header = [h.strip() for h in next(csv.reader([first[1]]))]
    seen: dict[str, int] = {}
    for i, h in enumerate(header):
        if h and h in seen:
            raise CalibrationError(
                f"{source}: line {first[0]}: column {h} is named twice (columns {seen[h] + 1} and {i + 1})"
            )
        seen[h] = i
    kind = kind_of(source, {h for h in header if h})
    wanted = [(h, i) for i, h in enumerate(header) if h in kind.columns()]
    names = [h for h, _ in wanted]
    store: _Columns | _Bins = _Columns(names)
    previous: tuple[float, int] | None = None  # the last row's t_s and line: t increases across chunks
    for chunk in _chunks(f, number):
        numbers = chunk.numbers
        table = _fast(chunk, len(header))
        if table is not None:
            values = {h: table[:, i].copy() for h, i in wanted}
            for h, v in values.items():
                bad = ~np.isfinite(v)
                if bad.any():
                    i = int(np.argmax(bad))
                    raise CalibrationError(
                        f"{source}: line {numbers[i]} column {h} must be finite, got {v[i]}"
                    )
        else:
            values = _slow(source, chunk, header, wanted, numbers)
        del table
        _check_chunk(source, kind, values, numbers, previous)
        if "t_s" in values:
            previous = (float(values["t_s"][-1]), int(numbers[-1]))
        store.add(values, numbers)
        if isinstance(store, _Columns) and kind.ordered and store.rows > RAW_ROWS:
            store = _Bins.from_columns(store)
    if isinstance(store, _Bins):
        ds = store.dataset(source, kind)
        kind.check(ds, scenario)
        return ds
    columns, numbers = store.arrays()
    if numbers.size == 0:
        raise CalibrationError(f"{source}: the data file has a header but no rows")
    measured = tuple(m for m in kind.measured if m in columns)
    ds = DataSet(source, kind.name, columns, measured, lines=numbers)
    check_rows(ds, scenario)
    return ds


def _slow(source, chunk: _Chunk, header, wanted, numbers) -> dict[str, np.ndarray]:
    """A block cell by cell through the csv module: every fault named by its line and column."""
    rows = list(csv.reader(chunk.lines, strict=True))
    if len(rows) != len(chunk.lines):
        raise CalibrationError(
            f"{source}: a quoted cell spans lines after line {numbers[0]}; write one row per line"
        )
    for n, row in zip(numbers, rows, strict=True):
        if len(row) != len(header):
            raise CalibrationError(f"{source}: line {n} has {len(row)} cells, the header {len(header)}")
    cells = np.array(rows, dtype=str)
    return {h: _numbers(source, h, cells[:, i], numbers) for h, i in wanted}


def _check_chunk(source, kind: DataKind, values, numbers, previous) -> None:
    """Each column's rule on one chunk, and time increasing into it from the chunk before."""
    for name, col in values.items():
        broken = column_rule(name).violation(col)
        if broken is not None:
            i, rule = broken
            raise CalibrationError(f"{source}: line {numbers[i]} column {name} {rule}, got {col[i]:.6g}")
    if previous is not None and "t_s" in values and kind.ordered and values["t_s"][0] <= previous[0]:
        raise CalibrationError(
            f"{source}: line {numbers[0]} column t_s must start at >= 0 s and increase strictly, "
            f"got {values['t_s'][0]:g} after {previous[0]:g}"
        )


def _numbers(source: str, column: str, cells: np.ndarray, numbers: np.ndarray) -> np.ndarray:
    """A chunk of one column as floats; a cell that is no plain finite number named by line."""
    text = "".join(cells.tolist())
    try:
        if not text.isascii() or "_" in text or "x" in text.lower():
            raise ValueError  # 0_8, 0x10, non-ASCII digits: float() would take some of them
        values = cells.astype(float)
    except ValueError:
        for n, cell in zip(numbers, cells.tolist(), strict=True):
            if not _NUMBER.match(cell):
                rule = (
                    "must be finite"
                    if cell.strip().lower().lstrip("+-") in _NON_FINITE
                    else "must be a number"
                )
                raise CalibrationError(
                    f"{source}: line {n} column {column} {rule}, got {describe_value(cell.strip())}"
                ) from None
        values = cells.astype(float)
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argmax(bad))
        raise CalibrationError(
            f"{source}: line {numbers[i]} column {column} must be finite, got {cells[i].strip()}"
        )
    return values


_NON_FINITE = {"nan", "inf", "infinity"}


class _Columns:
    """The rows read so far, column by column, in chunks (joined once at the end)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.parts: dict[str, list[np.ndarray]] = {h: [] for h in names}
        self.numbers: list[np.ndarray] = []

    def add(self, values: dict[str, np.ndarray], numbers: np.ndarray) -> None:
        for h, v in values.items():
            self.parts[h].append(v)
        self.numbers.append(numbers)

    @property
    def rows(self) -> int:
        return sum(len(n) for n in self.numbers)

    def arrays(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        cols = {h: np.concatenate(p) if p else np.zeros(0) for h, p in self.parts.items()}
        return cols, np.concatenate(self.numbers) if self.numbers else np.zeros(0, dtype=np.int64)


#: A trace longer than this is kept as bins (:class:`_Bins`), not row by row.
RAW_ROWS = 200_000
#: The most bins a trace keeps; past it, neighbouring bins merge (the bin width doubles).
MAX_BINS = 65_536


class _Bins:
    """A long trace kept at its drive edges and on a grid: per bin the count and the means.

    The plant needs the trace at its events and on a grid, not every row: a bin's mean is the
    model's value at the bin's mean time wherever the model is linear within the bin (between drive
    edges), with σ/√n. The noise is estimated per chunk from the rows themselves
    (:func:`.uncertainty.scatter_sigma`) before they are dropped; drive edges are kept exactly, as
    the rows that straddle them. Memory: a few arrays of :data:`MAX_BINS`, whatever the rows.
    """

    def __init__(self, names: Sequence[str], t0: float, width_s: float) -> None:
        self.names = [h for h in names if h not in ("t_s", "drive_on")]
        self.t0, self.width = t0, width_s
        self.count = np.zeros(MAX_BINS)
        self.sums = {h: np.zeros(MAX_BINS) for h in ("t_s", *self.names)}
        self.scatter: dict[str, list[float]] = {h: [] for h in self.names}
        self.edges: list[tuple[float, bool]] = []
        self.edge_gaps: list[float] = []
        self.last: tuple[float, float] | None = None  # (t, drive_on) of the last row seen
        self.has_drive = "drive_on" in names
        self.rows = 0

    @classmethod
    def from_columns(cls, raw: _Columns) -> _Bins:
        cols, numbers = raw.arrays()
        t = cols["t_s"]
        # The bins start as wide as the model's grid (never finer than the rows) and widen if needed.
        width = max(MODEL_GRID_S, float(np.median(np.diff(t))))
        bins = cls(list(cols), float(t[0]), width)
        bins.add(cols, numbers)
        return bins

    def add(self, values: dict[str, np.ndarray], numbers: np.ndarray) -> None:
        t = values["t_s"]
        self.rows += t.size
        for h in self.names:
            if t.size >= 5:
                self.scatter[h].append(scatter_sigma(values[h]))
        if self.has_drive:
            self._edges(t, values["drive_on"])
        while (t[-1] - self.t0) / self.width >= MAX_BINS:
            self._merge()
        idx = ((t - self.t0) / self.width).astype(np.int64)
        self.count += np.bincount(idx, minlength=MAX_BINS)
        for h in ("t_s", *self.names):
            self.sums[h] += np.bincount(idx, weights=values[h], minlength=MAX_BINS)

    def _edges(self, t: np.ndarray, on: np.ndarray) -> None:
        if self.last is None:
            self.edges.append((float(t[0]), bool(on[0])))
            self.last = (float(t[0]), float(on[0]))
        ts = np.r_[self.last[0], t]
        states = np.r_[self.last[1], on]
        for i in np.flatnonzero(states[1:] != states[:-1]) + 1:
            self.edges.append((0.5 * (ts[i - 1] + ts[i]), bool(states[i])))
            self.edge_gaps.append(float(ts[i] - ts[i - 1]))
        self.last = (float(t[-1]), float(on[-1]))

    def _merge(self) -> None:
        """Halve the bins: neighbouring pairs summed, the width doubled."""
        self.width *= 2.0
        for arr in (self.count, *self.sums.values()):
            merged = arr.reshape(-1, 2).sum(axis=1)
            arr[:] = 0.0
            arr[: merged.size] = merged

    def dataset(self, source: str, kind: DataKind) -> DataSet:
        used = self.count > 0
        n = self.count[used]
        columns = {h: self.sums[h][used] / n for h in ("t_s", *self.names)}
        scatter = {h: float(np.median(v)) for h, v in self.scatter.items() if v}
        measured = tuple(m for m in kind.measured if m in columns)
        edges = self.edges if self.has_drive else None
        interval = float(np.median(self.edge_gaps)) if self.edge_gaps else None
        return DataSet(
            source,
            kind.name,
            columns,
            measured,
            drive_edges=edges,
            counts=n,
            scatter=scatter,
            edge_interval_s=interval,
            rows=self.rows,
        )


def trace_data(
    source: str,
    columns: dict[str, np.ndarray],
    scenario: Scenario,
    *,
    drive_edges: Sequence[tuple[float, bool]] | None = None,
) -> DataSet:
    """A load-cell trace from columns read elsewhere (a CAN log), checked as a CSV trace's rows are."""
    kind = KINDS[LoadCellTrace.name]
    missing = [c for c in kind.required if c not in columns]
    if missing:
        raise CalibrationError(f"{source}: a load-cell trace needs {', '.join(missing)}")
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    for name, col in cols.items():
        if not np.all(np.isfinite(col)):
            i = int(np.argmax(~np.isfinite(col)))
            raise CalibrationError(f"{source}: row {i + 1} column {name} must be finite, got {col[i]}")
    measured = tuple(m for m in kind.measured if m in cols)
    edges = None if drive_edges is None else [(float(t), bool(on)) for t, on in drive_edges]
    ds = DataSet(source, kind.name, cols, measured, edges)
    check_rows(ds, scenario)
    return ds


def check_rows(ds: DataSet, scenario: Scenario) -> None:
    """Each column's rule (:data:`.kinds.COLUMNS`), then the kind's own (:meth:`DataKind.check`)."""
    for name, col in ds.columns.items():
        broken = column_rule(name).violation(col)
        if broken is not None:
            i, rule = broken
            raise CalibrationError(f"{ds.path}: {ds.where(i)} column {name} {rule}, got {col[i]:.6g}")
    ds.spec.check(ds, scenario)


__all__ = ["DataSet", "check_rows", "read_data", "trace_data"]
