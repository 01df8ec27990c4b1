"""CiA 402 drive profile, pure: statusword states, controlword steps, unit conversions, EMCY texts.

No IO and no clock: the driver (gatewayd/drivers/cia402.py) and the simulator (tools/sim/cia402_model.py) both
speak through these functions, so they agree on every bit.

Statusword 0x6041 (CiA 402-2, 6.2), the bits that name the state:

    bit  0 ready to switch on     1 switched on      2 operation enabled   3 fault
    bit  4 voltage enabled        5 quick stop (0 = quick stop active)     6 switch on disabled
    bit  7 warning                9 remote           10 target reached     11 internal limit active

Controlword 0x6040 commands (bits 0..3 and 7):

    shutdown 0b0110 (→ ready to switch on)   switch on 0b0111 (→ switched on)
    enable operation 0b1111 (→ operation enabled)   disable voltage 0b0000 (→ switch on disabled)
    quick stop 0b0010 (→ quick stop active / switch on disabled)   fault reset: bit 7 rising edge
"""

from __future__ import annotations

import enum
import math

STATUSWORD = 0x6041
CONTROLWORD = 0x6040
MODE = 0x6060
MODE_DISPLAY = 0x6061
ERROR_CODE = 0x603F
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_VELOCITY = 0x60FF

PROFILE_VELOCITY = 3
CYCLIC_SYNC_VELOCITY = 9
VELOCITY_MODES = (PROFILE_VELOCITY, CYCLIC_SYNC_VELOCITY)

CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080


class State(enum.Enum):
    """The power drive system's state (CiA 402-2, figure 4), named as the standard names it."""

    NOT_READY = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    ENABLED = "operation_enabled"
    QUICK_STOP = "quick_stop_active"
    FAULT_REACTION = "fault_reaction_active"
    FAULT = "fault"

    @property
    def code(self) -> int:
        """A small number for the state segment (the order above, 0..7)."""
        return _CODES[self]


_CODES = {state: i for i, state in enumerate(State)}

# (mask, value, state): the first matching row names the state (CiA 402-2, table 30).
_STATE_BITS: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.ENABLED),
    (0x6F, 0x07, State.QUICK_STOP),
    (0x4F, 0x0F, State.FAULT_REACTION),
    (0x4F, 0x08, State.FAULT),
)

STATUS_BITS: dict[State, int] = {
    State.NOT_READY: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.ENABLED: 0x0027,
    State.QUICK_STOP: 0x0007,
    State.FAULT_REACTION: 0x000F,
    State.FAULT: 0x0008,
}
"""The state bits a drive in each state reports (bits 0..6; a real drive adds voltage, remote, ...)."""


def state_of(statusword: int) -> State:
    """The state a statusword reports (a pattern the standard does not define reads as NOT_READY)."""
    for mask, value, state in _STATE_BITS:
        if statusword & mask == value:
            return state
    return State.NOT_READY


class Goal(enum.Enum):
    """Where gatewayd drives the state machine to; only an explicit command from ROS changes it."""

    OFF = "off"  # switch on disabled (after boot, a fault, a reboot): nothing moves
    DISABLED = "disabled"  # ready to switch on: power stage off
    ENABLED = "enabled"  # operation enabled
    QUICK_STOP = "quick_stop"  # quick stop, then switch on disabled


def next_controlword(state: State, goal: Goal) -> int | None:
    """The controlword that moves a drive in `state` one transition toward `goal`; None: nothing to send.

    A drive in FAULT (or reacting to one) is never reset here: only `fault_reset()` does that, on an explicit
    command. A drive that reaches SWITCH_ON_DISABLED on its own (a fault, quick stop) is not re-enabled
    either: the goal is reset to OFF by the driver when that happens.
    """
    if state in (State.FAULT, State.FAULT_REACTION, State.NOT_READY):
        return None
    if goal is Goal.QUICK_STOP:
        return CW_QUICK_STOP if state in (State.ENABLED, State.READY, State.SWITCHED_ON) else None
    if goal is Goal.OFF:
        return None if state is State.SWITCH_ON_DISABLED else CW_DISABLE_VOLTAGE
    if goal is Goal.DISABLED:
        if state is State.QUICK_STOP:
            return CW_DISABLE_VOLTAGE
        return None if state is State.READY else CW_SHUTDOWN
    return _ENABLE_STEP[state]


_ENABLE_STEP: dict[State, int | None] = {
    State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    State.READY: CW_SWITCH_ON,
    State.SWITCHED_ON: CW_ENABLE_OPERATION,
    State.ENABLED: None,
    State.QUICK_STOP: CW_DISABLE_VOLTAGE,
}


def holding_controlword(state: State, goal: Goal) -> int:
    """The controlword to keep sending in a state that already meets the goal (RPDOs are sent cyclically)."""
    if goal is Goal.ENABLED and state is State.ENABLED:
        return CW_ENABLE_OPERATION
    if goal is Goal.DISABLED and state is State.READY:
        return CW_SHUTDOWN
    if goal is Goal.QUICK_STOP and state is State.QUICK_STOP:
        return CW_QUICK_STOP
    return CW_DISABLE_VOLTAGE


