"""Every file pulsectl writes, written whole or not at all: text, strict JSON, CSV, PNG figures.

- :func:`atomic_write`: a temporary file beside the target, renamed over it on success;
- :func:`jsonable` and :func:`dumps_json`: strict JSON (no NaN or Infinity tokens, no -0.0);
- :func:`dumps_toml`: a scenario table as TOML text (a calibrated scenario, test files);
- :func:`write_csv`: a table with a header, floats at full precision;
- :func:`new_figure` and :func:`save_png`: Matplotlib's object-oriented API on the Agg
  canvas (no pyplot, no global backend).

The one place of these helpers, below every room that writes (the run's output set,
tuning, sweeps, the report, the commands).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "atomic_write",
    "dumps_json",
    "dumps_toml",
    "fsync_directory",
    "jsonable",
    "new_figure",
    "save_png",
    "write_csv",
]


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
    fsync_directory(final.parent)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fsync_directory(directory: Path, *, strict: bool = False) -> None:
    """Make the renames in ``directory`` durable where the platform allows it (POSIX).

    Best effort, unless ``strict``: then an error of the fsync itself is raised
    (a directory that cannot be opened is skipped either way: not POSIX).
    """
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        if strict:
            raise
    finally:
        os.close(fd)


def jsonable(value: Any) -> Any:
    """``value`` with NaN and infinity as None, numpy scalars and arrays as Python ones, tuples as lists.

    A negative zero becomes 0.0: no quantity we report is signed at zero, and "-0.0" reads as a
    negative mass.

    >>> jsonable({"a": float("nan"), "b": (1, np.float64(2.5), np.inf), "c": np.bool_(True), "d": -0.0})
    {'a': None, 'b': [1, 2.5, None], 'c': True, 'd': 0.0}
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value + 0.0 if math.isfinite(value) else None  # + 0.0 turns -0.0 into 0.0
    return value


def dumps_json(value: Any, *, indent: int | None = None) -> str:
    """Strict JSON of ``value`` (see :func:`jsonable`)."""
    return json.dumps(jsonable(value), indent=indent, ensure_ascii=False, allow_nan=False)


def write_csv(path: str | os.PathLike[str], columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A CSV with a header; floats at full precision, None as empty, booleans as 0/1."""

    def cell(x: Any) -> Any:
        if x is None:
            return ""
        if isinstance(x, bool | np.bool_):
            return int(bool(x))
        if isinstance(x, float | np.floating):
            return repr(float(x)) if math.isfinite(x) else ""
        return x

    with atomic_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for row in rows:
            w.writerow([cell(x) for x in row])


def remove_others(folder: Path, names: Sequence[str], written: Sequence[Path]) -> None:
    """Remove the files ``names`` in ``folder`` that this run did not write (``written``).

    An output set is one run's: a run that writes part of its set (interrupted, or a file it has
    nothing for) must not leave an earlier run's other files beside it, where they would read as
    this run's.

    >>> import pathlib, shutil, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> for name in ("a.csv", "a.json", "notes.txt"):
    ...     _ = (d / name).write_text("earlier")
    >>> remove_others(d, ["a.csv", "a.json", "a.png"], [d / "a.csv"])
    >>> sorted(p.name for p in d.iterdir())
    ['a.csv', 'notes.txt']
    >>> shutil.rmtree(d)
    """
    keep = {Path(p).name for p in written}
    for name in names:
        if name not in keep:
            with contextlib.suppress(FileNotFoundError):
                (folder / name).unlink()


def new_figure(size: tuple[float, float]):
    """A Matplotlib figure of ``size`` inches on its own Agg canvas (110 dpi, constrained layout)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: str | os.PathLike[str]) -> None:
    """Write ``fig`` as a PNG at ``path``, whole or not at all."""
    with atomic_write(path, binary=True) as f:
        fig.savefig(f, format="png")


def dumps_toml(table: Mapping[str, Any]) -> str:
    """A scenario table (strings, numbers, booleans, lists, nested tables) as TOML text.

    Nested tables become ``[section]`` and ``[section.sub]`` headers, a table inside a list an
    inline table; floats are written by ``repr`` (``nan`` and ``inf`` are TOML too).

    >>> print(dumps_toml({"name": "A", "hopper": {"gap_width": "160 mm", "x": [1, 2.5]}}), end="")
    name = "A"
    <BLANKLINE>
    [hopper]
    gap_width = "160 mm"
    x = [1, 2.5]
    """

    def key(k: object) -> str:
        k = str(k)
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, Mapping):
            return "{" + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")

    def section(prefix: str, t: Mapping[str, Any]) -> list[str]:
        scalars = [f"{key(k)} = {value(v)}" for k, v in t.items() if not isinstance(v, Mapping)]
        out = ([f"[{prefix}]"] if prefix else []) + scalars
        for k, v in t.items():
            if isinstance(v, Mapping):
                out += ["", *section(f"{prefix}.{key(k)}" if prefix else key(k), v)]
        return out

    return "\n".join(section("", table)).lstrip("\n") + "\n"
