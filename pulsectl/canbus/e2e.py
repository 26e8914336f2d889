"""End-to-end protection of cyclic frames in the style of AUTOSAR E2E profile 1.

Every message of the DBC carries, in byte 0, a CRC-8 SAE J1850 over its data ID
(the CAN identifier, low byte then high byte) and the payload bytes 1..n-1, and
in the low nibble of byte 1 a 4-bit alive counter that steps by 1 per frame.
The receiver checks the CRC, the counter step and (its caller) the freshness.

This module is pure: no bus, no cantools.
"""

from __future__ import annotations

from collections import Counter

#: Largest counter step still accepted (a step of 2 means one frame was lost).
MAX_DELTA_COUNTER = 2
COUNTER_MODULO = 16
#: The alive counter's bits in byte 1.
COUNTER_MASK = COUNTER_MODULO - 1
#: In-step frames a receiver rejects after a counter jump before it accepts again.
#: The jumping frame only gives the new reference; a run of frames that step on
#: from it must follow, so that one or two frames recorded earlier and replayed
#: (the first jumps, the receiver takes its counter) are never accepted.
SYNC_FRAMES = 2


def _table(poly: int) -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_J1850 = _table(0x1D)


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF.

    Table-driven: it runs once per frame sent and received, and crccheck's
    pure-Python loop (the tests' oracle) took a third of the codec's time.

    Examples
    --------
    >>> hex(crc8_sae_j1850(b"123456789"))  # the check value of the standard
    '0x4b'
    """
    crc = 0xFF
    table = _J1850
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(data_id: int, payload: bytes) -> int:
    """The E2E CRC of a frame: over the data ID (2 bytes, little endian) and payload[1:]."""
    table = _J1850
    crc = table[table[0xFF ^ (data_id & 0xFF)] ^ ((data_id >> 8) & 0xFF)]  # the data ID's two bytes
    for i in range(1, len(payload)):
        crc = table[crc ^ payload[i]]
    return crc ^ 0xFF


def protect(data_id: int, payload: bytes, counter: int) -> bytes:
    """Write the alive counter into byte 1's low nibble and the CRC into byte 0."""
    frame = bytearray(payload)
    frame[1] = (frame[1] & 0xF0) | (counter % COUNTER_MODULO)
    frame[0] = frame_crc(data_id, bytes(frame))
    return bytes(frame)


def counter_of(payload: bytes) -> int:
    return payload[1] & COUNTER_MASK


class E2EReceiver:
    """The receiver's state of one data ID: the last accepted counter and the counts of outcomes.

    :meth:`check` returns None for a frame to accept or the reason to reject it:
    ``bad_crc``, ``counter_repeated`` (the same counter again: a frozen sender),
    ``counter_jump`` (more than :data:`MAX_DELTA_COUNTER` frames lost, or a
    frame from elsewhere) or ``counter_resync``: after a jump the receiver takes
    the jumping frame's counter as its new reference and rejects the next
    :data:`SYNC_FRAMES` frames that step on from it; the one after those is
    accepted. A repeat or another jump meanwhile starts the resync anew.

    Examples
    --------
    >>> rx = E2EReceiver(0x101)
    >>> [rx.check(protect(0x101, bytes(4), c)) for c in (0, 1, 9, 10, 11, 12)]
    [None, None, 'counter_jump', 'counter_resync', 'counter_resync', None]
    """

    def __init__(self, data_id: int) -> None:
        self.data_id = data_id
        self.last_counter: int | None = None
        self.counts: Counter[str] = Counter()
        self.lost = 0
        #: In-step frames still to reject before the receiver is in sync again.
        self.sync_left = 0

    def check(self, payload: bytes, *, crc_checked: bool = False) -> str | None:
        """None to accept the frame, else why not; ``crc_checked``: the caller verified the CRC."""
        if not crc_checked and payload[0] != frame_crc(self.data_id, payload):
            return "bad_crc"
        counter = counter_of(payload)
        last, self.last_counter = self.last_counter, counter
        if last is None:
            return None
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            if self.sync_left:
                self.sync_left = SYNC_FRAMES
            return "counter_repeated"
        if delta > MAX_DELTA_COUNTER:
            self.sync_left = SYNC_FRAMES
            return "counter_jump"
        if self.sync_left:
            self.sync_left -= 1
            return "counter_resync"
        self.lost += delta - 1
        return None
