"""The in-process bus of a simulated-time loop: two ends of one channel in one thread, no copies."""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable, Iterator

import can

from pulsectl.canbus.options import DEFAULT_CHANNEL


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
