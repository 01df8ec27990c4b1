"""The ROS -> device half of every device: restore outputs, look at command segments, write commands.

The rules themselves (what is a command, the deadman, what the device has) are gatewayd/runtime/commands.py;
this module applies them to the wire: range-check each field, refuse a command whole when one field is
refused, send the rest through the device's `SampleDriver.command`, tell the tracker what the device now has,
report the result against the writer's sequence, and say in the sidecar whether the device holds the safe
values. The range check (`DriverWire.prepare`) is the Modbus codec's for a register field (scale, offset,
range and what the wire encoding can hold) and `codecs.limits` for a field a driver takes by point key; the
driver's own verdict (a drive not enabled: REFUSED) counts like the range check's.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any

import structlog

from gatewayd.codecs import limits
from gatewayd.codecs.modbus import encode
from gatewayd.errors import DeviceError, GatewayError
from gatewayd.model import Quality, Result, Value
from gatewayd.ratelog import RateLimitedLog
from gatewayd.runtime.slots import DeviceStats, Slot
from gatewayd.types import SampleDriver

LOG_EVERY = 5.0  # seconds between two log lines of one repeating command problem

Guard = Callable[[Slot, Awaitable[Any]], Awaitable[Any]]
# How the task runs an exchange (its error handling): False when the device was not reached, and nothing more
# should go to it in this look.
Run = Callable[[Awaitable[None]], Awaitable[bool]]
Halt = Callable[[str], Awaitable[None]]  # the protocol's stop beyond safe values (a drive's quick stop)


class DriverWire:
    """How checked values reach the device's driver (`driver()`: None while it is not started)."""

    def __init__(self, driver: Callable[[], SampleDriver | None]) -> None:
        self._driver = driver

    def prepare(self, slot: Slot, name: str, value: Value) -> tuple[Result, str | None, object] | None:
        """(result, reason, (key, value to send)) for one field; None when the field does not reach the device.

        A register field goes by name with the value the codec will encode (the clamped one when CLAMPED: the
        driver encodes it again, to the same words); a point field by its key."""
        field = slot.segment.field(name)
        if field.target is not None:
            enc = encode(field, value)
            if enc.result is Result.REFUSED:
                return Result.REFUSED, enc.reason, None
            return enc.result, enc.reason, (name, value if enc.result is Result.APPLIED else enc.value)
        if field.point is None:
            return None
        checked = limits.check(field, value)
        if checked.value is None:
            return Result.REFUSED, checked.reason, None
        return checked.result, checked.reason, (field.point.key, checked.value)

    async def send(self, slot: Slot, parts: Sequence[object]) -> Result:
        """Send the prepared parts of one command; the device's verdict. Raises DeviceError/TransportError."""
        driver = self._driver()
        if driver is None:
            raise DeviceError("the device's driver is not started")
        keyed: dict[str, Value] = {}
        for part in parts:
            assert isinstance(part, tuple)
            keyed[part[0]] = part[1]
        return await driver.command(slot.segment.name, keyed)


