"""The message codec: the one module of pulsectl that speaks cantools.

The DBC shipped beside this module (``hopper.dbc``, also ``pulsectl dbc``) is the
wire contract: identifiers, lengths, cycle times, signal scales, units and
ranges, and the frame format of each message (11-bit or 29-bit identifier,
classical CAN or CAN FD). :class:`MessageCodec` encodes physical values into
protected payloads (:mod:`pulsectl.canbus.e2e`) and checks and decodes received
frames, naming the reason of every rejection.

Every fact of the wire comes from the loaded database: signal layout (start
bit, length, byte order, signedness), scale and offset (cantools' own
conversion of each signal), ranges, value tables, the CRC and alive-counter
signals (found by name). A raw value the DBC's value table names is valid even outside the
signal's range: that is how the DBC declares a special value such as ``HS_Level``'s
``not_available`` (0xFFFF, as J1939 marks a signal "not available"); any other value outside
the range is rejected. :class:`MessageLayout` packs and unpacks a message
with plain integer arithmetic laid out once from cantools' ``Message.signals``
(cantools' generic packing was a third of a simulated-time CAN run); a test
checks it against cantools' ``encode_message``/``decode_message``.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any, NamedTuple

import cantools

from pulsectl.canbus.e2e import COUNTER_MASK, COUNTER_MODULO, E2EReceiver, frame_crc, protect
from pulsectl.errors import PulsectlError

DBC_NAME = "hopper.dbc"
#: Reasons a frame is rejected, in the order they are checked.
#: ``wrong_format``: an error or remote frame, or an identifier the DBC knows in
#: another frame format (29-bit for 11-bit, CAN FD for classical CAN).
REJECTIONS = (
    "wrong_format",
    "unknown_id",
    "wrong_length",
    "bad_crc",
    "out_of_range",
    "counter_repeated",
    "counter_jump",
    "counter_resync",
)


#: Checked payloads a codec remembers per identifier (:meth:`MessageCodec.receive_frame`).
SEEN_PAYLOADS = 4096


class CodecError(PulsectlError, ValueError):
    """A frame could not be encoded (a value out of its DBC range, an unknown message)."""


class DbcError(PulsectlError, ValueError):
    """The DBC does not hold what pulsectl needs of it (a signal, a value table, the E2E layout)."""


def dbc_text() -> str:
    """The DBC file shipped in the package, as text."""
    return resources.files("pulsectl.canbus").joinpath(DBC_NAME).read_text(encoding="utf-8")


@functools.lru_cache(maxsize=1)
def load_database() -> cantools.database.can.Database:
    """The shipped DBC, loaded once per process (read only: nothing in pulsectl changes it)."""
    return cantools.database.load_string(dbc_text(), database_format="dbc")


@dataclass(frozen=True)
class FrameFormat:
    """The format a message has on the wire, as the DBC gives it."""

    is_extended_id: bool
    is_fd: bool
    length: int


@dataclass(frozen=True)
class Decoded:
    """A frame that passed every check: message name, physical signal values, receive time."""

    name: str
    signals: dict[str, float]
    timestamp: float


class Received(NamedTuple):
    """The verdict on one received frame (:meth:`MessageCodec.receive`).

    ``name`` is the DBC's message of the identifier (None where it knows none);
    ``signals`` the physical values of an accepted frame (None where it is
    rejected); ``reason`` why it is rejected (one of :data:`REJECTIONS`, None
    where it is accepted). A named tuple: one is made per frame received, and a
    frozen dataclass took a tenth of a simulated-time CAN run to build.
    """

    name: str | None
    signals: dict[str, float] | None
    reason: str | None
    timestamp: float

    @property
    def accepted(self) -> bool:
        return self.reason is None


#: A :class:`Received` from a tuple of its fields, without the Python frame of its ``__new__``.
_received = functools.partial(tuple.__new__, Received)


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal sits in the payload, read from cantools' ``Signal`` (never re-typed)."""

    name: str
    #: Shift of the signal's least significant bit in the payload read as one integer
    #: (little endian for Intel signals, big endian for Motorola ones).
    #: ``to_raw``, ``scale`` and ``offset`` are cantools' own conversion of
    #: the signal (an int raw value for every signal but floating-point ones, left to cantools).
    shift: int
    length: int
    big_endian: bool
    signed: bool
    minimum: float
    maximum: float
    scale: float
    offset: float
    to_raw: Callable[[float], Any]

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


