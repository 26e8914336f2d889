"""The DBC is the one source of the wire's facts: the codec's layout and the nodes' values come from it.

The compiled layout (:class:`pulsectl.canbus.codec.MessageLayout`) is checked against
cantools' own ``encode_message``/``decode_message`` on every message, on random
values and payloads; a DBC with Motorola, signed and offset signals covers the
layout paths the shipped one does not use.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cantools
import numpy as np
import pytest
import simpy
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_model.plant import DRIVE_STATES, HopperPlant
from pulsectl.canbus import nodes
from pulsectl.canbus.codec import (
    REJECTIONS,
    CodecError,
    DbcError,
    MessageCodec,
    MessageLayout,
    dbc_text,
    load_database,
)
from pulsectl.canbus.e2e import E2EReceiver, frame_crc, protect
from pulsectl.control.contract import Alarm, StopReason
from pulsectl.control.controller import PHASES
from pulsectl.control.modes import MODES
from pulsectl.scenario.adapters import plant_config


def shipped():
    """The DBC loaded on its own here, not through the codec's cache."""
    return cantools.database.load_string(dbc_text(), database_format="dbc")


# A DBC the shipped one is not: Motorola (big-endian) signals across bytes, signed
# values, an offset, a non-decimal scale, Intel and Motorola in one message.
OTHER_DBC = """VERSION ""
BS_:
BU_: A B
BO_ 1536 Mixed: 8 A
 SG_ MX_CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ MX_AliveCounter : 8|4@1+ (1,0) [0|15] "" B
 SG_ MX_Flag : 12|1@1+ (1,0) [0|1] "" B
 SG_ MX_Motorola : 23|12@0+ (0.5,-100) [-100|1947.5] "" B
 SG_ MX_SignedBig : 27|10@0- (1,0) [-512|511] "" B
 SG_ MX_SignedLittle : 40|9@1- (0.25,3) [-61|66.75] "" B
 SG_ MX_Odd : 49|15@1+ (0.3,0) [0|9830.1] "" B
BO_ 1537 Plain: 3 A
 SG_ PL_CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ PL_AliveCounter : 8|4@1+ (1,0) [0|15] "" B
 SG_ PL_Value : 12|12@1- (1,0) [-2048|2047] "" B
"""


def other():
    return cantools.database.load_string(OTHER_DBC, database_format="dbc")


def all_messages():
    return [*shipped().messages, *other().messages]


def raw_range(sig):
    """The raw integers a signal's field can hold."""
    return (
        (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1)
        if sig.is_signed
        else (0, (1 << sig.length) - 1)
    )


def physical_values(msg, rng):
    """Random in-range physical values of the payload signals, on the signal's grid (raw * scale + offset)."""
    values = {}
    for sig in msg.signals[2:]:
        lo, hi = raw_range(sig)
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
        values[sig.name] = int(rng.integers(lo, hi + 1)) * sig.scale + sig.offset
    return values


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: m.name)
def test_the_layout_packs_as_cantools_encodes(msg):
    layout = MessageLayout(msg)
    assert layout.compiled
    rng = np.random.default_rng(msg.frame_id)
    for _ in range(300):
        values = physical_values(msg, rng)
        expected = msg.encode({msg.signals[0].name: 0, msg.signals[1].name: 0, **values}, strict=False)
        assert layout.pack(values) == expected, values


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_the_layout_unpacks_any_payload_as_cantools_decodes(data):
    msg = data.draw(st.sampled_from(all_messages()))
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    got = MessageLayout(msg).unpack(payload)
    expected = msg.decode(payload, decode_choices=False, scaling=True)
    assert got.keys() == expected.keys()
    np.testing.assert_allclose(
        [got[k] for k in expected], [float(v) for v in expected.values()], rtol=0, atol=0
    )


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_encode_then_receive_gives_back_what_cantools_decodes(data):
    """The whole codec on the shipped DBC: the payload it sends is cantools' but for CRC and counter."""
    name = data.draw(st.sampled_from([m.name for m in shipped().messages]))
    msg = shipped().get_message_by_name(name)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    values = physical_values(msg, rng)
    tx, rx = MessageCodec(), MessageCodec()
    frame_id, payload = tx.encode(name, **values)
    assert frame_id == msg.frame_id and payload[0] == frame_crc(frame_id, payload)
    decoded = msg.decode(payload, decode_choices=False)
    for key, value in values.items():
        assert decoded[key] == pytest.approx(value, rel=1e-12, abs=1e-12)
    verdict = rx.receive(frame_id, payload, timestamp=1.5)
    assert verdict.accepted and verdict.name == name and verdict.timestamp == 1.5
    assert verdict.signals == {k: float(v) for k, v in decoded.items()}


