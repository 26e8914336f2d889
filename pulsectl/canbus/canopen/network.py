"""What the CANopen drive and the CANopen master share: a ``canopen.Network`` on an injected bus.

:class:`NodeNetwork` is python-canopen's network with what both ends of the CiA 402 profile need
on top of it, in real time and in simulated time alike:

- it counts what it sends by CANopen function (:func:`function_of`) and hands each frame to a log
  (``on_frame``), stamped with the node's time (``env.now`` in simulated time, the wall clock in
  real time);
- periodic frames (the producer heartbeat of an NMT slave) go through the same count and log: in
  real time from a thread of their own (not python-can's ``send_periodic``, which some interfaces
  replace with their own), in simulated time (``env`` given) from a SimPy process;
- in simulated time nothing runs on the wall clock: frames are received by the node's own tick,
  which drains the bus (:class:`pulsectl.canbus.nodes.PollingSource`) into :meth:`NodeNetwork.deliver`;
- :meth:`NodeNetwork.deliver` hands canopen only frames of the format CANopen's pre-defined
  connection set uses (11-bit identifier, classic CAN, data frame): the others are counted as
  ``wrong_format`` and dropped, as the DBC nodes do; a node's ``accept`` judges further (the
  length its EDS gives a frame). In real time canopen's notifier hands its frames to
  :meth:`NodeNetwork.deliver` too (not straight to the subscribers, as canopen's own listener does);
- :meth:`NodeNetwork.deliver` notes how far the node has read the bus: the newest arrival among
  the frames it has read (:attr:`NodeNetwork.newest_arrival_s`, the bus's own stamps) and when it
  last read one (:attr:`NodeNetwork.last_read_s`, the node's clock), and how late it read the
  newest of a batch (:attr:`NodeNetwork.lag_s`, on the clock the stamps are in: the wall clock of
  python-can's stamps in real time). A deadline monitor tells by them a frame that did not come from
  one still waiting to be read behind a flood of others, and a node that reads too late to act.

The network never opens or shuts the bus: it belongs to the caller.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import can
import canopen
import simpy

log = logging.getLogger(__name__)

#: A lag beyond which a frame's stamp is taken to be on another clock than the wall clock (1 day), s.
STAMP_PLAUSIBLE_S = 86400.0
#: The CANopen function of each function code of the pre-defined connection set (CiA 301).
FUNCTIONS = {
    0x000: "nmt",
    0x080: "emcy",
    0x180: "tpdo1",
    0x200: "rpdo1",
    0x280: "tpdo2",
    0x300: "rpdo2",
    0x380: "tpdo3",
    0x400: "rpdo3",
    0x480: "tpdo4",
    0x500: "rpdo4",
    0x580: "sdo_tx",
    0x600: "sdo_rx",
    0x700: "heartbeat",
}


@functools.cache  # a pure function of the COB-ID, called for every frame sent and received
def function_of(can_id: int) -> str:
    """The CANopen function of a COB-ID of the pre-defined connection set.

    >>> function_of(0x185), function_of(0x705), function_of(0x000)
    ('tpdo1', 'heartbeat', 'nmt')
    """
    code = can_id & 0x780
    return FUNCTIONS.get(code, f"0x{code:03X}")


def is_connection_set_frame(frame: can.Message) -> bool:
    """True where ``frame`` may be of CiA 301's pre-defined connection set: an 11-bit classic data
    frame of at most 8 bytes, NMT (0x000), SYNC (0x080), or an EMCY, PDO, SDO or heartbeat of node 1-127.

    >>> is_connection_set_frame(can.Message(arbitration_id=0x705, data=b"\\x05", is_extended_id=False))
    True
    >>> is_connection_set_frame(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    False
    """
    if frame.is_extended_id or frame.is_fd or frame.is_error_frame or len(frame.data) > 8:
        return False
    can_id = frame.arbitration_id
    if can_id in (0x000, 0x080):
        return True
    return (can_id & 0x780) in FUNCTIONS and can_id & 0x780 != 0x000 and node_of(can_id) >= 1


def node_of(can_id: int) -> int:
    """The node id of a COB-ID of the pre-defined connection set (0 for NMT and SYNC)."""
    return can_id & 0x7F


class _SimulatedPeriodic:
    """A periodic frame as a SimPy process (``canopen.Network.send_periodic`` in simulated time)."""

    def __init__(self, network: NodeNetwork, can_id: int, data: Any, period_s: float) -> None:
        self.network, self.can_id, self.period_s = network, can_id, period_s
        self.data = bytes(data or b"")
        self.active = True
        assert network.env is not None
        network.env.process(self._run(network.env))

    def _run(self, env: simpy.Environment):
        while self.active:
            self.network.send_message(self.can_id, self.data)
            yield env.timeout(self.period_s)

    def update(self, data: Any) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        self.active = False


class _ThreadPeriodic:
    """A periodic frame on a thread of its own (real time), sent through the network's count and log.

    Not python-can's ``bus.send_periodic``: an interface may replace it with one of its own (the
    remote interface's breaks the connection), and its frames would pass the count and the log.
    """

    def __init__(self, network: NodeNetwork, can_id: int, data: Any, period_s: float) -> None:
        self.network, self.can_id, self.period_s = network, can_id, period_s
        self.data = bytes(data or b"")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"periodic 0x{can_id:03X}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            try:
                self.network.send_message(self.can_id, self.data)
            except (can.CanError, RuntimeError) as exc:  # the bus went away: the node will see it too
                log.error("periodic frame 0x%03X: %s", self.can_id, exc)
                return
            due += self.period_s
            self._stop.wait(max(due - time.monotonic(), 0.0))

    def update(self, data: Any) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


class NodeNetwork(canopen.Network):
    """A canopen network on ``bus`` that counts and logs what it sends; in simulated time with ``env``.

    Parameters
    ----------
    bus : can.BusABC
        Open; the network never shuts it down.
    env : simpy.Environment, optional
        Simulated time: frames are stamped with ``env.now`` and periodic frames are SimPy
        processes. Without it, real time: the wall clock, and a thread for each periodic frame.
    on_frame : callable, optional
        Called with every frame sent (a :class:`can.Logger`, say).
    accept : callable, optional
        Judges each frame received: None to take it, else why it is rejected.
    clock : callable, optional
        The node's clock, for :attr:`last_read_s` (default ``env.now``, or ``time.monotonic``).
    wall : callable, optional
        The clock the frames' arrival stamps are in, for :attr:`lag_s` (default ``env.now`` in
        simulated time, where frames arrive when drained; ``time.time`` in real time, python-can's
        stamps being seconds since the epoch).

    Notes
    -----
    Periodic frames (a producer heartbeat) go out through :meth:`send_message` too, counted and
    logged: from a SimPy process in simulated time, from a thread of their own in real time.
    """

    NOTIFIER_CYCLE = 0.1  # s: how long closing a node may wait for the receiving thread

    def __init__(
        self,
        bus: can.BusABC,
        *,
        env: simpy.Environment | None = None,
        on_frame: Callable[[can.Message], None] | None = None,
        accept: Callable[[can.Message], str | None] | None = None,
        clock: Callable[[], float] | None = None,
        wall: Callable[[], float] | None = None,
    ) -> None:
        super().__init__(bus)
        if clock is None:
            clock = time.monotonic if env is None else (lambda: float(env.now))
        if wall is None:
            wall = time.time if env is None else (lambda: float(env.now))
        self.clock, self.wall = clock, wall
        #: How late the newest frame of the last batch was read, s (0 while unknown).
        self.lag_s = 0.0
        #: The newest arrival (the bus's stamp; its drain's time in simulated time) of a frame read.
        self.newest_arrival_s = -math.inf
        #: When, on :attr:`clock`, the node last read a frame.
        self.last_read_s = -math.inf
        self.env = env
        self.on_frame = on_frame
        self.accept = accept
        self.listeners = [_CheckedListener(self)]  # in place of canopen's, which checks no format
        self.sent: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self._log_lock = threading.Lock()

    @property
    def simulated(self) -> bool:
        return self.env is not None

    def stamp(self) -> float:
        return float(self.env.now) if self.env is not None else time.time()

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        if not self.bus:
            raise RuntimeError("the node's network has no bus")
        msg = can.Message(
            arbitration_id=can_id,
            data=bytes(data),
            is_extended_id=False,
            is_remote_frame=remote,
            timestamp=self.stamp(),
        )
        with self.send_lock:
            self.bus.send(msg)
        if self.notifier is not None:  # canopen's check: a receiving thread's error, in real time
            self.check()
        kind = function_of(can_id)
        self.sent[kind] = self.sent.get(kind, 0) + 1
        self.log_frame(msg)

    def send_periodic(self, can_id: int, data: Any, period: float, remote: bool = False) -> Any:
        if self.env is None:
            return _ThreadPeriodic(self, can_id, data, period)
        return _SimulatedPeriodic(self, can_id, data, period)

    def log_frame(self, msg: can.Message) -> None:
        """Hand a frame to the log, one at a time (the sending and receiving threads share it)."""
        if self.on_frame is not None:
            with self._log_lock:
                self.on_frame(msg)

    def reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def deliver(
        self,
        frames: Iterable[tuple[float | None, can.Message]],
        now: float,
        accept: Callable[[can.Message], str | None] | None = None,
    ) -> None:
        """Hand received frames to canopen's subscribers, each with its arrival (``now`` where None).

        ``accept`` (default: the network's own) may judge a frame further: it returns None to accept
        it, else the reason it is rejected (counted, not delivered).
        """
        accept = accept if accept is not None else self.accept
        self.last_read_s = self.clock()
        newest = self.newest_arrival_s
        for arrival, msg in frames:
            if arrival is None:
                arrival = now
            if arrival > newest:
                newest = self.newest_arrival_s = arrival
            if msg.is_extended_id or msg.is_fd or msg.is_remote_frame or msg.is_error_frame:
                self.reject("wrong_format")
                continue
            why = accept(msg) if accept is not None else None
            if why is not None:
                self.reject(why)
                continue
            kind = function_of(msg.arbitration_id)
            self.received[kind] = self.received.get(kind, 0) + 1
            self.notify(msg.arbitration_id, bytearray(msg.data), arrival)
        if frames and newest > -math.inf:
            lag = self.wall() - newest
            if abs(lag) < STAMP_PLAUSIBLE_S:  # else the interface stamps on a clock of its own
                self.lag_s = lag


class _CheckedListener(can.Listener):
    """canopen's notifier listener, through :meth:`NodeNetwork.deliver` (format, ``accept``, counts)."""

    def __init__(self, network: NodeNetwork) -> None:
        self.network = network

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.network.deliver([(msg.timestamp, msg)], msg.timestamp)
        except Exception as exc:  # a callback's error must not stop the receiving thread (canopen's rule)
            log.error("frame 0x%03X: %s", msg.arbitration_id, exc)
            self.network.reject("callback_error")

    def on_error(self, exc: Exception) -> None:
        log.error("CANopen receive: %s", exc)
