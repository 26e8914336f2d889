"""The CiA 402 power state machine against the profile's transition list (CiA 402 / IEC 61800-7-201).

The table below is written from the standard: for each numbered transition, the state it starts in,
the controlword (commands as the profile's bit patterns over bits 7, 3, 2, 1, 0), the inputs, and
the state it ends in. States are read back from the statusword through the masks of canopen's own
CiA 402 master (``canopen.profiles.p402.State402.SW_MASK``), not through the implementation's enum.
"""

from __future__ import annotations

import pytest
from canopen.profiles.p402 import State402

from pulsectl.canbus.canopen.state_machine import PowerStateMachine

# Controlwords of the profile (bit 7 fault reset, 3 enable operation, 2 quick stop (0 = active),
# 1 enable voltage, 0 switch on); x bits set both ways to show that they do not matter.
SHUTDOWN = (0b0000_0110, 0b0111_0110)
SWITCH_ON = (0b0000_0111, 0b0111_0111)
ENABLE_OPERATION = (0b0000_1111, 0b0111_1111)
DISABLE_OPERATION = SWITCH_ON
DISABLE_VOLTAGE = (0b0000_0000, 0b0111_0101, 0b0000_1100)
QUICK_STOP = (0b0000_0010, 0b0111_1011)
FAULT_RESET_EDGE = 0b1000_0000

# How to reach each state from power-on: (controlword, fault, stopped) steps.
ROUTES = {
    "NOT READY TO SWITCH ON": [],
    "SWITCH ON DISABLED": [(0, False, True)],
    "READY TO SWITCH ON": [(0, False, True), (0x06, False, True)],
    "SWITCHED ON": [(0, False, True), (0x06, False, True), (0x07, False, True)],
    "OPERATION ENABLED": [(0, False, True), (0x06, False, True), (0x07, False, True), (0x0F, False, False)],
    "FAULT REACTION ACTIVE": [(0, False, True), (0x06, False, True), (0x0F, False, False), (0x0F, True, 0)],
    "FAULT": [(0, False, True), (0x0F, True, False), (0x0F, True, True)],
}
ROUTES["QUICK STOP ACTIVE"] = [*ROUTES["OPERATION ENABLED"], (0x02, False, False)]

# (transition, from, controlwords, fault, stopped, quick stop option, to)
TABLE = [
    (1, "NOT READY TO SWITCH ON", (0x00, 0x06), False, True, 1, "SWITCH ON DISABLED"),
    (2, "SWITCH ON DISABLED", SHUTDOWN, False, True, 1, "READY TO SWITCH ON"),
    (3, "READY TO SWITCH ON", SWITCH_ON, False, True, 1, "SWITCHED ON"),
    ("3+4", "READY TO SWITCH ON", ENABLE_OPERATION, False, True, 1, "OPERATION ENABLED"),
    (4, "SWITCHED ON", ENABLE_OPERATION, False, True, 1, "OPERATION ENABLED"),
    (5, "OPERATION ENABLED", DISABLE_OPERATION, False, False, 1, "SWITCHED ON"),
    (6, "SWITCHED ON", SHUTDOWN, False, True, 1, "READY TO SWITCH ON"),
    (7, "READY TO SWITCH ON", QUICK_STOP + DISABLE_VOLTAGE, False, True, 1, "SWITCH ON DISABLED"),
    (8, "OPERATION ENABLED", SHUTDOWN, False, False, 1, "READY TO SWITCH ON"),
    (9, "OPERATION ENABLED", DISABLE_VOLTAGE, False, False, 1, "SWITCH ON DISABLED"),
    (10, "SWITCHED ON", DISABLE_VOLTAGE + QUICK_STOP, False, True, 1, "SWITCH ON DISABLED"),
    (11, "OPERATION ENABLED", QUICK_STOP, False, False, 1, "QUICK STOP ACTIVE"),
    ("12 voltage", "QUICK STOP ACTIVE", DISABLE_VOLTAGE, False, False, 1, "SWITCH ON DISABLED"),
    ("12 stopped", "QUICK STOP ACTIVE", QUICK_STOP, False, True, 2, "SWITCH ON DISABLED"),
    ("12 option 0", "QUICK STOP ACTIVE", QUICK_STOP, False, False, 0, "SWITCH ON DISABLED"),
    ("quick stop ramping", "QUICK STOP ACTIVE", QUICK_STOP + ENABLE_OPERATION, False, False, 1,
     "QUICK STOP ACTIVE"),
    ("quick stop held", "QUICK STOP ACTIVE", QUICK_STOP, False, True, 6, "QUICK STOP ACTIVE"),
    (16, "QUICK STOP ACTIVE", ENABLE_OPERATION, False, True, 5, "OPERATION ENABLED"),
    *[
        (13, state, (0x0F, 0x06, 0x00), True, False, 1, "FAULT REACTION ACTIVE")
        for state in ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED",
                      "QUICK STOP ACTIVE")
    ],
    ("13 reacting", "FAULT REACTION ACTIVE", (0x0F, 0x80), True, False, 1, "FAULT REACTION ACTIVE"),
    (14, "FAULT REACTION ACTIVE", (0x0F, 0x00), True, True, 1, "FAULT"),
    (15, "FAULT", (FAULT_RESET_EDGE, 0x86, 0x8F), False, True, 1, "SWITCH ON DISABLED"),
    ("15 fault left", "FAULT", (FAULT_RESET_EDGE,), True, True, 1, "FAULT"),
    ("fault holds", "FAULT", (0x06, 0x07, 0x0F, 0x00), False, True, 1, "FAULT"),
    # No command at all (bit 7 set outside the fault state is none): every state holds.
    *[
        ("no command", state, (0x80, 0x8F), False, state != "OPERATION ENABLED", 1, state)
        for state in ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED")
    ],
]


