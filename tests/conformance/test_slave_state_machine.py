"""The test slaves' CiA 402 state machine (slaves.next_state) against
python-canopen's own transition table (`State402.TRANSITIONTABLE`, the
controlword of every transition its BaseNode402 commands)."""

import pytest
from canopen.profiles.p402 import State402

from slaves import next_state

# Transitions the device makes by itself, not on a controlword.
AUTOMATIC = {"START", "NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE"}

COMMANDED = [
    (frm, to, cw)
    for (frm, to), cw in State402.TRANSITIONTABLE.items()
    if frm not in AUTOMATIC
]


@pytest.mark.parametrize("frm, to, controlword", COMMANDED)
def test_each_commanded_transition(frm, to, controlword):
    assert next_state(frm, controlword, previous_controlword=0) == to


def test_fault_reset_acts_on_the_rising_edge_only():
    assert next_state("FAULT", 0x0080, previous_controlword=0x0000) == "SWITCH ON DISABLED"
    assert next_state("FAULT", 0x0080, previous_controlword=0x0080) == "FAULT"
    assert next_state("FAULT", 0x000F, previous_controlword=0x0000) == "FAULT"


def test_enable_operation_needs_ready_to_switch_on_at_least():
    assert next_state("SWITCH ON DISABLED", 0x000F, 0) == "SWITCH ON DISABLED"
    # "Switch on + enable operation": transitions 3 and 4 at once.
    assert next_state("READY TO SWITCH ON", 0x000F, 0) == "OPERATION ENABLED"


def test_quick_stop_from_a_state_without_torque_disables():
    assert next_state("SWITCHED ON", 0x0002, 0) == "SWITCH ON DISABLED"
    assert next_state("OPERATION ENABLED", 0x0002, 0) == "QUICK STOP ACTIVE"