class Outputs:
    """Carries one device's commands over its `wire`; `guard` contains segment errors, `run` runs an exchange
    with the task's error handling (it sorts bus errors into misses and losses), `halt` is the protocol's own
    stop after safe values, if it has one."""

    def __init__(self, slots: list[Slot], stats: DeviceStats, wire: DriverWire, guard: Guard,
                 log: structlog.typing.FilteringBoundLogger, *, run: Run, halt: Halt) -> None:
        self._slots = slots
        self._stats = stats
        self._wire = wire
        self._guard = guard
        self._run = run
        self._halt = halt
        self._log = log
        # Commands come at the writer's publish rate (10 Hz from a ROS node): a refusal is logged once per
        # LOG_EVERY per segment and field, the repeats counted (the result code answers every one).
        self._limited = RateLimitedLog(log, LOG_EVERY)

    async def restore(self) -> None:
        """After startup or a loss of contact: constants (device settings), then safe values, then the level
        commands of this run unless the deadman fired meanwhile (checked here too: the writer may have gone
        quiet during the outage). What the device had from us before is unknown now: nothing counts as
        delivered until it is written again."""
        now = time.monotonic()
        for slot in self._slots:
            if slot.tracker is None:
                continue
            slot.tracker.expire(now)
            slot.tracker.invalidate()
            if constants := slot.tracker.constants():  # device settings first: e.g. the module's watchdog
                await self.write(slot, constants, command=False)
            if safe := slot.tracker.safe_values():
                await self.write(slot, safe, command=False, safe=True)
            if replay := slot.tracker.replay_values():
                await self.write(slot, replay)
            await self._show_held(slot)

    async def _show_held(self, slot: Slot) -> None:
        """The sidecar says whether the device holds the safe values instead of the segment's content."""
        shm, tracker = slot.shm, slot.tracker
        # Checked here first: it runs on every look of every command segment and nearly never changes.
        if shm is not None and tracker is not None and shm.holding_safe is not tracker.holding_safe:
            await self._guard(slot, shm.hold(tracker.holding_safe))

    async def look(self, *, online: bool) -> None:
        """Look at every command segment; write what the rules ask for when `online`, else only keep time.

        A safe stop that is due (the deadman fired, the segment was lost, or the device has not taken it yet) is
        kept in `slot.safe_pending` and tried at every online look until the device takes it, offline looks
        included: a deadman that fires while the device is unreachable still stops it when it answers. A real
        advance of the writer sequence (a live writer's newer command) supersedes a stop not yet delivered.
        Once an exchange fails, the rest of the look is offline: a dead device costs one timeout per look."""
        now = time.monotonic()
        for slot in self._slots:
            if slot.tracker is None:
                continue
            snap = await self._guard(slot, slot.shm.read()) if slot.shm is not None else None
            if snap is None:
                # Offline too: nothing commanded through a segment no writer can reach may be replayed later.
                if slot.tracker.segment_lost():
                    self._log.error("command segment unavailable: safe values written", segment=slot.segment.name,
                                    error=slot.error, online=online)
                    slot.safe_pending = "command segment unavailable"
                if online and slot.safe_pending:
                    online = await self._run(self.safe_stop(slot, slot.safe_pending))
                continue
            assert slot.shm is not None  # a snapshot came from it
            decision = slot.tracker.observe(slot.layout.unpack(snap.data), snap.writer_seq, now)
            if decision.fired:
                self._stats.deadman_firings += 1
                self._log.warning("deadman fired", segment=slot.segment.name, seq=decision.seq, online=online)
                slot.safe_pending = "deadman fired"
            elif decision.seq_advanced and slot.safe_pending:
                self._log.info("safe stop superseded by a newer command", segment=slot.segment.name,
                               reason=slot.safe_pending, seq=decision.seq)
                slot.safe_pending = None
            if online and slot.safe_pending:  # before anything else the writer asks for
                online = await self._run(self.safe_stop(slot, slot.safe_pending))
            if decision.fired:
                await self._show_held(slot)
                continue  # the writer's last result stands: safe values are not its command
            if not decision.writes and not decision.seq_advanced:
                await self._show_held(slot)  # a no-op unless it changed (a reopened segment's new sidecar)
                continue
            if not online:
                if decision.writes:
                    self._limited.warning("command not delivered: device unreachable",
                                          key=("unreachable", slot.segment.name), segment=slot.segment.name,
                                          fields=sorted(decision.writes))
                slot.result = Result.DEVICE_ERROR
            elif decision.writes:
                slot.result = Result.DEVICE_ERROR  # unless the write says otherwise
                online = await self._run(self._command(slot, decision.writes))  # a bus error: counted there
            else:
                slot.result = slot.tracker.standing_result()  # the device has every value from us already
            quality = Quality.GOOD if online else Quality.COMM_LOST
            await self._guard(slot, slot.shm.report(decision.seq, slot.result, quality))
            slot.written = True  # the report carried the heartbeat
            await self._show_held(slot)

    async def show_held_all(self) -> None:
        """Every command segment's sidecar says whether its device holds the safe values (after a failsafe)."""
        for slot in self._slots:
            await self._show_held(slot)

    def drop_commands(self) -> None:
        """Nothing commanded before now may come back by itself (a crashed task): no replay, a new baseline."""
        for slot in self._slots:
            if slot.tracker is not None:
                slot.tracker.segment_lost()

    async def stop_all(self, reason: str, step_timeout: float, names: set[str] | None = None) -> bool:
        """Safe values of every command segment (or of those `names`: segments a reload drops, which no task
        will look at again), then the protocol's halt; each step bounded by `step_timeout` and tried on its
        own, so one that fails skips neither the others nor the halt. True if every step was confirmed
        (stop, a crash's failsafe, a reload)."""
        confirmed = True
        for slot in self._slots:
            if slot.tracker is None or not (safe := slot.tracker.safe_values()):
                continue
            if names is not None and slot.segment.name not in names:
                continue
            try:
                async with asyncio.timeout(step_timeout):
                    result = await self.write(slot, safe, command=False, safe=True)
                confirmed = confirmed and result in (Result.APPLIED, Result.CLAMPED)
            except Exception as exc:  # the next steps must run whatever this one did
                confirmed = False
                self._log.error("safe values not written", segment=slot.segment.name, error=repr(exc))
        try:
            async with asyncio.timeout(step_timeout):
                await self._halt(reason)
        except Exception as exc:  # reported; the caller goes on (closes the driver, restarts the task)
            confirmed = False
            self._log.error("halt not confirmed", error=repr(exc))
        await self.show_held_all()
        return confirmed

    async def _command(self, slot: Slot, values: Mapping[str, Value]) -> None:
        slot.result = await self.write(slot, values, atomic=True)

    async def safe_stop(self, slot: Slot, reason: str) -> None:
        """The segment's safe values, then the protocol's halt (deadman, a lost command segment, a crash); the
        halt is tried even when the safe write failed. Until the device took the safe values, the slot keeps
        `safe_pending` and every look tries again (a one-shot stop must not be lost to one DEVICE_ERROR)."""
        assert slot.tracker is not None
        slot.safe_pending = reason
        try:
            safe = slot.tracker.safe_values()
            if safe and await self.write(slot, safe, command=False, safe=True) not in (Result.APPLIED, Result.CLAMPED):
                return
            slot.safe_pending = None
        finally:
            await self._halt(f"{slot.segment.name}: {reason}")

    async def write(self, slot: Slot, values: Mapping[str, Value], *, atomic: bool = False, command: bool = True,
                    safe: bool = False) -> Result:
        """Check and send these fields; the worst outcome.

        `atomic` (a writer's command): one refused field refuses the whole command, nothing of it is sent.
        A command block such as the HC10's (target, action, then the id that starts it) must never go out
        with a field missing: the device would act on what its registers held before. The tracker learns
        what the device now has (`settle`); `safe` values, once written, are what the device holds."""
        tracker = slot.tracker
        assert tracker is not None
        parts: list[object] = []
        results: dict[str, Result] = {}
        refused: list[str] = []
        for name, value in values.items():
            prepared = self._wire.prepare(slot, name, value)
            if prepared is None:
                continue
            result, reason, part = prepared
            results[name] = result
            if result is Result.REFUSED:
                refused.append(name)
                self._limited.warning("command refused", key=(slot.segment.name, name), segment=slot.segment.name,
                                      field=name, reason=reason)
            else:
                if result is Result.CLAMPED:
                    self._stats.clamped += 1
                parts.append(part)
        worst = max(results.values(), default=Result.APPLIED)
        if refused:
            self._stats.refused += 1
            for name in values if atomic else refused:
                tracker.forget(name)  # never replayed after a reconnect either
            if atomic:
                self._limited.warning("command refused whole: nothing sent", key=("whole", slot.segment.name),
                                      segment=slot.segment.name, refused=refused,
                                      held_back=sorted(set(values) - set(refused)))
                return Result.REFUSED
        if parts:
            sent = await self._send(slot, parts, values, command)
            if sent is None:
                return Result.DEVICE_ERROR
            worst = max(worst, sent)
            results = {n: max(r, sent) for n, r in results.items()}
        if safe:  # per field: what the device took is what it holds
            taken = (Result.APPLIED, Result.CLAMPED)
            tracker.applied_safe({n: v for n, v in values.items() if results.get(n) in taken})
        else:
            tracker.settle(values, results, command=command)
        return worst

    async def _send(self, slot: Slot, parts: Sequence[object], values: Mapping[str, Value],
                    command: bool) -> Result | None:
        """The wire's verdict on one command, counted; None (and nothing delivered) when it failed."""
        tracker = slot.tracker
        assert tracker is not None
        try:
            sent = await self._wire.send(slot, parts)
        except DeviceError as exc:
            self._stats.device_errors += 1
            self._limited.error("command failed", key=("failed", slot.segment.name), segment=slot.segment.name,
                                error=str(exc))
            tracker.settle(values, {}, command=command)
            return None
        except GatewayError:
            tracker.settle(values, {}, command=command)
            raise
        except Exception as exc:  # a driver bug costs this command, never the task or the deadman
            self._stats.device_errors += 1
            self._log.exception("driver failed on a command; treated as not delivered", segment=slot.segment.name,
                                error=repr(exc))
            tracker.settle(values, {}, command=command)
            return None
        self._stats.commands += 1
        if sent is Result.REFUSED:
            self._stats.refused += 1
        elif sent is Result.CLAMPED:
            self._stats.clamped += 1
        return sent