def state_of(statusword: int) -> str:
    found = [name for name, (mask, value) in State402.SW_MASK.items() if statusword & mask == value]
    assert len(found) == 1, (hex(statusword), found)
    return found[0]


def reach(state: str, option: int) -> PowerStateMachine:
    machine = PowerStateMachine(quick_stop_option=option)
    statusword = machine.statusword
    for controlword, fault, stopped in ROUTES[state]:
        statusword = machine.step(controlword, fault=fault, stopped=stopped)
    assert state_of(statusword) == state
    return machine


@pytest.mark.parametrize(
    ("transition", "start", "controlwords", "fault", "stopped", "option", "end"),
    [pytest.param(*row, id=f"{row[0]}:{row[1]}") for row in TABLE],
)
def test_transition_of_the_profile(transition, start, controlwords, fault, stopped, option, end):
    for controlword in controlwords:
        machine = reach(start, option)
        if start == "FAULT":
            machine.step(0x00, fault=fault, stopped=stopped)  # bit 7 low first, so that the next is an edge
        statusword = machine.step(controlword, fault=fault, stopped=stopped)
        assert state_of(statusword) == end, f"transition {transition}, controlword {controlword:#06x}"


def test_every_numbered_transition_is_in_the_table():
    numbered = {int(str(row[0]).split()[0].split("+")[0]) for row in TABLE if str(row[0])[0].isdigit()}
    assert numbered == set(range(1, 17))


def test_fault_reset_acts_on_the_rising_edge_of_bit_7_only():
    machine = reach("FAULT", 1)
    machine.step(0x80, fault=True)  # edge while the fault is still there: no reset
    assert state_of(machine.step(0x80)) == "FAULT"  # bit 7 held high: no new edge
    assert state_of(machine.step(0x00)) == "FAULT"
    assert state_of(machine.step(0x80)) == "SWITCH ON DISABLED"


def test_statusword_bits_follow_the_profile():
    machine = reach("OPERATION ENABLED", 1)
    sw = machine.statusword
    assert sw & 0b0010_0000, "bit 5 quick stop is set while quick stop is not active"
    assert machine.drive_enabled
    sw = machine.step(0x02, stopped=False)
    assert not sw & 0b0010_0000 and not machine.drive_enabled


def test_a_bad_quick_stop_option_is_refused():
    with pytest.raises(ValueError, match="quick stop option code must be 0-8, got 9"):
        PowerStateMachine(quick_stop_option=9)


@pytest.mark.parametrize(
    ("start", "end"),
    [pair for pair in State402.TRANSITIONTABLE if pair[0] != "START"],
    ids=lambda s: s.lower().replace(" ", "_"),
)
def test_every_transition_of_canopens_own_master_table(start, end):
    """The controlword python-canopen's CiA 402 master sends for each (from, to) gets there here.

    An oracle apart from the table above: ``State402.TRANSITIONTABLE``, with the states read back
    through ``State402.SW_MASK``. Quick stop active is held (option 5, motor turning) so that only the
    controlword moves it; the fault reaction ends once the motor stands still (transition 14).
    """
    option = 5 if start == "QUICK STOP ACTIVE" else 1
    machine = reach(start, option)
    fault = start == "FAULT REACTION ACTIVE"
    if start == "FAULT":
        machine.step(0x00)  # bit 7 low first, so that the table's 0x80 is a rising edge
    stopped = start not in ("OPERATION ENABLED", "QUICK STOP ACTIVE")
    statusword = machine.step(State402.TRANSITIONTABLE[(start, end)], fault=fault, stopped=stopped)
    assert state_of(statusword) == end
