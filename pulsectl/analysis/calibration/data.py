"""Data files: a CSV read into columns of its kind (:mod:`.kinds`), every row checked."""

from __future__ import annotations

import csv
import itertools
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.kinds import KINDS, DataKind, column_rule, kind_of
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

    @property
    def edge_resolution_s(self) -> float | None:
        """How finely the drive's edges are known: the sample interval of a ``drive_on`` column.

        None where no edges are replayed from a column (a CAN log's edges, or no drive state).
        """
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


#: Rows parsed at a time: the reader holds one chunk of text, never the whole file.
CHUNK_ROWS = 65536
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


def _numbered(f: Iterable[str]) -> Iterator[tuple[int, str]]:
    """(line number, text) of every line that is neither blank nor a ``#`` comment."""
    for number, text in enumerate(f, start=1):
        stripped = text.strip()
        if stripped and not stripped.startswith("#"):
            yield number, text


def _read(source: str, f, scenario: Scenario) -> DataSet:
    lines = _numbered(f)
    first = next(lines, None)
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
    store = _Columns([h for h, _ in wanted])
    while True:
        chunk = list(itertools.islice(lines, CHUNK_ROWS))
        if not chunk:
            break
        numbers = np.fromiter((n for n, _ in chunk), dtype=np.int64, count=len(chunk))
        rows = list(csv.reader((text for _, text in chunk), strict=True))
        if len(rows) != len(chunk):
            raise CalibrationError(
                f"{source}: a quoted cell spans lines after line {chunk[0][0]}; write one row per line"
            )
        for (n, _), row in zip(chunk, rows, strict=True):
            if len(row) != len(header):
                raise CalibrationError(f"{source}: line {n} has {len(row)} cells, the header {len(header)}")
        cells = np.array(rows, dtype=str)
        values = {h: _numbers(source, h, cells[:, i], numbers) for h, i in wanted}
        store.add(values, numbers)
    columns, numbers = store.arrays()
    if numbers.size == 0:
        raise CalibrationError(f"{source}: the data file has a header but no rows")
    measured = tuple(m for m in kind.measured if m in columns)
    ds = DataSet(source, kind.name, columns, measured, lines=numbers)
    check_rows(ds, scenario)
    return ds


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

    def arrays(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        cols = {h: np.concatenate(p) if p else np.zeros(0) for h, p in self.parts.items()}
        return cols, np.concatenate(self.numbers) if self.numbers else np.zeros(0, dtype=np.int64)


def trace_data(
    source: str,
    columns: dict[str, np.ndarray],
    scenario: Scenario,
    *,
    drive_edges: Sequence[tuple[float, bool]] | None = None,
) -> DataSet:
    """A load-cell trace from columns read elsewhere (a CAN log), checked as a CSV trace's rows are."""
    kind = KINDS["load_cell_trace"]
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