def command_transition(state: State, controlword: int) -> State:
    """The state a drive goes to when it receives `controlword` in `state` (the device side; the simulator).

    A fault reset is a rising edge of bit 7, which the caller detects; pass FAULT state and the controlword
    with bit 7 set only on that edge. Unknown commands leave the state as it is.
    """
    if state is State.FAULT:
        return State.SWITCH_ON_DISABLED if controlword & CW_FAULT_RESET else state
    if state in (State.NOT_READY, State.FAULT_REACTION):
        return state
    low = controlword & 0x0F
    if low & 0x02 == 0:  # disable voltage (x x 0 x)
        return State.SWITCH_ON_DISABLED
    if state is State.QUICK_STOP:  # left by disable voltage or when the stop completes (option code 1..4)
        return state
    if low & 0x04 == 0:  # quick stop (x 0 1 x)
        if state is State.ENABLED:
            return State.QUICK_STOP
        return State.SWITCH_ON_DISABLED
    if low & 0x07 == 0x06:  # shutdown: from switch on disabled, switched on or operation enabled
        return State.READY
    if low == 0x07:  # switch on / disable operation
        return State.SWITCHED_ON if state in (State.READY, State.SWITCHED_ON, State.ENABLED) else state
    if low == 0x0F:  # enable operation (from ready, switch on first: transitions 3+4)
        if state in (State.SWITCHED_ON, State.ENABLED):
            return State.ENABLED
        if state is State.READY:
            return State.SWITCHED_ON
    return state


# ---------------------------------------------------------------------------------------------------------------
# Units: drives count encoder increments at the motor; ROS wants rad and rad/s at the wheel.


def counts_per_rad(encoder_cpr: int, gear_ratio: float) -> float:
    """Encoder increments per radian of the output (wheel) shaft."""
    return encoder_cpr * gear_ratio / (2.0 * math.pi)


INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1  # the range of 0x60FF target velocity on the wire


def to_counts(rad_per_s: float, encoder_cpr: int, gear_ratio: float, invert: bool = False) -> int:
    """A wheel speed in rad/s as the drive's target velocity in increments/s (rounded, sign per `invert`);
    ValueError when it is not a finite number of increments (check INT32_MIN..INT32_MAX before sending)."""
    raw = rad_per_s * counts_per_rad(encoder_cpr, gear_ratio)
    if not math.isfinite(raw):
        raise ValueError(f"{rad_per_s!r} rad/s is not a finite number of increments/s")
    counts = round(raw)
    return -counts if invert and counts else counts


def from_counts(counts: int, encoder_cpr: int, gear_ratio: float, invert: bool = False) -> float:
    """Increments (or increments/s) at the motor as rad (or rad/s) at the wheel."""
    value = counts / counts_per_rad(encoder_cpr, gear_ratio)
    return -value if invert and value else value


def wheel_speeds(linear: float, angular: float, wheel_radius: float, track_width: float) -> tuple[float, float]:
    """Left and right wheel speeds (rad/s) of a differential drive moving at `linear` m/s and `angular` rad/s."""
    half = track_width / 2.0
    return (linear - angular * half) / wheel_radius, (linear + angular * half) / wheel_radius


def limit_pair(left: float, right: float, limit: float | None) -> tuple[float, float]:
    """Both speeds scaled down together so neither exceeds `limit` (keeps the path's curvature)."""
    if limit is None:
        return left, right
    top = max(abs(left), abs(right))
    if top <= limit or top == 0.0:
        return left, right
    return left * limit / top, right * limit / top


# ---------------------------------------------------------------------------------------------------------------
# EMCY (CiA 301 7.2.7.1): error code (UNSIGNED16), error register (UNSIGNED8), 5 bytes manufacturer data.

_EMCY_CLASSES: tuple[tuple[int, int, str], ...] = (
    (0xFFFF, 0x0000, "error reset or no error"),
    (0xFFFF, 0x8110, "CAN overrun"),
    (0xFFFF, 0x8120, "CAN in error passive mode"),
    (0xFFFF, 0x8130, "life guard or heartbeat error"),
    (0xFFFF, 0x8140, "recovered from bus off"),
    (0xFFFF, 0x8210, "PDO not processed: length error"),
    (0xFFFF, 0x7305, "incremental sensor 1 fault"),
    (0xFFFF, 0x8611, "following error"),
    (0xFFFF, 0x2310, "continuous over current"),
    (0xFFFF, 0x3210, "DC link over voltage"),
    (0xFFFF, 0x3220, "DC link under voltage"),
    (0xFFFF, 0x4310, "drive temperature too high"),
    (0xFFFF, 0x5441, "safe torque off active"),
    (0xFF00, 0x1000, "generic error"),
    (0xF000, 0x2000, "current"),
    (0xF000, 0x3000, "voltage"),
    (0xF000, 0x4000, "temperature"),
    (0xF000, 0x5000, "device hardware"),
    (0xF000, 0x6000, "device software"),
    (0xFF00, 0x7000, "additional modules"),
    (0xF000, 0x7000, "additional modules"),
    (0xF000, 0x8000, "monitoring"),
    (0xFF00, 0x9000, "external error"),
    (0xFF00, 0xF000, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
)


def emcy_text(code: int) -> str:
    """A short English name of an EMCY / 0x603F error code, most specific first, with the code in hex."""
    for mask, value, text in _EMCY_CLASSES:
        if code & mask == value:
            return f"{text} (0x{code:04X})"
    return f"error 0x{code:04X}"