class MessageLayout:
    """One message of the DBC, laid out once for packing and unpacking with integer arithmetic.

    ``pack`` and ``unpack`` give the same bytes and values as cantools'
    ``Message.encode(..., scaling=True)`` and ``decode(..., decode_choices=False)``
    (they use each signal's own cantools conversion); messages this cannot lay
    out (multiplexed, floating-point signals) are left to cantools.
    """

    def __init__(self, msg: cantools.database.can.Message) -> None:
        self.message = msg
        self.name: str = msg.name
        self.frame_id: int = msg.frame_id
        self.length: int = int(msg.length)
        self.format = FrameFormat(bool(msg.is_extended_frame), bool(msg.is_fd), self.length)
        self.cycle_time_s = (msg.cycle_time or 0) / 1000.0
        self.crc_signal = _e2e_signal(msg, "CRC", start=0, length=8)
        counter_bits = COUNTER_MODULO.bit_length() - 1
        self.counter_signal = _e2e_signal(msg, "AliveCounter", start=8, length=counter_bits)
        self.compiled = not msg.is_multiplexed() and not any(s.is_float for s in msg.signals)
        self.signals = tuple(_layout(s, self.length) for s in msg.signals)
        self.by_name = {s.name: s for s in self.signals}
        #: The DBC's named values (VAL_) of the signals that have them.
        self.choices = {
            s.name: {int(k): str(v) for k, v in s.choices.items()} for s in msg.signals if s.choices
        }
        #: The signals a sender gives (all but the CRC and the counter, which protection writes).
        self.payload_signals = tuple(
            s for s in self.signals if s.name not in (self.crc_signal, self.counter_signal)
        )
        self.payload_names = frozenset(s.name for s in self.payload_signals)
        self._counter_shift = self.by_name[self.counter_signal].shift
        #: (name, minimum, maximum) of every signal, and of the payload signals.
        self.ranges = tuple((s.name, s.minimum, s.maximum) for s in self.signals)
        self.payload_ranges = tuple((s.name, s.minimum, s.maximum) for s in self.payload_signals)
        #: Physical values of the named raw values (VAL_) outside a signal's range, by signal: valid
        #: special values ("not_available"), computed as unpack computes them.
        self.named_outside = {
            s.name: frozenset(
                v
                for v in (float(raw * s.scale + s.offset) for raw in self.choices[s.name])
                if not s.minimum <= v <= s.maximum
            )
            for s in self.signals
            if s.name in self.choices
        }
        # Flat tuples for the loops of pack and unpack (attribute access is their main cost).
        self._pack_little = tuple(
            (s.name, s.shift, s.mask, s.to_raw) for s in self.payload_signals if not s.big_endian
        )
        self._pack_big = tuple(
            (s.name, s.shift, s.mask, s.to_raw) for s in self.payload_signals if s.big_endian
        )
        self._unpack = tuple(
            (s.name, s.big_endian, s.shift, s.mask, 1 << (s.length - 1) if s.signed else 0, s.scale, s.offset)
            for s in self.signals
        )

    def pack(self, values: dict[str, float]) -> bytes:
        """The payload of the physical ``values`` of the payload signals (in range), CRC and counter 0.

        :func:`pulsectl.canbus.e2e.protect` writes those two.
        """
        if not self.compiled:
            values = {self.crc_signal: 0, self.counter_signal: 0, **values}
            return self.message.encode(values, scaling=True, strict=False)
        little = 0
        for name, shift, mask, to_raw in self._pack_little:
            little |= (to_raw(values[name]) & mask) << shift
        if not self._pack_big:
            return little.to_bytes(self.length, "little")
        # Both byte orders: the Motorola signals go into the payload read as a big-endian integer.
        merged = int.from_bytes(little.to_bytes(self.length, "little"), "big")
        for name, shift, mask, to_raw in self._pack_big:
            merged |= (to_raw(values[name]) & mask) << shift
        return merged.to_bytes(self.length, "big")

    def unpack(self, data: bytes) -> dict[str, float]:
        """Physical values of every signal of a payload of the DBC's length."""
        if not self.compiled:
            decoded = self.message.decode(data, decode_choices=False, scaling=True)
            return {k: float(v) for k, v in decoded.items()}
        little = int.from_bytes(data, "little")
        big = int.from_bytes(data, "big") if self._pack_big else 0
        out = {}
        for name, big_endian, shift, mask, sign_bit, scale, offset in self._unpack:
            raw = ((big if big_endian else little) >> shift) & mask
            if raw & sign_bit:
                raw -= sign_bit << 1
            # cantools' raw_to_scaled of every integer conversion, with its own scale and offset.
            out[name] = float(raw * scale + offset)
        return out

    def pack_protected(self, values: dict[str, float], counter: int) -> bytes:
        """:meth:`pack` with the alive counter and the CRC written (:func:`~pulsectl.canbus.e2e.protect`)."""
        if not self.compiled or self._pack_big:
            return protect(self.frame_id, self.pack(values), counter)
        little = (counter % COUNTER_MODULO) << self._counter_shift
        for name, shift, mask, to_raw in self._pack_little:
            little |= (to_raw(values[name]) & mask) << shift
        # The CRC over bytes 1.. goes into byte 0, as protect() writes it.
        return (little & ~0xFF | frame_crc(self.frame_id, little.to_bytes(self.length, "little"))).to_bytes(
            self.length, "little"
        )


