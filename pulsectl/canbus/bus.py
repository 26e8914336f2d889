"""The one module of pulsectl that opens python-can buses (and CAN log files).

Commands take python-can's standard bus flags (``-i/--interface``,
``-c/--channel``, ``-b/--bitrate``, ``--bus-kwargs``; :func:`can.cli.add_bus_arguments`),
``virtual`` by default. Nodes and links never open a bus: they get one.
"""

from __future__ import annotations

import argparse
import contextlib
import struct
import time
import uuid
import zlib
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import can.cli
import can.util

from pulsectl.errors import OptionError, PulsectlError

#: Log formats that ``--can-log`` writes, by file extension.
LOG_SUFFIXES = (".blf", ".asc")
DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "pulsectl"


class BusOpenError(PulsectlError, OSError):
    """A bus could not be opened (no such interface or channel, no driver, no permission)."""


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus flags, ``virtual`` on channel ``pulsectl`` by default."""
    can.cli.add_bus_arguments(parser, group_title="CAN bus (python-can's flags)")
    parser.set_defaults(interface=DEFAULT_INTERFACE, channel=DEFAULT_CHANNEL)
    # python-can's own help says -i falls back to its configuration files; open_bus never reads them.
    helps = {
        "interface": "python-can interface, e.g. socketcan, pcan, kvaser, vector; python-can's "
        "configuration files (~/.canrc, CAN_INTERFACE, ...) are not read",
        "channel": "channel of the interface, e.g. vcan0 or can0 for socketcan; any name on virtual",
        "bitrate": "bit rate of the bus in bit/s, > 0, e.g. 500000 (default: the interface's own; the "
        "virtual interface has none and ignores it)",
        "data_bitrate": "bit rate of the CAN FD data phase in bit/s, > 0 (the virtual interface ignores it)",
        "fd": "open the bus in CAN FD mode, e.g. to share a bus that carries CAN FD frames; the frames this "
        "node sends keep the format the DBC or the EDS gives them (classical CAN, both)",
    }
    for action in parser._actions:
        if action.dest in helps:
            action.help = helps[action.dest]
        if action.dest == "interface":
            action.metavar = "INTERFACE"  # not the list of every choice; a wrong one still lists them
        if action.dest == "bus_kwargs":
            action.__class__ = BusKwargsAction
            action.metavar = "KEY=VALUE"
            action.help = (
                "keyword arguments of the bus class, e.g. --bus-kwargs app_name=MyCanApp serial=1234 "
                "(values as python-can reads them: 1234 an int, true a bool); each key once, "
                "with a value; repeated --bus-kwargs add up"
            )
    parser.add_argument(
        "--can-log", metavar="FILE", help="record every frame to FILE (.blf or .asc, by extension)"
    )


class BusKwargsAction(argparse.Action):
    """``--bus-kwargs KEY=VALUE ...``, each item checked: a one-line :class:`OptionError` naming the
    item and the rule where it has no ``=``, an empty key or value, a key that is no Python name
    (it becomes a keyword argument) or a key given before. Values as python-can converts them
    (:func:`can.util.cast_from_string`); the items of repeated ``--bus-kwargs`` add up.

    python-can's own action took ``x=`` (an empty string), kept the last of a repeated key and
    answered a bad item without saying what was wrong with it.
    """

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        flag = option_string or "--bus-kwargs"
        kwargs = dict(getattr(namespace, self.dest, None) or {})  # of an earlier --bus-kwargs
        for item in values:
            key, eq, value = item.partition("=")
            rule = ""
            if not eq:
                rule = "has no '=' (each item is KEY=VALUE, e.g. app_name=MyCanApp)"
            elif not key.strip():
                rule = "has an empty key (each item is KEY=VALUE)"
            elif not key.isidentifier():
                rule = "has a key that is not a Python name (letters, digits, _; no digit first)"
            elif not value.strip():
                rule = f"has an empty value (each item is KEY=VALUE: give {key} a value)"
            elif key in kwargs:
                rule = f"repeats the key {key} (given before as {key}={kwargs[key]})"
            if rule:
                raise OptionError(f"{flag} item {item!r} {rule}")
            kwargs[key] = can.util.cast_from_string(value)
        setattr(namespace, self.dest, kwargs)


def _check_bus_options(args: argparse.Namespace) -> None:
    """A one-line :class:`OptionError` where ``-b/--bitrate`` or ``--data-bitrate`` is not > 0.

    Whichever the interface: python-can passes the number on unchecked (``virtual`` ignores it,
    as its ``--help`` says; a real interface fails in its own words or not at all).
    """
    for dest, flag in (("bitrate", "-b/--bitrate"), ("data_bitrate", "--data-bitrate")):
        value = getattr(args, dest, None)
        if value is not None and value <= 0:
            raise OptionError(f"{flag} must be a bit rate > 0 bit/s, e.g. 500000, got {value}")


def open_bus(args: argparse.Namespace, **kwargs) -> can.BusABC:
    """The bus the flags name; one line of error where it cannot be opened.

    python-can's configuration files (~/.canrc, CAN_INTERFACE, ...) are not read:
    what the command line says is what is opened. The flags are checked first
    (:func:`_check_bus_options`).
    """
    _check_bus_options(args)
    try:
        return can.cli.create_bus_from_namespace(args, ignore_config=True, **kwargs)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError, ImportError) as exc:
        cause = exc.__cause__ or exc
        where = f"interface {getattr(args, 'interface', None)!r}, channel {getattr(args, 'channel', None)!r}"
        raise BusOpenError(f"cannot open the CAN bus ({where}): {' '.join(str(cause).split())}") from exc


@contextlib.contextmanager
def virtual_bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two ends of a fresh in-process ``virtual`` channel that keep the senders' (simulated) timestamps."""
    channel = f"pulsectl-{uuid.uuid4().hex}"
    buses = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True, ignore_config=True)
        for _ in range(2)
    ]
    try:
        yield buses[0], buses[1]
    finally:
        for bus in buses:
            bus.shutdown()


