"""CAN log files: the ``--can-log`` writer, and the BLF/ASC readers that say what a cut log lost."""

from __future__ import annotations

import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import can

from pulsectl.canbus.bus import BusOpenError
from pulsectl.errors import PulsectlError

#: Log formats that ``--can-log`` writes, by file extension.
LOG_SUFFIXES = (".blf", ".asc")


#: Most wall-clock seconds a ``--can-log`` holds frames in memory before they reach the file.
LOG_FLUSH_PERIOD_S = 1.0


class LogWriteError(PulsectlError, OSError):
    """``--can-log`` could not be written (a full disk, an I/O error): one line naming the file."""


class FlushingLog(can.Listener):
    """A python-can log writer that puts what it holds into the file at least every ``period_s``.

    python-can's ``BLFWriter`` keeps frames in memory until a log container of 128 kB of
    uncompressed data is full (hours of a node's traffic), and the file object buffers what it
    writes, so a killed logger left a BLF of 0 bytes. Here, on the first frame at least
    ``period_s`` (wall clock) after the last flush, the writer's open container is written out
    whole (``BLFWriter._flush``, its own step when a container is full) and the file flushed:
    a logger killed at any moment leaves the header and every container up to about
    ``period_s`` before, which :func:`read_log` decodes (saying the header was never completed).
    An ASC writer's file is flushed the same way. A write error (ENOSPC) is one
    :class:`LogWriteError` naming ``--can-log`` and the file.
    """

    def __init__(self, writer: can.Listener, path: str, period_s: float = LOG_FLUSH_PERIOD_S) -> None:
        self.writer = writer
        self.path = path
        self.period_s = period_s
        self._last = time.monotonic()

    def _error(self, exc: OSError) -> LogWriteError:
        return LogWriteError(f"--can-log {self.path}: cannot write: {exc.strerror or exc}")

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.writer.on_message_received(msg)
            now = time.monotonic()
            if now - self._last >= self.period_s:
                self._last = now
                self.flush()
        except OSError as exc:
            raise self._error(exc) from exc

    def flush(self) -> None:
        """Write out the open container (BLF) and flush the file."""
        container = getattr(self.writer, "_flush", None)
        if isinstance(self.writer, can.BLFWriter) and container is not None:
            container()
        file = getattr(self.writer, "file", None)
        if file is not None and not file.closed:
            file.flush()

    def stop(self) -> None:
        try:
            self.writer.stop()
        except OSError as exc:
            raise self._error(exc) from exc


def open_log(path: str | None) -> FlushingLog | None:
    """A python-can logger for ``--can-log`` (BLF or ASC by the file's extension), or None.

    It flushes at least every :data:`LOG_FLUSH_PERIOD_S` (:class:`FlushingLog`).
    """
    if not path:
        return None
    suffix = Path(path).suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise BusOpenError(f"--can-log must end in {' or '.join(LOG_SUFFIXES)}, got {path!r}")
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        log = FlushingLog(can.Logger(path), path)
        log.flush()  # the header now: a logger killed before its first period leaves a valid, empty BLF
        return log
    except OSError as exc:
        raise BusOpenError(f"--can-log: cannot write {path}: {exc.strerror or exc}") from exc


#: What python-can raises on a log it cannot read: missing, unknown format, truncated or corrupt.
_LOG_ERRORS = (OSError, ValueError, struct.error, zlib.error, can.io.blf.BLFParseError)


def _unreadable(path: str, why: object) -> BusOpenError:
    return BusOpenError(f"cannot read the CAN log {path}: {' '.join(str(why).split())}")


def log_formats() -> list[str]:
    """The extensions of the CAN logs :func:`read_log` reads, sorted: python-can's readers and its plugins'.

    >>> {".asc", ".blf"} <= set(log_formats())
    True
    """
    return sorted(can.io.player.MESSAGE_READERS)


