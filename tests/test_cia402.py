"""The fake drives' CiA 402 state machine against python-canopen's, an independent statement of the standard.

python-canopen's master (``canopen.profiles.p402.State402``) lists, for every pair of states it may command
between, the controlword that does it (``TRANSITIONTABLE``) and how to read a state from the statusword
(``SW_MASK``). The drive's table (:mod:`pkpmp.bus.cia402`) must take each of those controlwords from each of
those states to the same state.
"""

from __future__ import annotations

import pytest
from canopen.profiles.p402 import State402

from pkpmp.bus import cia402
from pkpmp.bus.layout import Statusword

STATE = {name: value for name, (mask, value) in State402.SW_MASK.items()}
OURS = {Statusword.SWITCH_ON_DISABLED, Statusword.READY_TO_SWITCH_ON, Statusword.SWITCHED_ON,
        Statusword.OPERATION_ENABLED, Statusword.QUICK_STOP_ACTIVE, Statusword.FAULT}  # fmt: skip
CASES = [(a, b, cw) for (a, b), cw in State402.TRANSITIONTABLE.items() if STATE.get(a) in OURS and STATE[b] in OURS]


def test_every_state_the_drive_has_reads_as_python_canopen_reads_it():
    for name, (mask, value) in State402.SW_MASK.items():
        if value in OURS:
            assert value & mask == value and getattr(Statusword, name.replace(" ", "_")) == value


@pytest.mark.parametrize(("start", "goal", "controlword"), CASES, ids=[f"{a}->{b}" for a, b, _ in CASES])
def test_the_drive_goes_where_python_canopen_commands_it(start, goal, controlword):
    state, number = cia402.transition(STATE[start], controlword, previous=0)
    assert state == STATE[goal] and number is not None


def test_the_table_has_the_standards_transitions_and_nothing_else():
    numbers = {n for _, n in cia402.TRANSITIONS.values()} | {cia402.FAULT_RESET[1]}
    assert numbers == {2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16}
    assert len(CASES) >= 10  # the comparison above covers most of them


def test_unlisted_commands_leave_the_state_and_fault_reset_needs_an_edge():
    S = Statusword
    assert cia402.transition(S.SWITCH_ON_DISABLED, 0x0F, 0) == (S.SWITCH_ON_DISABLED, None)  # enable: too early
    assert cia402.transition(S.QUICK_STOP_ACTIVE, 0x06, 0) == (S.QUICK_STOP_ACTIVE, None)
    assert cia402.transition(S.FAULT, 0x80, 0x80) == (S.FAULT, None)  # bit 7 held high: no edge
    assert cia402.transition(S.FAULT, 0x80, 0x00) == (S.SWITCH_ON_DISABLED, 15)
    assert cia402.transition(S.FAULT, 0x0F, 0x00) == (S.FAULT, None)  # a fault ignores commands
    assert cia402.command_of(0x86) is None  # bit 7 set: not a command
