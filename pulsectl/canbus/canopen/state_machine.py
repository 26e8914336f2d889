"""The CiA 402 power state machine ("drive state machine"), as a pure step function.

No bus and no clock: :meth:`PowerStateMachine.step` takes the controlword and two inputs the
drive knows (a fault is present; the motor stands still) and returns the statusword. The states,
the commands of the controlword and the transitions 0-16 are those of CiA 402 (IEC 61800-7-201).

Transitions (the numbers of the profile), with what triggers them here:

==  ======================  ======================  ==============================================
 #  from                    to                      trigger
==  ======================  ======================  ==============================================
 1  not ready to switch on  switch on disabled      automatic (the first step: self-test done)
 2  switch on disabled      ready to switch on      Shutdown (0x06)
 3  ready to switch on      switched on             Switch on (0x07); with 0x0F also 4 (3+4)
 4  switched on             operation enabled       Enable operation (0x0F)
 5  operation enabled       switched on             Disable operation (0x07)
 6  switched on             ready to switch on      Shutdown
 7  ready to switch on      switch on disabled      Quick stop (0x02) or Disable voltage (0x00)
 8  operation enabled       ready to switch on      Shutdown
 9  operation enabled       switch on disabled      Disable voltage
10  switched on             switch on disabled      Disable voltage or Quick stop
11  operation enabled       quick stop active       Quick stop
12  quick stop active       switch on disabled      Disable voltage; or stopped, option code 1-4
13  any but the fault ones  fault reaction active   a fault occurs
14  fault reaction active   fault                   the fault reaction is complete (stopped)
15  fault                   switch on disabled      rising edge of controlword bit 7, no fault left
16  quick stop active       operation enabled       Enable operation, option code 5-8
==  ======================  ======================  ==============================================

Quick stop option code 0x605A: 0 disables the drive function at once (12 without waiting);
1-4 stop, then transition 12; 5-8 stop and stay in quick stop active. The drive here has one
way to stop (its deceleration ramp 0x6049), so the codes differ only in the state they end in.
"""

from __future__ import annotations

import enum
import functools

#: Statusword bits (CiA 402).
READY_TO_SWITCH_ON = 1 << 0
SWITCHED_ON = 1 << 1
OPERATION_ENABLED = 1 << 2
FAULT = 1 << 3
VOLTAGE_ENABLED = 1 << 4
QUICK_STOP = 1 << 5  # set while quick stop is NOT active
SWITCH_ON_DISABLED = 1 << 6
REMOTE = 1 << 9
TARGET_REACHED = 1 << 10
INTERNAL_LIMIT = 1 << 11

#: Controlword bits.
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # 0 commands a quick stop
CW_ENABLE_OPERATION = 1 << 3
CW_FAULT_RESET = 1 << 7


class State(enum.Enum):
    """A state of the power state machine and the bits 0-6 of the statusword it shows."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0031
    SWITCHED_ON = 0x0033
    OPERATION_ENABLED = 0x0037
    QUICK_STOP_ACTIVE = 0x0017
    FAULT_REACTION_ACTIVE = 0x001F
    FAULT = 0x0008

    @property
    def statusword(self) -> int:
        return self.value


#: Bits 0-6 of the statusword of each state (an enum's value is a slow attribute to read on every tick).
_STATUSWORD = {state: state.value for state in State}

#: The commands of the controlword: (mask, value) over bits 7, 3, 2, 1, 0 (CiA 402).
COMMANDS = {
    "shutdown": (0x0087, 0x0006),
    "switch_on": (0x008F, 0x0007),  # also "disable operation"
    "enable_operation": (0x008F, 0x000F),  # also "switch on + enable operation"
    "disable_voltage": (0x0082, 0x0000),
    "quick_stop": (0x0086, 0x0002),
}


@functools.cache  # a pure function of a 16-bit word, taken at every drive tick
def command_of(controlword: int) -> str | None:
    """The command a controlword gives (bit 7 set gives none but the fault reset edge)."""
    for name, (mask, value) in COMMANDS.items():
        if controlword & mask == value:
            return name
    return None


class PowerStateMachine:
    """The CiA 402 power state machine of one drive.

    Parameters
    ----------
    quick_stop_option : int
        0x605A: 0-8 (see the module's notes; negative codes are manufacturer-specific and unused).
    """

    def __init__(self, quick_stop_option: int = 1) -> None:
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.quick_stop_option = quick_stop_option
        self._last_controlword = 0

    @property
    def quick_stop_option(self) -> int:
        return self._quick_stop_option

    @quick_stop_option.setter
    def quick_stop_option(self, code: int) -> None:
        if not 0 <= code <= 8:
            raise ValueError(f"quick stop option code must be 0-8, got {code!r}")
        self._quick_stop_option = code

    @property
    def statusword(self) -> int:
        return _STATUSWORD[self.state]

    @property
    def drive_enabled(self) -> bool:
        """The drive follows its target velocity (in every other state it stops, or stays stopped)."""
        return self.state is State.OPERATION_ENABLED

    def step(self, controlword: int, *, fault: bool = False, stopped: bool = True) -> int:
        """Take one controlword; ``fault``: a fault is present; ``stopped``: the motor stands still.

        Returns the statusword (bits 0-6 of the new state).
        """
        rising_reset = bool(controlword & CW_FAULT_RESET) and not self._last_controlword & CW_FAULT_RESET
        self._last_controlword = controlword
        self.state = self._next(self.state, command_of(controlword), rising_reset, fault, stopped)
        return self.statusword

    def _next(self, s: State, cmd: str | None, reset: bool, fault: bool, stopped: bool) -> State:
        if s is State.NOT_READY_TO_SWITCH_ON:
            return State.FAULT_REACTION_ACTIVE if fault else State.SWITCH_ON_DISABLED  # 1 (13)
        if s is State.FAULT_REACTION_ACTIVE:
            return State.FAULT if stopped else s  # 14
        if s is State.FAULT:
            return State.SWITCH_ON_DISABLED if reset and not fault else s  # 15
        if fault:
            return State.FAULT_REACTION_ACTIVE  # 13
        if s is State.SWITCH_ON_DISABLED:
            return State.READY_TO_SWITCH_ON if cmd == "shutdown" else s  # 2
        if s is State.READY_TO_SWITCH_ON:
            if cmd == "switch_on":
                return State.SWITCHED_ON  # 3
            if cmd == "enable_operation":
                return State.OPERATION_ENABLED  # 3 + 4
            return State.SWITCH_ON_DISABLED if cmd in ("quick_stop", "disable_voltage") else s  # 7
        if s is State.SWITCHED_ON:
            if cmd == "enable_operation":
                return State.OPERATION_ENABLED  # 4
            if cmd == "shutdown":
                return State.READY_TO_SWITCH_ON  # 6
            return State.SWITCH_ON_DISABLED if cmd in ("quick_stop", "disable_voltage") else s  # 10
        if s is State.OPERATION_ENABLED:
            return {
                "switch_on": State.SWITCHED_ON,  # 5
                "shutdown": State.READY_TO_SWITCH_ON,  # 8
                "disable_voltage": State.SWITCH_ON_DISABLED,  # 9
                "quick_stop": State.QUICK_STOP_ACTIVE,  # 11
            }.get(cmd or "", s)
        # Quick stop active.
        option = self.quick_stop_option
        if cmd == "disable_voltage" or option == 0 or (option <= 4 and stopped):
            return State.SWITCH_ON_DISABLED  # 12
        if cmd == "enable_operation" and option >= 5:
            return State.OPERATION_ENABLED  # 16
        return s