class SimulatedFrame(can.Message):
    """A :class:`can.Message` made with no checks and its payload kept as given (bytes).

    The simulated-time nodes send one per frame where nothing records the frames:
    python-can's constructor (defaults, a bytearray copy) was a tenth of a frame's
    cost there. Every attribute of a data frame is set as ``can.Message`` sets it,
    but ``data`` is the (immutable) bytes the codec made. A ``--can-log`` run gets
    ``can.Message`` itself.
    """

    __slots__ = ()

    def __init__(
        self, timestamp: float, arbitration_id: int, is_extended_id: bool, is_fd: bool, data: bytes
    ) -> None:
        self.timestamp = timestamp
        self.arbitration_id = arbitration_id
        self.is_extended_id = is_extended_id
        self.is_remote_frame = False
        self.is_error_frame = False
        self.channel = None
        self.is_fd = is_fd
        self.is_rx = True
        self.bitrate_switch = False
        self.error_state_indicator = False
        self.data = data
        self.dlc = len(data)


class SimulatedBus(can.BusABC):
    """One end of an in-process bus for a simulated-time loop: a frame sent is queued at the other end.

    python-can's ``virtual`` bus deep-copies every frame for every receiver and
    guards its queues with locks, for ends in other threads; in simulated time
    both nodes run in one thread and neither changes a frame it got, so the
    frame itself is passed on (the sender's timestamp kept, as ``virtual`` with
    ``preserve_timestamps``). ``recv(timeout=0)`` never waits; a longer timeout
    waits on the wall clock for a frame from another thread. Filters
    (``can_filters``) apply as on any python-can bus.

    ``on_queued``, where set, is called after each frame queued at this end: a
    simulated-time receiver learns when it has work, and need not wake at every
    tick to find none.
    """

    def __init__(self, channel: str = DEFAULT_CHANNEL, **kwargs) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"simulated-time bus {channel!r}"
        self._queue: deque[can.Message] = deque()
        self._peers: list[SimulatedBus] = []
        self.on_queued: Callable[[], None] | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        for peer in self._peers:
            peer._queue.append(msg)
            if peer.on_queued is not None:
                peer.on_queued()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._queue:
            if deadline is not None and time.monotonic() >= deadline:
                return None, False
            time.sleep(0.0005)
        return self._queue.popleft(), False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # The simulated-time loop drains with timeout 0 several times a tick: no clock, no lock.
        if timeout == 0.0 and self._filters is None:
            if self._is_shutdown:
                raise can.CanOperationError(f"{self.channel_info} is shut down")
            return self._queue.popleft() if self._queue else None
        return super().recv(timeout)

    def take_all(self) -> list[can.Message]:
        """Every frame waiting at this end, in order, taken at once: what ``recv(timeout=0)`` until
        None gives (filters applied). The simulated-time nodes drain so once a tick."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        if self._filters is not None:
            return list(iter(lambda: self.recv(timeout=0.0), None))
        frames = list(self._queue)
        self._queue.clear()
        return frames


@contextlib.contextmanager
def simulated_bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two ends of a fresh :class:`SimulatedBus` (simulated time; the senders' timestamps kept)."""
    a, b = SimulatedBus(), SimulatedBus()
    a._peers.append(b)
    b._peers.append(a)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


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