def read_log(path: str, warnings: list[str]) -> Iterator[can.Message]:
    """The frames of a CAN log (BLF, ASC or any format ``can.LogReader`` knows, by extension), in order.

    A missing, empty or unreadable file (not a BLF, a BLF cut inside its header, damage
    before the first frame), a directory, or a format python-can does not know (the
    message lists the extensions it reads, :func:`log_formats`), is a one-line
    :class:`BusOpenError` naming the file.

    A BLF or ASC log that is visibly incomplete still gives the frames it holds whole (of
    a file cut short, the first frames of the complete log; after damage, what python-can
    makes of the rest), and one line saying what is missing or damaged (without the file's
    name) is appended to ``warnings`` after the last frame:

    - BLF (python-can's :class:`can.BLFReader` reads it; the header's sizes are checked
      after): a header that was never completed (python-can's ``BLFWriter`` writes the file
      size and object count only on close: a logger killed or a disk filled leaves 0
      objects there), a file shorter than its header's size (cut after closing), an object
      cut or damaged where the reader stopped, a log container zlib cannot decompress, and
      in a file python-can wrote (application id 5) fewer frames than the header's object
      count or other bytes decompressed than its uncompressed size. Those two are not
      checked in another logger's file: its object count includes objects python-can
      skips (python-can issue 1586).
    - ASC (python-can's :class:`can.ASCReader`): a last line with no end of line (a frame
      cut mid-line, left out: python-can would read it with the bytes it has), no
      ``End TriggerBlock`` line (the logger was not closed), a line python-can cannot read.
    """
    try:
        size = Path(path).stat().st_size
    except OSError as exc:
        raise _unreadable(path, exc.strerror or exc) from exc
    if Path(path).is_dir():
        raise _unreadable(path, "is a directory, not a log file")
    suffix = Path(path).suffix.lower()
    if suffix in (".blf", ".asc") and size == 0:
        raise _unreadable(path, "the file is empty (0 bytes)")
    if suffix == ".blf":
        yield from _read_blf(path, size, warnings)
    elif suffix == ".asc":
        yield from _read_asc(path, warnings)
    else:
        try:
            reader = can.LogReader(path)
        except _LOG_ERRORS as exc:
            known = log_formats()  # after LogReader, which registers python-can's reader plugins
            written = "".join(Path(path).suffixes[-2:] if suffix == ".gz" else [suffix]).lower()
            if written.removesuffix(".gz") not in known:
                shown = f'"{written}"' if written else "(no extension)"
                read = ", ".join(known)
                why = f"unknown log format {shown}; read are {read}, or one of them gzipped (.asc.gz)"
                raise _unreadable(path, why) from exc
            raise _unreadable(path, exc) from exc
        with reader:
            if size == 0:
                raise _unreadable(path, "the file is empty (0 bytes)")
            try:
                yield from reader
            except _LOG_ERRORS as exc:  # a truncated or corrupt file
                raise _unreadable(path, exc) from exc


class _CountingBLFReader(can.io.BLFReader):
    """python-can's BLF reader, counting the log containers it decompressed and their bytes.

    ``BLFReader`` decompresses each container and hands the data to ``_parse_container``
    (python-can 4); were that method renamed, nothing is counted and ``counts_containers`` is False.
    """

    counts_containers = hasattr(can.io.BLFReader, "_parse_container")

    def __init__(self, path: str) -> None:
        super().__init__(path)
        self.containers = 0
        self.uncompressed_bytes = 0

    def _parse_container(self, data: bytes) -> Iterator[can.Message]:
        self.containers += 1
        self.uncompressed_bytes += len(data)
        return super()._parse_container(data)


