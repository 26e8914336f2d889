"""The wire contract (DBC) and the E2E protection of every cyclic frame."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pulsectl.canbus.codec import REJECTIONS, CodecError, MessageCodec, dbc_text
from pulsectl.canbus.e2e import SYNC_FRAMES, E2EReceiver, crc8_sae_j1850, frame_crc, protect

MESSAGES = ("DriveCommand", "DriveStatus", "HopperSensors", "HopperWeight", "ControllerStatus")


def db():
    return cantools.database.load_string(dbc_text(), database_format="dbc")


def test_crc8_sae_j1850_check_value():
    """SAE J1850 CRC-8: the check value over "123456789" is 0x4B; the empty message gives 0x00."""
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"") == 0x00


@settings(max_examples=500, deadline=None)
@given(data=st.binary(max_size=64))
def test_crc8_agrees_with_crccheck(data):
    """The table-driven CRC against crccheck's implementation of the same standard."""
    from crccheck.crc import Crc8SaeJ1850

    assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data)


def test_dbc_lays_crc_and_counter_alike_in_every_message():
    d = db()
    assert sorted(m.name for m in d.messages) == sorted(MESSAGES)
    names = [s.name for m in d.messages for s in m.signals]
    assert len(names) == len(set(names)), "signal names must be globally unique"
    for m in d.messages:
        crc, counter = m.signals[0], m.signals[1]
        assert (crc.name.endswith("_CRC"), crc.start, crc.length) == (True, 0, 8)
        assert (counter.name.endswith("_AliveCounter"), counter.start, counter.length) == (True, 8, 4)
        assert m.cycle_time in (20, 100), f"{m.name} has its own cycle time"
        assert not m.is_extended_frame


def test_every_signal_has_a_range_and_physical_ones_a_unit():
    units = {
        "DC_TargetFrequency": "Hz",
        "DS_ActualFrequency": "Hz",
        "HS_LoadCellMass": "kg",
        "HW_Mass": "kg",
        "CS_TimeToSwitch": "s",
    }
    for m in db().messages:
        for s in m.signals:
            assert s.minimum is not None and s.maximum is not None
            assert (s.unit or None) == units.get(s.name)


@pytest.mark.parametrize("name", MESSAGES)
def test_round_trip_and_counter_steps(name):
    tx, rx = MessageCodec(), MessageCodec()
    msg = tx.message(name)
    values = {s.name: (s.maximum if s.scale == 1 else s.maximum / 2) for s in msg.signals[2:]}
    for k in range(20):
        frame_id, data = tx.encode(name, **values)
        assert data[1] & 0x0F == k % 16
        decoded = rx.receive(frame_id, data, timestamp=float(k))
        assert decoded.accepted and decoded.reason is None and decoded.name == name
        for key, value in values.items():
            assert decoded.signals[key] == pytest.approx(value, abs=msg.get_signal_by_name(key).scale)
    assert rx.counts()["accepted"] == {name: 20}
    assert sum(rx.counts()["rejected"].values()) == 0


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=4, max_size=4), counter=st.integers(0, 15), bit=st.integers(0, 31))
def test_every_single_bit_flip_is_caught_by_the_crc(payload, counter, bit):
    """A CRC-8 detects every single-bit error (Hamming distance >= 2)."""
    frame = protect(0x101, payload, counter)
    flipped = bytearray(frame)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert frame[0] == frame_crc(0x101, frame)
    assert flipped[0] != frame_crc(0x101, bytes(flipped))


def test_receiver_counter_rules():
    rx = E2EReceiver(0x101)
    frames = [protect(0x101, bytes(4), c) for c in (0, 1, 1, 3, 9, 10, 11, 12)]
    assert [rx.check(f) for f in frames] == [
        None,
        None,
        "counter_repeated",
        None,
        "counter_jump",
        *["counter_resync"] * SYNC_FRAMES,
        None,
    ]
    assert SYNC_FRAMES >= 2  # the replay: the jumping frame and the next one are both refused
    assert rx.lost == 1  # the step from 1 to 3 lost one frame


def test_a_repeat_or_a_second_jump_during_resync_starts_it_anew():
    rx = E2EReceiver(0x101)
    counters = (0, 8, 9, 9, 10, 11, 12, 3, 4, 5, 6)
    got = [rx.check(protect(0x101, bytes(4), c)) for c in counters]
    assert got == [
        None,
        "counter_jump",
        "counter_resync",
        "counter_repeated",  # resync begins again: two in-step frames needed after it
        "counter_resync",
        "counter_resync",
        None,
        "counter_jump",
        "counter_resync",
        "counter_resync",
        None,
    ]


