"""What to write to a device from one to_device segment: the command rules, deadman and safe values.

Pure state machine, no IO, time passed in. The rules (docs/segments.md, "Commands"):
- What the segment holds when the daemon starts is not a command. A field becomes a command when the writer
  sequence advances, or, for a writer that never advances it (unmodified robin_bridge), when its content
  changes from what was seen before.
- Level fields (setpoints, selections) are written when they change, or when the sequence advances and the
  device does not have that value from us: a value is *delivered* only once the device acknowledged it
  (`settle` with APPLIED or CLAMPED). A refused or failed value, and every value after a reconnect or
  anything else that made the device drop what it had (`invalidate`: a drive re-enabled or halted), is sent
  again at the writer's next advance. After a reconnect the level values commanded in this run are written
  again. `once` fields (pulses, handshakes) are written only when their value changes, never replayed.
- An advance that finds every level value delivered is answered with the result those values got (CLAMPED
  stays CLAMPED for as long as the writer keeps sending the clamped value).
- The deadman is armed by the first advance of the writer sequence and fires when the sequence stops
  advancing for `deadman` seconds: safe values are written and commands are held until it advances again.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

from gatewayd.model import Field, Result, Segment, Value


class Deadman(enum.Enum):
    """The deadman's state, shown by `gatewayctl status`."""

    NONE = "none"  # no deadman configured for this segment
    UNARMED = "unarmed"  # configured, but the writer has not advanced the sequence (yet)
    ARMED = "armed"
    FIRED = "fired"


@dataclass(frozen=True, slots=True)
class Decision:
    """What one look at the segment asks for.

    `writes` maps field name to the engineering value to write; `seq` is the writer sequence these
    commands carry (report the outcome against it); `fired` says the deadman fired on this look, in which
    case `writes` holds the safe values.
    """

    writes: Mapping[str, Value]
    seq: int
    seq_advanced: bool
    fired: bool = False