def _read_blf(path: str, size: int, warnings: list[str]) -> Iterator[can.Message]:
    """:func:`read_log` of a BLF file (see there)."""
    blf = can.io.blf
    with open(path, "rb") as file:
        head = file.read(blf.FILE_HEADER_STRUCT.size)
    if len(head) < blf.FILE_HEADER_STRUCT.size or head[:4] != b"LOGG":
        raise _unreadable(path, f"not a BLF file ({size} bytes, no LOGG header)")
    _, header_size, application_id, *_ = blf.FILE_HEADER_STRUCT.unpack(head)
    if size < header_size:
        raise _unreadable(path, f"the file is cut inside its header ({size} of {header_size} bytes)")
    try:
        reader = _CountingBLFReader(path)
    except _LOG_ERRORS as exc:
        raise _unreadable(path, exc) from exc
    frames = 0
    stopped = ""
    try:
        for frame in reader:
            frames += 1
            yield frame
    except zlib.error as exc:
        stopped = f"a log container after frame {frames} cannot be decompressed (zlib: {exc})"
    except (struct.error, blf.BLFParseError) as exc:
        stopped = f"the object after frame {frames} is cut or damaged ({exc or 'no LOBJ signature'})"
    finally:
        reader.stop()
    missing = [stopped] if stopped else []
    if reader.object_count == 0 and reader.file_size <= header_size < size:
        missing.append(
            "its header was never completed (0 objects, no file size: the logger was not closed, "
            "killed or out of disk?), so the frames the logger still held are missing"
        )
    elif reader.file_size > size:
        missing.append(
            f"the file is cut short: its header says {reader.file_size} bytes and "
            f"{reader.object_count} objects, the file has {size} bytes"
        )
    elif application_id == blf.BLFWriter.application_id and frames < reader.object_count:
        # python-can's BLFWriter counts the frames it writes (and markers, which pulsectl never
        # writes); other loggers count objects that python-can does not read as frames too.
        missing.append(
            f"its header counts {reader.object_count} objects (python-can wrote it: one a frame), "
            f"{reader.object_count - frames} of them were not read: the file is damaged"
        )
    elif application_id == blf.BLFWriter.application_id and reader.counts_containers:
        # BLFWriter adds each container's two headers and its data, uncompressed, to the header's size.
        unpacked = header_size + 32 * reader.containers + reader.uncompressed_bytes
        if unpacked != reader.uncompressed_size:
            missing.append(
                f"its header says {reader.uncompressed_size} bytes uncompressed (python-can wrote it), "
                f"{unpacked} were read: a log container is damaged"
            )
    if stopped and not frames:
        raise _unreadable(path, "; ".join(missing))
    if missing:
        warnings.append(f"incomplete BLF log, {frames} frames read: {'; '.join(missing)}")


class _WholeLines:
    """The lines of a text file that end in a newline; a last line without one is kept in ``cut``."""

    def __init__(self, file) -> None:
        self._file = file
        self.cut = ""
        self.count = 0
        self.last = ""

    def __iter__(self) -> _WholeLines:
        return self

    def __next__(self) -> str:
        line = next(self._file)
        if not line.endswith("\n"):
            self.cut = line
            raise StopIteration
        self.count += 1
        if line.strip():
            self.last = line.strip()
        return line

    def close(self) -> None:
        self._file.close()


def _read_asc(path: str, warnings: list[str]) -> Iterator[can.Message]:
    """:func:`read_log` of an ASC file (see there)."""
    try:
        lines = _WholeLines(open(path))  # the reader closes it
        reader = can.io.ASCReader(lines)
    except _LOG_ERRORS as exc:
        raise _unreadable(path, exc) from exc
    frames = 0
    stopped = ""
    try:
        for frame in reader:
            frames += 1
            yield frame
    except _LOG_ERRORS as exc:
        stopped = f"line {lines.count} cannot be read ({' '.join(str(exc).split())})"
    finally:
        reader.stop()
    missing = [stopped] if stopped else []
    if lines.cut:
        shown = " ".join(lines.cut.split())
        missing.append(f"the last line is cut (no end of line), left out: {shown[:60]!r}")
    if not stopped and lines.last.lower() != "end triggerblock":
        missing.append(
            "no 'End TriggerBlock' line: the logger was not closed (killed, out of disk?) or the file "
            "was cut, so the frames after the last line are missing"
        )
    if not frames and (stopped or reader.timestamps_format is None):
        why = [stopped] if stopped else []
        if reader.timestamps_format is None:
            why.insert(0, "not an ASC log: no frame, no header python-can reads (date ..., base hex|dec ...)")
        raise _unreadable(path, "; ".join(why))
    if missing:
        warnings.append(f"incomplete ASC log, {frames} frames read: {'; '.join(missing)}")
