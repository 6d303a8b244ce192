"""The CiA 402 drive state machine (no ROS), shared by the bridge (which drives it through the
controlword) and the emulator (which is it): the states the statusword shows, the controlword
commands, and the transitions a drive makes on them (CiA 402 part 2, section 6.2; our drives use
quick stop option 6: slow down on the quick-stop ramp and stay in QUICK STOP ACTIVE)."""

from __future__ import annotations

from enum import Enum

MODE_CYCLIC_SYNC_TORQUE = 10     # 0x6060 modes of operation: cyclic synchronous torque (CST)

# What a drive does when it loses its master (heartbeat consumer timeout, bus-off): 0x6007 abort
# connection option code. Many drives ship with 0 (no action) or 1 (fault); the stack needs 3.
OBJ_ABORT_CONNECTION_OPTION = 0x6007
ABORT_NO_ACTION, ABORT_FAULT, ABORT_DISABLE_VOLTAGE, ABORT_QUICK_STOP = 0, 1, 2, 3
OBJ_QUICK_STOP_OPTION = 0x605A
OBJ_MAX_TORQUE = 0x6072          # [1/1000 of the rated torque] UNSIGNED16: the drive's own torque limit
QUICK_STOP_STAY = 6              # 0x605A: slow down on the quick-stop ramp, stay in QUICK STOP ACTIVE

# The objects of the cyclic exchange (CiA 402 part 2), by index
OBJ_CONTROLWORD = 0x6040
OBJ_STATUSWORD = 0x6041
OBJ_POSITION_ACTUAL = 0x6064     # [counts] INTEGER32
OBJ_VELOCITY_ACTUAL = 0x606C     # [counts/s] INTEGER32
OBJ_TARGET_TORQUE = 0x6071       # [1/1000 of the rated torque] INTEGER16
OBJ_TORQUE_ACTUAL = 0x6077       # [1/1000 of the rated torque] INTEGER16


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


# statusword (0x6041): (mask, value) of each state; bit 4 voltage enabled, bit 7 warning, bit 9
# remote, bit 10 target reached are not part of the state.
_STATUS = (
    (State.NOT_READY_TO_SWITCH_ON, 0x4F, 0x00),
    (State.SWITCH_ON_DISABLED, 0x4F, 0x40),
    (State.READY_TO_SWITCH_ON, 0x6F, 0x21),
    (State.SWITCHED_ON, 0x6F, 0x23),
    (State.OPERATION_ENABLED, 0x6F, 0x27),
    (State.QUICK_STOP_ACTIVE, 0x6F, 0x07),
    (State.FAULT_REACTION_ACTIVE, 0x4F, 0x0F),
    (State.FAULT, 0x4F, 0x08),
)
STATUSWORD = {state: value for state, _, value in _STATUS}
STATUS_REMOTE = 0x0200           # bit 9: the drive follows the controlword of the bus
STATUS_VOLTAGE_ENABLED = 0x0010

# controlword (0x6040) commands
SHUTDOWN = 0x0006
SWITCH_ON = 0x0007
ENABLE_OPERATION = 0x000F
DISABLE_VOLTAGE = 0x0000
QUICK_STOP = 0x0002
FAULT_RESET = 0x0080


def state_of(statusword: int) -> State | None:
    """The state a statusword shows (None: not a valid pattern)."""
    for state, mask, value in _STATUS:
        if statusword & mask == value:
            return state
    return None


def statusword_of(state: State) -> int:
    word = STATUSWORD[state] | STATUS_REMOTE
    if state in (State.OPERATION_ENABLED, State.SWITCHED_ON, State.READY_TO_SWITCH_ON, State.QUICK_STOP_ACTIVE,
                 State.FAULT_REACTION_ACTIVE):
        word |= STATUS_VOLTAGE_ENABLED
    return word


def _command(controlword: int) -> str:
    """Which device-control command bits 0-3 of a controlword give (bit 7, fault reset, acts in
    FAULT only)."""
    if controlword & 0x0002 == 0:
        return "disable_voltage"
    if controlword & 0x0004 == 0:
        return "quick_stop"
    if controlword & 0x000F == 0x000F:
        return "enable_operation"
    if controlword & 0x0007 == 0x0007:
        return "switch_on"
    if controlword & 0x0007 == 0x0006:
        return "shutdown"
    return "none"


def next_state(state: State, controlword: int, previous_controlword: int = 0) -> State:
    """The state a drive in ``state`` goes to on ``controlword`` (fault reset acts on the rising edge
    of bit 7; a drive in FAULT stays there until it is reset)."""
    cmd = _command(controlword)
    S = State
    if state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
        if state == S.FAULT and controlword & FAULT_RESET and not previous_controlword & FAULT_RESET:
            return S.SWITCH_ON_DISABLED
        return state
    if state == S.NOT_READY_TO_SWITCH_ON:
        return state
    if cmd == "disable_voltage":
        return S.SWITCH_ON_DISABLED
    if state == S.SWITCH_ON_DISABLED:
        return S.READY_TO_SWITCH_ON if cmd == "shutdown" else state
    if state == S.READY_TO_SWITCH_ON:
        return {"switch_on": S.SWITCHED_ON, "enable_operation": S.OPERATION_ENABLED,
                "quick_stop": S.SWITCH_ON_DISABLED}.get(cmd, state)
    if state == S.SWITCHED_ON:
        return {"shutdown": S.READY_TO_SWITCH_ON, "enable_operation": S.OPERATION_ENABLED,
                "quick_stop": S.SWITCH_ON_DISABLED}.get(cmd, state)
    if state == S.OPERATION_ENABLED:
        return {"shutdown": S.READY_TO_SWITCH_ON, "switch_on": S.SWITCHED_ON,
                "quick_stop": S.QUICK_STOP_ACTIVE}.get(cmd, state)
    if state == S.QUICK_STOP_ACTIVE:
        return S.OPERATION_ENABLED if cmd == "enable_operation" else state   # transition 16 (option 6)
    return state


# The fault reset the bridge sends to every drive at a reset of its latch: a drive in FAULT is reset,
# the others stay in QUICK STOP ACTIVE (bits 0-3 are the quick-stop command).
FAULT_RESET_IN_QUICK_STOP = FAULT_RESET | QUICK_STOP

# The controlword sequence that brings a drive from SWITCH ON DISABLED (after a fault reset from
# FAULT) to OPERATION ENABLED: (command, the state it must reach). A drive in QUICK STOP ACTIVE
# ignores the first two and is enabled by the third.
BRING_UP = ((SHUTDOWN, State.READY_TO_SWITCH_ON), (SWITCH_ON, State.SWITCHED_ON),
            (ENABLE_OPERATION, State.OPERATION_ENABLED))