class CommandTracker:
    """Tracks one to_device segment across polls and decides which fields to write."""

    def __init__(self, segment: Segment) -> None:
        self._segment = segment
        # Fields a writer commands; constants (`value:`) are device settings, never taken from the segment.
        # A field reaches the device through a register (`to:`) or, on non-register devices, a driver's point.
        writable = tuple(f for f in segment.fields if f.target is not None or f.point is not None)
        self._fields: tuple[Field, ...] = tuple(f for f in writable if f.constant is None)
        self._constants = {f.name: f.constant for f in writable if f.constant is not None}
        self._levels = frozenset(f.name for f in self._fields if not f.once)
        self._seen: dict[str, Value] = {}
        self._desired: dict[str, Value] = {}  # level values commanded in this run (for replay)
        # Level values the device acknowledged, with the result they got: what the device has from us now.
        self._delivered: dict[str, tuple[Value, Result]] = {}
        self._holding_safe = False  # the device holds the safe values, not what the segment says
        self._lost = False  # the segment could not be read: nothing commanded through it may stand
        self._seq: int | None = None
        self._started = False
        self._armed = False
        self._fired = False
        self._last_advance = 0.0
        self._recreated = False

    @property
    def deadman(self) -> Deadman:
        """Where the deadman stands now, for `gatewayctl status`."""
        if self._segment.deadman is None:
            return Deadman.NONE
        if self._fired:
            return Deadman.FIRED
        return Deadman.ARMED if self._armed else Deadman.UNARMED

    @property
    def seq(self) -> int:
        """The writer sequence last seen in the segment."""
        return self._seq or 0

    def safe_values(self) -> dict[str, Value]:
        """Every field's safe value, for startup, shutdown, deadman expiry and comm-loss recovery."""
        return {f.name: f.safe for f in self._fields if f.safe is not None}

    def constants(self) -> dict[str, Value]:
        """Fixed device settings (e.g. a communication watchdog), written whenever outputs are restored."""
        return dict(self._constants)

    @property
    def holding_safe(self) -> bool:
        """Whether the device holds the safe values (startup, restore, deadman) rather than a writer's command."""
        return self._holding_safe

    def standing_result(self) -> Result:
        """The answer to an advance that needs no write: the worst result the delivered level values got."""
        results = [r for name, (_, r) in self._delivered.items() if name in self._seen]
        return max(results, default=Result.APPLIED)

    def replay_values(self) -> dict[str, Value]:
        """Level values commanded in this run, to write again after a reconnect (nothing once it fired)."""
        return {} if self._fired else dict(self._desired)

    def observe(self, values: Mapping[str, Value], seq: int, now: float) -> Decision:
        """Look at the segment's content and writer sequence at monotonic time `now`.

        Called every poll, also while the device is unreachable, so that the deadman keeps time and the
        latest level command is the one replayed; the caller drops what it cannot write.
        """
        self._lost = False
        content = self._content(values)
        if not self._started or (self._recreated and _all_zero(content)):
            # Startup, or a peer's freshly re-created (zeroed) segment: a baseline, not a command.
            self._started, self._recreated = True, False
            self._seq, self._seen, self._last_advance = seq, content, now
            return Decision({}, seq, False)
        self._recreated = False
        advanced = seq != self._seq
        self._seq = seq
        if advanced:
            self._last_advance = now
            self._armed = self._segment.deadman is not None
            self._fired = False
        if self.expire(now):
            self._seen.update(content)
            return Decision(self.safe_values(), seq, advanced, fired=True)
        if self._fired:
            # Held at safe values until the writer advances the sequence again.
            self._seen.update(content)
            return Decision({}, seq, advanced)
        return Decision(self._changes(content, advanced), seq, advanced)

    def segment_lost(self) -> bool:
        """The segment cannot be read (lost, squatted, never opened): True the first time, when the caller must
        write the safe values at once, as if the deadman fired, since no writer can reach or refresh the
        command. Nothing of it is replayed; once the segment is back, its content is a new baseline."""
        if self._lost:
            return False
        self._lost = True
        self._started = False
        self._desired.clear()
        return True

    def expire(self, now: float) -> bool:
        """Fire the deadman if it is due at `now`; True only on the look that fires it."""
        deadman = self._segment.deadman
        if deadman is None or not self._armed or self._fired or now - self._last_advance <= deadman:
            return False
        self._fired = True
        self._desired.clear()  # nothing commanded before the deadman may come back by itself
        return True

    def _content(self, values: Mapping[str, Value]) -> dict[str, Value]:
        return {f.name: values[f.name] for f in self._fields if f.name in values}

    def _changes(self, content: Mapping[str, Value], advanced: bool) -> dict[str, Value]:
        writes: dict[str, Value] = {}
        for f in self._fields:
            if f.name not in content:
                continue
            value = content[f.name]
            changed = value != self._seen.get(f.name)
            self._seen[f.name] = value
            if f.once:
                if changed:
                    writes[f.name] = value
            elif changed or (advanced and not self._has(f.name, value)):
                writes[f.name] = value
                self._desired[f.name] = value
        return writes

    def _has(self, name: str, value: Value) -> bool:
        held = self._delivered.get(name)
        return held is not None and held[0] == value

    def settle(self, values: Mapping[str, Value], results: Mapping[str, Result], *, command: bool = True) -> None:
        """What became of written values: APPLIED/CLAMPED ones are delivered (the device has them now); any
        other outcome, or a field missing from `results`, means the device may not have it: sent again at the
        next advance. `command`: these were a writer's command (or its replay), not safe values."""
        delivered = False
        for name, value in values.items():
            result = results.get(name, Result.DEVICE_ERROR)
            if result in (Result.APPLIED, Result.CLAMPED):
                if name in self._levels:
                    self._delivered[name] = (value, result)
                delivered = True
            else:
                self._delivered.pop(name, None)
        if delivered and command:
            self._holding_safe = False

    def invalidate(self) -> None:
        """The device no longer holds what it was sent (reconnect, reboot, a drive halted or re-enabled): every
        level value is sent again at the writer's next advance."""
        self._delivered.clear()

    def fresh(self, values: Mapping[str, Value], seq: int, now: float) -> None:
        """This process just created the segment, holding `values` (the safe values it is seeded with) at writer
        sequence `seq`: that is the baseline, so whatever a writer puts in before the first look is a command
        (a ROS node already running when gatewayd starts), not a leftover to ignore."""
        self._started, self._recreated = True, False
        self._seq, self._seen, self._last_advance = seq, self._content(values), now

    def rebaseline(self) -> None:
        """A peer re-created the segment: zeroed content is a new baseline; anything else is compared as usual
        (a restarted robin_bridge copies its latched message in before we look, and that is a command)."""
        self._recreated = True

    def forget(self, name: str) -> None:
        """A level command was refused: do not replay it after a reconnect, and send it again if re-commanded."""
        self._desired.pop(name, None)
        self._delivered.pop(name, None)

    def applied_safe(self, values: Mapping[str, Value]) -> None:
        """Safe values reached the device: it holds them now, not this run's commands."""
        for name, value in values.items():
            if name in self._levels:
                self._delivered[name] = (value, Result.APPLIED)
        if values:
            self._holding_safe = True


def _all_zero(content: Mapping[str, Value]) -> bool:
    """Whether every value is the zero of its type, as a freshly created (ftruncated) segment holds."""
    return all(_zero(v) for v in content.values())


def _zero(value: Value) -> bool:
    if isinstance(value, tuple):
        return all(_zero(v) for v in value)
    if isinstance(value, Mapping):
        return all(_zero(v) for v in value.values())
    return not value
