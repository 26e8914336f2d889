"""Data files: a CSV read into columns of its kind (:mod:`.kinds`), every row checked."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pulsectl.analysis.calibration.errors import CalibrationError
from pulsectl.analysis.calibration.kinds import KINDS, DataKind, kind_of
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

    @property
    def spec(self) -> DataKind:
        """The kind's class (:data:`.kinds.KINDS`)."""
        return KINDS[self.kind]

    @property
    def n(self) -> int:
        return len(next(iter(self.columns.values())))

    def sigma(self, name: str) -> np.ndarray | None:
        return self.columns.get(f"{name}_sigma")


def read_data(path: str | os.PathLike[str], scenario: Scenario) -> DataSet:
    """Read one CSV data file; its kind from its columns; every row checked against the loader's rules."""
    source = os.fspath(path)
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = list(csv.reader(line for line in f if not line.lstrip().startswith("#")))
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise CalibrationError(f"{source}: cannot read the data file ({reason})") from exc
    except csv.Error as exc:
        raise CalibrationError(f"{source}: not a CSV file ({exc})") from exc
    if not rows:
        raise CalibrationError(f"{source}: the data file is empty, a header line is needed")
    header = [h.strip() for h in rows[0]]
    kind = kind_of(source, set(header))
    wanted = kind.columns()
    data: dict[str, list[float]] = {h: [] for h in header if h in wanted}
    for line_no, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise CalibrationError(f"{source}: line {line_no} has {len(row)} cells, the header {len(header)}")
        for h, cell in zip(header, row, strict=True):
            if h in data:
                try:
                    x = float(cell)
                except ValueError:
                    raise CalibrationError(
                        f"{source}: line {line_no} column {h} must be a number, "
                        f"got {describe_value(cell.strip())}"
                    ) from None
                if not math.isfinite(x):
                    raise CalibrationError(
                        f"{source}: line {line_no} column {h} must be finite, got {cell.strip()}"
                    )
                data[h].append(x)
    columns = {h: np.array(v, dtype=float) for h, v in data.items()}
    n = len(columns[kind.required[0]])
    if n == 0:
        raise CalibrationError(f"{source}: the data file has a header but no rows")
    measured = tuple(m for m in kind.measured if m in columns)
    ds = DataSet(source, kind.name, columns, measured)
    check_rows(ds, scenario)
    return ds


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
            raise CalibrationError(f"{source}: {name} must be finite")
    measured = tuple(m for m in kind.measured if m in cols)
    edges = None if drive_edges is None else [(float(t), bool(on)) for t, on in drive_edges]
    ds = DataSet(source, kind.name, cols, measured, edges)
    check_rows(ds, scenario)
    return ds


def check_rows(ds: DataSet, scenario: Scenario) -> None:
    """Rules every kind shares (σ > 0, 0/1 flags), then the kind's own (:meth:`DataKind.check`)."""
    c = ds.columns
    for name, col in c.items():
        if name.endswith("_sigma") and not np.all(col > 0):
            raise CalibrationError(f"{ds.path}: column {name} must be > 0, got {col[~(col > 0)][0]:g}")
    for flag in ("bridged", "drive_on"):
        if flag in c and not np.all((c[flag] == 0) | (c[flag] == 1)):
            raise CalibrationError(
                f"{ds.path}: column {flag} must be 0 or 1, "
                f"got {c[flag][(c[flag] != 0) & (c[flag] != 1)][0]:g}"
            )
    ds.spec.check(ds, scenario)


__all__ = ["DataSet", "check_rows", "read_data", "trace_data"]
