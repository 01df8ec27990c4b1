"""The physics and state machine of a simulated CiA 402 velocity drive, with no IO (the CANopen side is cia402.py).

Velocity follows the target as a first-order lag (time constant `tau`) while operation is enabled; a quick
stop ramps it down at `quick_stop_decel` and then, as quick stop option code 2 says, the drive goes to switch
on disabled; in every other state the motor coasts down with the same lag. The encoder integrates velocity.
Everything is in the drive's own units: increments and increments per second at the motor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gatewayd.codecs.cia402 import (
    CW_FAULT_RESET,
    STATUS_BITS,
    VELOCITY_MODES,
    State,
    command_transition,
)

VOLTAGE_ENABLED = 0x0010
WARNING = 0x0080
REMOTE = 0x0200
TARGET_REACHED = 0x0400


@dataclass
class DriveModel:
    """One drive's state; `step(dt)` advances time, the other methods are what arrives over CAN."""

    tau: float = 0.05
    quick_stop_decel: float = 400_000.0
    state: State = State.SWITCH_ON_DISABLED
    mode: int = 0
    target: int = 0
    velocity: float = 0.0
    position: float = 0.0
    error_code: int = 0
    controlword: int = 0
    history: list[State] = field(default_factory=list)

    @property
    def statusword(self) -> int:
        """Statusword 0x6041 as the drive reports it now."""
        word = STATUS_BITS[self.state] | REMOTE
        if self.state not in (State.NOT_READY, State.SWITCH_ON_DISABLED, State.FAULT):
            word |= VOLTAGE_ENABLED
        if abs(self.velocity - self._demand) < max(1.0, abs(self._demand) * 0.02):
            word |= TARGET_REACHED
        return word

    @property
    def velocity_actual(self) -> int:
        """0x606C: the measured velocity, whole increments per second."""
        return round(self.velocity)

    @property
    def position_actual(self) -> int:
        """0x6064: the encoder count, wrapping as a signed 32-bit value."""
        value = round(self.position) & 0xFFFFFFFF
        return value - (1 << 32) if value & 0x80000000 else value

    @property
    def _demand(self) -> float:
        if self.state is State.ENABLED and self.mode in VELOCITY_MODES:
            return float(self.target)
        return 0.0

    def command(self, controlword: int) -> None:
        """A controlword written by the master (RPDO or SDO); fault reset acts on bit 7's rising edge."""
        edge = bool(controlword & CW_FAULT_RESET) and not self.controlword & CW_FAULT_RESET
        self.controlword = controlword
        word = controlword if edge else controlword & ~CW_FAULT_RESET
        self._enter(command_transition(self.state, word))
        if self.state is State.SWITCH_ON_DISABLED and edge:
            self.error_code = 0

    def fault(self, code: int) -> None:
        """An internal fault: the drive reacts (stops driving) and lands in FAULT."""
        self.error_code = code
        self._enter(State.FAULT_REACTION)
        self._enter(State.FAULT)

    def reset(self) -> None:
        """Power cycle: everything back to switch on disabled, encoder at zero, no fault."""
        self.state = State.SWITCH_ON_DISABLED
        self.mode = self.target = 0
        self.velocity = self.position = 0.0
        self.error_code = self.controlword = 0
        self.history.append(self.state)

    def step(self, dt: float) -> None:
        """Advance `dt` seconds: velocity response, quick stop ramp, encoder."""
        if self.state is State.QUICK_STOP:
            fall = self.quick_stop_decel * dt
            self.velocity = 0.0 if abs(self.velocity) <= fall else self.velocity - math.copysign(fall, self.velocity)
            if self.velocity == 0.0:
                self._enter(State.SWITCH_ON_DISABLED)
        else:
            self.velocity += (self._demand - self.velocity) * (1.0 - math.exp(-dt / self.tau))
        self.position += self.velocity * dt

    def _enter(self, state: State) -> None:
        if state is not self.state:
            self.state = state
            self.history.append(state)
            del self.history[:-100]  # a long-running simulator keeps the recent transitions only