def _e2e_signal(msg, suffix: str, *, start: int, length: int) -> str:
    """The name of the message's E2E signal ``<prefix>_<suffix>``, checked to sit where e2e writes it."""
    found = [s for s in msg.signals if s.name.endswith("_" + suffix)]
    if len(found) != 1:
        names = [s.name for s in found]
        raise DbcError(f"{DBC_NAME}: message {msg.name} must have one signal *_{suffix}, got {names}")
    sig = found[0]
    if (sig.start, sig.length, sig.byte_order, sig.is_signed) != (start, length, "little_endian", False):
        raise DbcError(
            f"{DBC_NAME}: {msg.name}.{sig.name} must be unsigned little-endian at bit {start}, "
            f"{length} bits (the E2E layout), got bit {sig.start}, {sig.length} bits, {sig.byte_order}"
        )
    return sig.name


def _layout(sig, length_bytes: int) -> SignalLayout:
    big_endian = sig.byte_order == "big_endian"
    if big_endian:
        # cantools' Motorola start bit is the MSB in sawtooth numbering; in network order
        # (bit 0 = MSB of byte 0) it is 8 * (start // 8) + 7 - start % 8.
        msb = 8 * (sig.start // 8) + 7 - sig.start % 8
        shift = 8 * length_bytes - msb - sig.length
    else:
        shift = sig.start
    conv = sig.conversion
    return SignalLayout(
        name=sig.name,
        shift=shift,
        length=int(sig.length),
        big_endian=big_endian,
        signed=bool(sig.is_signed),
        minimum=-math.inf if sig.minimum is None else float(sig.minimum),
        maximum=math.inf if sig.maximum is None else float(sig.maximum),
        scale=conv.scale,
        offset=conv.offset,
        to_raw=conv.numeric_scaled_to_raw,
    )


@functools.lru_cache(maxsize=1)
def _layouts() -> dict[str, MessageLayout]:
    return {m.name: MessageLayout(m) for m in load_database().messages}


class MessageCodec:
    """Encode and check-and-decode the frames of the DBC, with E2E protection.

    One codec per node: it holds the send counters and the receive state.

    Examples
    --------
    >>> tx, rx = MessageCodec(), MessageCodec()
    >>> frame_id, data = tx.encode("DriveCommand", DC_RunRequest=1, DC_FaultReset=0, DC_TargetFrequency=25.0)
    >>> hex(frame_id), len(data)
    ('0x101', 4)
    >>> rx.receive(frame_id, data, timestamp=0.0).signals["DC_TargetFrequency"]
    25.0
    """

    def __init__(self) -> None:
        self.db = load_database()
        self._by_name = _layouts()
        self._by_id = {m.frame_id: m for m in self._by_name.values()}
        self._counters: Counter[str] = Counter()
        self._receivers = {m.frame_id: E2EReceiver(m.frame_id) for m in self._by_name.values()}
        #: Payloads that passed the CRC and range checks, with their values, by identifier: both are
        #: functions of the bytes alone, and a cyclic sender repeats its payloads (at most
        #: SEEN_PAYLOADS kept per identifier). The alive counter is checked on every frame.
        self._seen: dict[int, dict[bytes, dict[str, float]]] = {
            m.frame_id: {} for m in self._by_name.values()
        }
        #: Protected payloads encoded before, by message: (counter mod 16, the values as given) ->
        #: (frame id, payload). The bytes are a function of the two alone, and a cyclic sender
        #: repeats its values (at most SEEN_PAYLOADS kept per message); only values that passed
        #: the range check are kept, so a value out of range is refused every time.
        self._packed: dict[str, dict[tuple, tuple[int, bytes]]] = {name: {} for name in self._by_name}
        self.rejected: Counter[str] = Counter()
        self.accepted: Counter[str] = Counter()

    def layout(self, name: str) -> MessageLayout:
        try:
            return self._by_name[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {DBC_NAME}; known: {sorted(self._by_name)}") from None

    def message(self, name: str):
        """cantools' ``Message`` of ``name``."""
        return self.layout(name).message

    def signal(self, message: str, signal: str) -> SignalLayout:
        """The DBC's signal ``signal`` of ``message`` (layout, range, scale)."""
        try:
            return self.layout(message).by_name[signal]
        except KeyError:
            raise DbcError(f"{DBC_NAME}: message {message} has no signal {signal!r}") from None

    def value_of(self, message: str, signal: str, choice: str) -> int:
        """The raw value the DBC's value table (``VAL_``) of ``message.signal`` gives the name ``choice``."""
        table = self.choices(message).get(signal, {})
        for value, name in table.items():
            if name == choice:
                return value
        raise DbcError(
            f"{DBC_NAME}: the value table of {message}.{signal} has no {choice!r}; "
            f"it has {sorted(table.values())}"
        )

    def named_value(self, message: str, signal: str, choice: str) -> float:
        """The physical value of the raw value the DBC names ``choice`` (``not_available``: 6.5535)."""
        sig = self.signal(message, signal)
        return float(self.value_of(message, signal, choice) * sig.scale + sig.offset)

    def frame_format(self, name: str) -> FrameFormat:
        """The frame format the DBC gives message ``name`` (for sending and for checking)."""
        return self.layout(name).format

    def cycle_time_s(self, name: str) -> float:
        """The cycle time the DBC sets for a message, in s."""
        return self.layout(name).cycle_time_s

    def units(self, name: str) -> dict[str, str]:
        """The DBC's unit of each signal of message ``name`` ("" where it has none)."""
        return {s.name: s.unit or "" for s in self.message(name).signals}

    def choices(self, name: str) -> dict[str, dict[int, str]]:
        """The DBC's named values (``VAL_``) of the signals of message ``name`` that have them."""
        return self.layout(name).choices

    def decode_unchecked(self, frame_id: int, data: bytes) -> Decoded | None:
        """Name and physical values of a frame with no E2E or range check (to show a rejected one).

        None where the identifier is not in the DBC or the length is not the DBC's. Does not
        touch the receive state: :meth:`receive` is the one that judges a frame.
        """
        layout = self._by_id.get(frame_id)
        if layout is None or len(data) != layout.length:
            return None
        return Decoded(layout.name, layout.unpack(bytes(data)), 0.0)

    def encode(self, name: str, *, counter: int | None = None, **signals: float) -> tuple[int, bytes]:
        """(frame id, protected payload) of message ``name`` with the given physical values.

        The alive counter steps by itself unless ``counter`` is given (fault injection).
        """
        return self.encode_values(name, signals, counter)

    def encode_values(
        self, name: str, signals: dict[str, float], counter: int | None = None
    ) -> tuple[int, bytes]:
        """:meth:`encode` of a dict of physical values (the nodes' path: the dict is not copied)."""
        step = counter is None
        if step:
            counter = self._counters[name]
        packed = self._packed.get(name)
        if packed is not None and type(counter) is int:
            # Keyed by names and values: equal values (1 and 1.0 and True) give equal bytes.
            memo = (counter % COUNTER_MODULO, *signals.items())
            try:
                frame = packed.get(memo)
            except TypeError:  # an unhashable value: the checks below name it
                frame = memo = None
            if frame is not None:
                if step:
                    self._counters[name] = counter + 1
                return frame
        else:
            memo = None
        layout = self._by_name.get(name) or self.layout(name)
        if signals.keys() != layout.payload_names:
            names = layout.payload_names
            missing, extra = sorted(names - signals.keys()), sorted(signals.keys() - names)
            raise CodecError(f"cannot encode {name}: missing signals {missing}, unknown signals {extra}")
        for key, low, high in layout.payload_ranges:
            value = signals[key]
            if not low <= value <= high and value not in layout.named_outside.get(key, ()):  # NaN fails too
                raise CodecError(
                    f"cannot encode {name}: {key} must be in [{low:g}, {high:g}] "
                    f"(the DBC's range), got {value!r}"
                )
        try:
            data = layout.pack_protected(signals, counter)
        except (cantools.database.EncodeError, KeyError, ValueError, TypeError, OverflowError) as exc:
            raise CodecError(f"cannot encode {name}: {' '.join(str(exc).split())}") from exc
        if step:
            self._counters[name] = counter + 1
        frame = layout.frame_id, data
        if memo is not None:
            if len(packed) >= SEEN_PAYLOADS:
                packed.clear()
            packed[memo] = frame
        return frame

    def receive(
        self,
        frame_id: int,
        data: bytes,
        *,
        timestamp: float,
        is_remote: bool = False,
        is_error: bool = False,
        is_extended_id: bool = False,
        is_fd: bool = False,
    ) -> Received:
        """Check and decode one received frame: the verdict, with the reason of a rejection (also counted).

        The flags are those of the received frame (python-can's ``Message``); a
        frame whose format is not the one the DBC gives its identifier is
        ``wrong_format`` and leaves the receiver's counter state alone.
        """
        return self.receive_frame(frame_id, data, timestamp, is_remote, is_error, is_extended_id, is_fd)

    def receive_frame(
        self,
        frame_id: int,
        data: bytes,
        timestamp: float,
        is_remote: bool,
        is_error: bool,
        is_extended_id: bool,
        is_fd: bool,
    ) -> Received:
        """:meth:`receive` with positional flags: the nodes' path, once per frame received.

        One function, no keywords, the checks inline (calls were most of a received frame's cost).
        """
        layout = self._by_id.get(frame_id)
        if is_error:
            name, reason = (None if layout is None else layout.name), "wrong_format"
        elif layout is None:
            name, reason = None, "unknown_id"
        else:
            name = layout.name
            if type(data) is not bytes:  # a bytearray of python-can's Message (a dict key must be bytes)
                data = bytes(data)
            fmt = layout.format
            if is_remote or is_extended_id != fmt.is_extended_id or is_fd != fmt.is_fd:
                reason = "wrong_format"
            elif len(data) != layout.length:
                reason = "wrong_length"
            else:
                seen = self._seen[frame_id]
                signals = seen.get(data)
                if signals is not None:  # these very bytes passed the CRC and range checks before
                    signals = dict(signals)
                    reason = None
                elif data[0] != frame_crc(frame_id, data):
                    reason = "bad_crc"
                else:
                    signals = layout.unpack(data)
                    for key, low, high in layout.ranges:
                        value = signals[key]
                        if not low <= value <= high and value not in layout.named_outside.get(key, ()):
                            reason = "out_of_range"
                            break
                    else:
                        reason = None
                        if len(seen) >= SEEN_PAYLOADS:
                            seen.clear()
                        seen[data] = dict(signals)
                if reason is None:
                    rx = self._receivers[frame_id]
                    last, counter = rx.last_counter, data[1] & COUNTER_MASK
                    if last is not None and not rx.sync_left and counter == (last + 1) % COUNTER_MODULO:
                        rx.last_counter = counter  # in sync, the next counter: what check() accepts
                    else:
                        reason = rx.check(data, crc_checked=True)
                    if reason is None:
                        self.accepted[name] += 1
                        return _received((name, signals, None, float(timestamp)))
        self.rejected[reason] += 1
        return _received((name, None, reason, float(timestamp)))

    def counts(self) -> dict[str, dict[str, int]]:
        """Accepted frames by message and rejected ones by reason (every reason listed)."""
        return {
            "accepted": dict(self.accepted),
            "rejected": {r: self.rejected.get(r, 0) for r in REJECTIONS},
        }
