"""The CiA 402 drive state machine as data (IEC 61800-7-201 / CiA 402 part 2, "device control").

A controlword is read as one of the standard's commands by its bit mask (bit 7 clear: a command; a
0 -> 1 edge of bit 7 resets a fault), and each ``(state, command)`` pair the standard allows moves the drive
to a new state, with the standard's transition number (python-canopen writes the master's side the same
way: ``canopen.profiles.p402.State402.SW_MASK`` and ``TRANSITIONTABLE``). A pair not in
:data:`TRANSITIONS` leaves the state as it is. The fault reaction (13, 14) is the drive's own, not a
controlword's.
"""

from __future__ import annotations

from typing import Literal

from pkpmp.bus.layout import Statusword

__all__ = ["COMMANDS", "TRANSITIONS", "Command", "command_of", "transition"]

Command = Literal["disable_voltage", "quick_stop", "shutdown", "switch_on", "enable_operation"]

#: controlword commands (the standard's table of device control commands): ``(command, mask, value)``, a
#: controlword being the command whose masked bits equal the value; checked in this order (the first two
#: need fewer bits: disable voltage is ``0xxx xx0x``, quick stop ``0xxx x01x``)
COMMANDS: tuple[tuple[Command, int, int], ...] = (
    ("disable_voltage", 0x82, 0x00),
    ("quick_stop", 0x86, 0x02),
    ("shutdown", 0x87, 0x06),
    ("switch_on", 0x8F, 0x07),  # also "disable operation" from operation enabled
    ("enable_operation", 0x8F, 0x0F),
)

_S = Statusword
#: ``(state, command) -> (next state, transition number)``; states are statusword values
TRANSITIONS: dict[tuple[int, Command], tuple[int, int]] = {
    (_S.SWITCH_ON_DISABLED, "shutdown"): (_S.READY_TO_SWITCH_ON, 2),
    (_S.READY_TO_SWITCH_ON, "switch_on"): (_S.SWITCHED_ON, 3),
    (_S.SWITCHED_ON, "enable_operation"): (_S.OPERATION_ENABLED, 4),
    (_S.OPERATION_ENABLED, "switch_on"): (_S.SWITCHED_ON, 5),
    (_S.SWITCHED_ON, "shutdown"): (_S.READY_TO_SWITCH_ON, 6),
    (_S.READY_TO_SWITCH_ON, "disable_voltage"): (_S.SWITCH_ON_DISABLED, 7),
    (_S.READY_TO_SWITCH_ON, "quick_stop"): (_S.SWITCH_ON_DISABLED, 7),
    (_S.OPERATION_ENABLED, "shutdown"): (_S.READY_TO_SWITCH_ON, 8),
    (_S.OPERATION_ENABLED, "disable_voltage"): (_S.SWITCH_ON_DISABLED, 9),
    (_S.SWITCHED_ON, "disable_voltage"): (_S.SWITCH_ON_DISABLED, 10),
    (_S.SWITCHED_ON, "quick_stop"): (_S.SWITCH_ON_DISABLED, 10),
    (_S.OPERATION_ENABLED, "quick_stop"): (_S.QUICK_STOP_ACTIVE, 11),
    (_S.QUICK_STOP_ACTIVE, "disable_voltage"): (_S.SWITCH_ON_DISABLED, 12),
    (_S.QUICK_STOP_ACTIVE, "enable_operation"): (_S.OPERATION_ENABLED, 16),
}
#: fault reset: fault -> switch on disabled on a rising edge of controlword bit 7
FAULT_RESET = (0x80, 15)


def command_of(controlword: int) -> Command | None:
    """The device control command a controlword gives, or ``None`` (bit 7 set, or no command matches)."""
    return next((name for name, mask, value in COMMANDS if controlword & mask == value), None)


def transition(state: int, controlword: int, previous: int) -> tuple[int, int | None]:
    """The state after ``controlword`` (``previous``: the controlword before it, for the fault-reset edge), and
    the standard's number of the transition taken (``None``: the state stays)."""
    if state == _S.FAULT:
        bit, number = FAULT_RESET
        if controlword & bit and not previous & bit:
            return _S.SWITCH_ON_DISABLED, number
        return state, None
    command = command_of(controlword)
    if command is None:
        return state, None
    return TRANSITIONS.get((state, command), (state, None))
