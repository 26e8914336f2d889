"""Every file pulsectl writes, written whole or not at all: text, strict JSON, CSV, PNG figures.

- :func:`atomic_write`: a temporary file beside the target, renamed over it on success;
- :class:`FileSet`: the several files of one ``--out DIR`` (tune, calibrate, sweep, truths),
  staged beside DIR and swapped in whole, so that DIR holds the old set or the new one;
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
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from pulsectl.errors import OutputError

__all__ = [
    "FileSet",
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


#: The hidden directories of a :class:`FileSet`: ``.DIR.pulsectl-new.PID.TOKEN`` (and ``-old``); a
#: ``pulsectl-set-`` prefix is what tune, calibrate and sweep named theirs before they shared this one.
_SET_HIDDEN = re.compile(
    r"^\.(?P<name>.+)\.pulsectl-(?:set-)?(?P<kind>new|old)\.(?P<pid>\d+)\.(?P<token>[0-9a-f]+)$"
)
#: Tokens of the sets this process has open (their hidden directories are no leftovers).
_OPEN_SETS: set[str] = set()
#: What a set does with the other entries of DIR (:class:`FileSet`'s ``others``).
OTHERS = ("keep", "refuse")


def _set_in_use(pid: int, token: str) -> bool:
    """Whether the hidden directory of ``pid`` and ``token`` may belong to a set still being written."""
    if pid == os.getpid():
        return f"{pid}.{token}" in _OPEN_SETS
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # exists, owned by someone else
    return True


class FileSet:
    """The files one command writes into ``--out DIR``, staged beside DIR and swapped in whole.

    Each file is written (whole, :func:`atomic_write`) into a staging directory beside DIR on the
    same file system, ``.DIR.pulsectl-new.PID.TOKEN``; :meth:`commit` then carries into it
    whatever else DIR holds (not this set's ``names``: hard links to the files, a symlink made
    again, a directory moved) and swaps it in with two renames, DIR to
    ``.DIR.pulsectl-old.PID.TOKEN`` and the staging directory to DIR. DIR therefore holds the
    earlier set or this one, each whole, whenever the process is killed; never a new grid beside
    an old heatmap. Between the two renames DIR is missing and both sets are whole under their
    hidden names: the next set opened on DIR renames the old one back and removes every leftover
    of its naming whose process is gone (no stray ``.tmp`` stays).

    A file of the set that this run does not write is absent afterwards (an interrupted tuning
    keeps only its grid; no stale ``plot.png`` after ``simulate --no-plot``). ``others`` is the
    policy for DIR's other entries when the set is opened: ``keep`` (tune, calibrate, sweep,
    truths) keeps a user's files beside the set and refuses a directory in DIR; ``refuse``
    (``simulate --out``, :class:`pulsectl.simulation.outputs.OutputSet`) takes a DIR that holds
    nothing but the set's files, since the whole directory is the run's. Either way what appears
    in DIR while the set is written is carried over. Every error is one
    :class:`~pulsectl.errors.OutputError` naming ``option``, DIR and what could not be done.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike[str],
        names: Sequence[str],
        *,
        option: str = "--out",
        others: str = "keep",
    ) -> None:
        if others not in OTHERS:
            raise ValueError(f"others must be one of {OTHERS}, got {others!r}")
        self.option = option
        self.shown = os.fspath(out_dir)
        if not self.shown.strip():
            raise OutputError(f"{option} must name a directory, got the empty string")
        self.path = Path(self.shown)  # the user's spelling, for the names printed
        self.names = tuple(names)
        self.others = others
        self._target = Path(os.path.realpath(self.shown))  # where the renames happen (a link is followed)
        self.written: list[Path] = []
        self._committed = False
        self._check_target()
        with self.errors("make its parent directory"):
            self._target.parent.mkdir(parents=True, exist_ok=True)
        self.recover()
        self._token = f"{os.getpid()}.{secrets.token_hex(4)}"
        _OPEN_SETS.add(self._token)
        self.staging = self._hidden("new")
        self._old = self._hidden("old")
        with self.errors("make a directory beside it"):
            self.staging.mkdir(mode=0o777)

    def _check_target(self) -> None:
        """DIR is a directory (or not there yet) whose other entries ``others`` allows."""
        target = self._target
        if target.exists() and not target.is_dir():
            raise OutputError(f"{self.option} {self.shown}: is a file, not a directory")
        if not target.is_dir():
            return
        with self.errors("list it"):
            entries = sorted(p for p in target.iterdir() if p.name not in self.names)
        if self.others == "refuse" and entries:
            raise OutputError(
                f"{self.option} {self.shown}: holds {entries[0].name!r}, which is not a file of a run "
                f"({', '.join(self.names)}); a run replaces the whole directory, so give "
                "a new or empty one, or one that a run wrote"
            )
        folders = [p.name for p in entries if p.is_dir()]
        if folders:
            raise OutputError(
                f"{self.option} {self.shown}: holds the directory {folders[0]!r}; a run swaps in its files "
                "with the directory's other files, not its directories: give a new or empty one"
            )

    def _hidden(self, kind: str) -> Path:
        return self._target.parent / f".{self._target.name}.pulsectl-{kind}.{self._token}"

    def error(self, action: str, exc: OSError) -> OutputError:
        """An OSError as one line: ``--out DIR: cannot ACTION: reason`` (no hidden name, no errno)."""
        reason = exc.strerror or str(exc) or type(exc).__name__
        return OutputError(f"{self.option} {self.shown}: cannot {action}: {reason}")

    @contextlib.contextmanager
    def errors(self, action: str) -> Iterator[None]:
        """OSError (ENOSPC, EACCES) in the block as :meth:`error`'s one line."""
        try:
            yield
        except OutputError:
            raise
        except OSError as exc:
            raise self.error(action, exc) from exc

    def recover(self) -> None:
        """Finish what an earlier, killed run on DIR left: roll back a half-done swap, remove leftovers."""
        found = []
        with contextlib.suppress(OSError):
            for p in self._target.parent.iterdir():
                m = _SET_HIDDEN.match(p.name)
                if m and m["name"] == self._target.name and not _set_in_use(int(m["pid"]), m["token"]):
                    found.append((m["kind"], p))
        if not self._target.exists():
            olds = sorted((p for kind, p in found if kind == "old"), key=lambda p: p.stat().st_mtime)
            if olds:
                with self.errors("restore the earlier run's files"):
                    os.rename(olds[-1], self._target)
                found = [(k, p) for k, p in found if p != olds[-1]]
        for _, p in found:
            shutil.rmtree(p, ignore_errors=True)

    def write(self, name: str, writer: Callable[[Path], None]) -> Path:
        """``writer(path)`` writes the file ``name`` into the staging directory; returns DIR/name.

        A writer that writes nothing there (a figure with nothing to draw) adds no file to the set.
        """
        if name not in self.names:
            raise ValueError(f"{name!r} is not a file of this set {self.names}")
        with self.errors(f"write {name}"):
            writer(self.staging / name)
        shown = self.path / name
        if shown not in self.written and (self.staging / name).exists():
            self.written.append(shown)
        return shown

    def write_text(self, name: str, text: str) -> Path:
        """The text file ``name``, whole."""

        def write(path: Path) -> None:
            with atomic_write(path) as f:
                f.write(text)

        return self.write(name, write)

    def commit(self) -> list[Path]:
        """Swap the staged files in for DIR (with DIR's other entries); returns the files written."""
        with self.errors("write its files"):
            fsync_directory(self.staging, strict=True)
        with self.errors("replace it"):
            if self._target.exists():
                self._carry_over()
                os.rename(self._target, self._old)
            # The window: DIR is missing, both sets are whole (see recover()).
            os.rename(self.staging, self._target)
            self._committed = True
        fsync_directory(self._target.parent)
        shutil.rmtree(self._old, ignore_errors=True)  # what stays (an I/O error) the next run removes
        _OPEN_SETS.discard(self._token)
        return list(self.written)

    def _carry_over(self) -> None:
        """DIR's entries that are not this set's into the staged set: a file linked (it stays in the old
        set too until the swap), a symlink made again, a directory (one that appeared during the run:
        it cannot be linked) moved."""
        for p in self._target.iterdir():
            if p.name in self.names or (self.staging / p.name).exists():
                continue
            if p.is_symlink():
                os.symlink(os.readlink(p), self.staging / p.name)
            elif p.is_dir():
                os.rename(p, self.staging / p.name)
            else:
                os.link(p, self.staging / p.name)

    def abort(self) -> None:
        """Remove the staging directory; DIR keeps its earlier set."""
        if not self._committed:
            if not self._target.exists() and self._old.exists():
                with contextlib.suppress(OSError):
                    os.rename(self._old, self._target)  # stopped between the two renames: roll back
            shutil.rmtree(self.staging, ignore_errors=True)
        _OPEN_SETS.discard(self._token)

    def __enter__(self) -> FileSet:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._committed:
            self.abort()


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