def test_a_message_without_the_e2e_signals_is_refused_at_load():
    db = cantools.database.load_string(
        OTHER_DBC.replace("PL_AliveCounter : 8|4", "PL_AliveCounter : 8|3"), database_format="dbc"
    )
    with pytest.raises(
        DbcError,
        match=r"Plain\.PL_AliveCounter must be unsigned little-endian at bit 8, 4 bits \(the E2E layout\), "
        r"got bit 8, 3 bits, little_endian",
    ):
        MessageLayout(db.get_message_by_name("Plain"))
    db = cantools.database.load_string(OTHER_DBC.replace("PL_CRC", "PL_Check"), database_format="dbc")
    with pytest.raises(DbcError, match=r"message Plain must have one signal \*_CRC, got \[\]"):
        MessageLayout(db.get_message_by_name("Plain"))


def test_every_value_table_name_the_code_uses_is_in_the_dbc():
    db = shipped()

    def table(message, signal):
        return {
            str(v): int(k)
            for k, v in db.get_message_by_name(message).get_signal_by_name(signal).choices.items()
        }

    assert set(DRIVE_STATES) <= set(table("DriveStatus", "DS_State"))
    assert set(MODES) <= set(table("ControllerStatus", "CS_Mode"))
    assert set(PHASES) <= set(table("ControllerStatus", "CS_Phase"))
    faults = table("DriveStatus", "DS_FaultCode")
    assert (
        nodes.FAULT_COMMAND_TIMEOUT,
        nodes.FAULT_COMMAND_CRC,
        nodes.FAULT_COMMAND_COUNTER,
        nodes.FAULT_COMMAND_INVALID,
    ) == (
        faults["command_timeout"],
        faults["command_crc"],
        faults["command_counter"],
        faults["command_invalid"],
    )
    # Every stop reason and alarm the loops name has a value the DBC names (the node maps them by name).
    assert {str(r) for r in StopReason} <= set(table("ControllerStatus", "CS_StopReason"))
    assert {str(a) for a in Alarm} <= set(table("ControllerStatus", "CS_Alarm"))
    # Every rejection that trips the drive maps to a fault code the DBC names.
    assert set(nodes._FAULT_OF_REJECTION) <= set(REJECTIONS)
    assert set(nodes._FAULT_OF_REJECTION.values()) <= set(faults.values())


def test_every_clamp_is_the_dbc_range(rig_a_160, virtual_pair):
    db = shipped()

    def sig(message, signal):
        return db.get_message_by_name(message).get_signal_by_name(signal)

    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(rig_a_160))
    node = nodes.PlantNode(env, plant, virtual_pair[0])
    assert node._frequency_max == sig("DriveStatus", "DS_ActualFrequency").maximum
    assert node._mass_max == sig("HopperSensors", "HS_LoadCellMass").maximum
    # Rounded to the DBC's resolution: 10 ** -digits is the scale.
    for digits, (message, signal) in [
        (node._frequency_digits, ("DriveStatus", "DS_ActualFrequency")),
        (node._mass_digits, ("HopperSensors", "HS_LoadCellMass")),
        (node._level_digits, ("HopperSensors", "HS_Level")),
    ]:
        assert 10.0**-digits == pytest.approx(sig(message, signal).scale, rel=1e-12)
    assert nodes.NO_SWITCH_S == sig("ControllerStatus", "CS_TimeToSwitch").maximum
    assert nodes.LEVEL_SWITCH_BITS == sig("HopperSensors", "HS_LevelSwitches").length