def test_frame_format_expectations_come_from_the_dbc():
    d = db()
    codec = MessageCodec()
    for m in d.messages:
        fmt = codec.frame_format(m.name)
        assert (fmt.is_extended_id, fmt.is_fd, fmt.length) == (m.is_extended_frame, m.is_fd, m.length)


def _valid_frame(tx, name):
    msg = tx.message(name)
    values = {s.name: s.minimum for s in msg.signals[2:]}
    return tx.encode(name, **values)


@pytest.mark.parametrize("name", MESSAGES)
def test_every_other_frame_format_is_rejected_as_wrong_format(name):
    """Every combination of extended/FD/remote/error flags with a valid payload and CRC:
    only the DBC's own format is accepted, the rest is ``wrong_format``, and counts add up."""
    import itertools

    tx, rx = MessageCodec(), MessageCodec()
    fmt = rx.frame_format(name)
    combos = list(itertools.product((False, True), repeat=4))
    for ext, fd, remote, err in combos:
        frame_id, data = _valid_frame(tx, name)
        got = rx.receive(
            frame_id, data, timestamp=0.0, is_extended_id=ext, is_fd=fd, is_remote=remote, is_error=err
        )
        plain = (ext, fd, remote, err) == (fmt.is_extended_id, fmt.is_fd, False, False)
        assert got.accepted == plain, (ext, fd, remote, err)
        assert got.reason == (None if plain else "wrong_format")
        assert (got.signals is not None) == plain and got.name == name
    counts = rx.counts()
    assert counts["accepted"] == {name: 1}
    assert counts["rejected"]["wrong_format"] == len(combos) - 1
    assert sum(counts["accepted"].values()) + sum(counts["rejected"].values()) == len(combos)


def test_a_wrong_format_frame_leaves_the_counter_state_alone():
    """A foreign 29-bit frame between two in-step frames is neither a jump nor a resync."""
    tx, rx = MessageCodec(), MessageCodec()
    frames = [_valid_frame(tx, "DriveCommand") for _ in range(3)]
    assert rx.receive(*frames[0], timestamp=0.0).accepted
    assert not rx.receive(*frames[2], timestamp=0.0, is_extended_id=True).accepted
    assert rx.receive(*frames[1], timestamp=0.0).accepted
    assert rx.receive(*frames[2], timestamp=0.0).accepted


def test_out_of_range_values_refuse_to_encode_with_a_sentence():
    with pytest.raises(CodecError, match="DriveCommand"):
        MessageCodec().encode("DriveCommand", DC_RunRequest=1, DC_FaultReset=0, DC_TargetFrequency=250.0)
    with pytest.raises(CodecError, match="no message 'Bogus'"):
        MessageCodec().encode("Bogus")


def test_rejections_are_named_and_counted():
    tx, rx = MessageCodec(), MessageCodec()
    fid, data = tx.encode("DriveCommand", DC_RunRequest=1, DC_FaultReset=0, DC_TargetFrequency=25.0)
    bad_crc = bytes((data[0] ^ 1,)) + data[1:]
    out_of_range = protect(fid, bytes((0, 0, 0xFF, 0xFF)), 5)  # 655.35 Hz > 100 Hz
    cases = [
        ((fid, data), {"is_remote": True}, "wrong_format"),
        ((0x7FF, data), {}, "unknown_id"),
        ((fid, data[:3]), {}, "wrong_length"),
        ((fid, bad_crc), {}, "bad_crc"),
        ((fid, out_of_range), {}, "out_of_range"),
    ]
    for (frame_id, payload), flags, reason in cases:
        got = rx.receive(frame_id, payload, timestamp=0.0, **flags)
        assert not got.accepted and got.signals is None
        assert got.reason == reason
    assert set(rx.counts()["rejected"]) == set(REJECTIONS)
    assert all(rx.counts()["rejected"][r] == 1 for _, _, r in cases)


def test_decode_judges_the_frame_format_as_a_receiver_does():
    """``pulsectl decode`` gives a 29-bit or CAN FD copy of a valid frame the verdict wrong_format."""
    import can

    from pulsectl.commands.decode import decode_frames

    tx = MessageCodec()
    fid, data = tx.encode("DriveCommand", DC_RunRequest=1, DC_FaultReset=0, DC_TargetFrequency=25.0)
    frames = [
        can.Message(arbitration_id=fid, data=data, is_extended_id=False),
        can.Message(arbitration_id=fid, data=data, is_extended_id=True),
        can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=True),
    ]
    assert [r["e2e"] for r in decode_frames(frames)] == ["ok", "wrong_format", "wrong_format"]