def with_switches(scenario, n):
    cfg = plant_config(scenario)
    levels = tuple(0.1 + 0.1 * i for i in range(n))
    return dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, level_switches=levels))


def test_more_level_switches_than_the_dbc_carries_is_an_error_at_start(rig_a_160, virtual_pair):
    env = simpy.Environment()
    bits = shipped().get_message_by_name("HopperSensors").get_signal_by_name("HS_LevelSwitches").length
    nodes.PlantNode(env, HopperPlant(env, with_switches(rig_a_160, bits)), virtual_pair[0])  # fits
    with pytest.raises(
        nodes.DbcLimitError,
        match=rf"\[sensors\] level_switches: HopperSensors carries at most {bits} level switches "
        rf"\(HS_LevelSwitches in the DBC\), got {bits + 1}: ",
    ):
        nodes.PlantNode(env, HopperPlant(env, with_switches(rig_a_160, bits + 1)), virtual_pair[1])


def test_every_switch_the_dbc_carries_reaches_the_controller(rig_a_160):
    """Each of the DBC's switch bits is sent and read back; none is dropped."""
    from pulsectl.canbus.simbus import simulated_bus_pair
    from pulsectl.control.controller import PulseController

    bits = nodes.LEVEL_SWITCH_BITS
    env = simpy.Environment()
    cfg = with_switches(rig_a_160, bits)
    plant = HopperPlant(env, cfg)
    with simulated_bus_pair() as (a, b):
        nodes.PlantNode(env, plant, a)
        ctrl = nodes.ControllerNode(env, PulseController(mode="continuous", frequency_hz=25.0), b)
        env.run(until=1.0)
        obs = ctrl.observation()
    assert obs is not None and len(obs.switches) == bits
    assert obs.switches == plant.observe().switches


def test_the_cli_refuses_more_switches_than_the_dbc_carries_in_one_line(tmp_path, capsys):
    from pulsectl.cli import main

    path = tmp_path / "five.toml"
    text = (Path(__file__).resolve().parents[2] / "scenarios" / "rig_a_gap160.toml").read_text()
    path.write_text(text + "\n[sensors]\nlevel_switches = [0.1, 0.2, 0.3, 0.4, 0.5]\n")
    argv = ["simulate", str(path), "--until", "1 s", "--json", "--no-progress"]
    assert main(argv) == 0  # in-process, any number of switches
    capsys.readouterr()
    assert main([*argv, "--bus", "virtual"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert (
        str(path) in err and "[sensors] level_switches" in err and "got 5: [0.1, 0.2, 0.3, 0.4, 0.5]" in err
    )


def test_a_payload_received_again_is_judged_as_the_first_time():
    """Remembered payloads (the receive path's memo) still get the counter check, and a
    receiver that changes the values it got does not change what the next frame decodes to.

    Oracles: cantools' own decoding and an E2E receiver of its own (no memo)."""
    tx, rx = MessageCodec(), MessageCodec()
    msg = load_database().get_message_by_name("DriveCommand")
    e2e = E2EReceiver(msg.frame_id)
    values = {"DC_RunRequest": 1, "DC_FaultReset": 0, "DC_TargetFrequency": 25.0}
    counters = [None, 1, 1, 2, 0, 1, 2, *range(3, 16), 0, 1]
    reasons = []
    for counter in counters:
        frame_id, data = tx.encode("DriveCommand", counter=counter, **values)
        got = rx.receive(frame_id, data, timestamp=0.0)
        want = e2e.check(data)
        reasons.append(got.reason)
        assert got.reason == want
        if want is None:
            decoded = msg.decode(data, decode_choices=False, scaling=True)
            assert got.signals == {k: float(v) for k, v in decoded.items()}
            got.signals["DC_TargetFrequency"] = -1.0
    assert reasons.count("counter_repeated") == 1 and reasons.count("counter_jump") == 1


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_a_payload_encoded_again_is_the_one_cantools_and_e2e_give(data):
    """The send path's memo (values and counter -> bytes) gives, on every encode, what cantools'
    encoding protected by e2e.protect gives, whatever was encoded before: repeated values at
    other counters, keys in another order, 1.0 for 1 and True for 1; and a value out of range
    is refused however often its in-range neighbours went out.

    Oracle: cantools' ``Message.encode`` and :func:`pulsectl.canbus.e2e.protect`, no memo."""
    name = data.draw(st.sampled_from([m.name for m in shipped().messages]))
    msg = shipped().get_message_by_name(name)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    pool = [physical_values(msg, rng) for _ in range(3)]
    tx = MessageCodec()
    expected_counter = 0
    for _ in range(60):
        values = dict(pool[data.draw(st.integers(0, len(pool) - 1))])
        if data.draw(st.booleans()):
            values = dict(reversed(values.items()))
        if data.draw(st.booleans()):  # equal numbers of another type
            values = {k: float(v) if isinstance(v, int) else v for k, v in values.items()}
        given_counter = data.draw(st.one_of(st.none(), st.integers(0, 40)))
        frame_id, payload = tx.encode(name, counter=given_counter, **values)
        counter = expected_counter if given_counter is None else given_counter
        if given_counter is None:
            expected_counter += 1
        crc, alive = msg.signals[0].name, msg.signals[1].name
        want = protect(msg.frame_id, msg.encode({crc: 0, alive: 0, **values}, strict=False), counter)
        assert (frame_id, payload) == (msg.frame_id, want), (values, counter)
    # The counter steps on hits as on misses: the next stepping frame carries expected_counter.
    _, payload = tx.encode(name, **pool[0])
    assert payload[1] & 0x0F == expected_counter % 16
    sig = msg.signals[-1]
    too_high = {**pool[0], sig.name: sig.maximum + abs(sig.scale) * 10}
    for _ in range(3):
        with pytest.raises(CodecError, match=rf"{sig.name} must be in"):
            tx.encode(name, **too_high)


@settings(max_examples=80, deadline=None)
@given(
    counters=st.lists(st.integers(0, 15), min_size=1, max_size=60),
    repeat=st.lists(st.booleans(), min_size=60, max_size=60),
)
def test_every_counter_sequence_is_judged_as_the_e2e_receiver_judges_it(counters, repeat):
    """The receive path's shortcut for the in-step counter gives E2EReceiver's verdict, its
    state (last counter, frames lost, resync) included, on any sequence of counters: in step,
    repeated, lost frames, jumps and resyncs, with payloads seen before and new ones.

    Oracle: an E2EReceiver of its own, fed the same payloads."""
    tx, rx = MessageCodec(), MessageCodec()
    msg = load_database().get_message_by_name("DriveCommand")
    e2e = E2EReceiver(msg.frame_id)
    for i, counter in enumerate(counters):
        frequency = 25.0 if repeat[i] else 10.0 + 0.01 * i
        values = {"DC_RunRequest": 1, "DC_FaultReset": 0, "DC_TargetFrequency": frequency}
        frame_id, data = tx.encode("DriveCommand", counter=counter, **values)
        got = rx.receive(frame_id, data, timestamp=float(i))
        assert got.reason == e2e.check(data), (i, counters[: i + 1])
        state = rx._receivers[frame_id]
        assert (state.last_counter, state.lost, state.sync_left) == (
            e2e.last_counter,
            e2e.lost,
            e2e.sync_left,
        )
