"""The ROS -> device half of a device: restore outputs, look at command segments, write commands.

The rules themselves (what is a command, the deadman) are gatewayd/runtime/commands.py; this module applies
them to the wire: encode with range checks, refuse a command whole, coalesce into requests, report results.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any

import structlog

from gatewayd.codecs.modbus import WriteRequest, encode, plan_writes
from gatewayd.errors import DeviceError, TransportError
from gatewayd.model import Device, Quality, Result, Value
from gatewayd.ratelog import RateLimitedLog
from gatewayd.runtime.slots import DeviceStats, Slot

LOG_EVERY = 5.0  # seconds between two log lines of one repeating command problem

Send = Callable[[Sequence[WriteRequest]], Awaitable[None]]
Guard = Callable[[Slot, Awaitable[Any]], Awaitable[Any]]


class Outputs:
    """Carries one device's commands; `send` puts write requests on the bus, `guard` contains segment errors."""

    def __init__(self, device: Device, slots: list[Slot], stats: DeviceStats, send: Send, guard: Guard,
                 log: structlog.typing.FilteringBoundLogger) -> None:
        self._device = device
        self._slots = slots
        self._stats = stats
        self._send = send
        self._guard = guard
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
            constants = slot.tracker.constants()
            if constants:  # device settings first: e.g. the module's watchdog, before any output
                await self.write(slot, constants, command=False)
            safe = slot.tracker.safe_values()
            if safe:
                await self.write(slot, safe, command=False, safe=True)
            replay = slot.tracker.replay_values()
            if replay:
                await self.write(slot, replay)
            await self._show_held(slot)

    async def _show_held(self, slot: Slot) -> None:
        """The sidecar says whether the device holds the safe values instead of the segment's content."""
        if slot.shm is not None and slot.tracker is not None:
            await self._guard(slot, slot.shm.hold(slot.tracker.holding_safe))

    async def look(self, *, online: bool) -> None:
        """Look at every command segment; write what the rules ask for when `online`, else only keep time."""
        now = time.monotonic()
        for slot in self._slots:
            if slot.tracker is None:
                continue
            snap = await self._guard(slot, slot.shm.read()) if slot.shm is not None else None
            if snap is None:
                if online and slot.tracker.segment_lost():
                    self._log.error("command segment unavailable: safe values written", segment=slot.segment.name,
                                    error=slot.error)
                    await self.write(slot, slot.tracker.safe_values(), command=False, safe=True)
                continue
            assert slot.shm is not None  # a snapshot came from it
            decision = slot.tracker.observe(slot.layout.unpack(snap.data), snap.writer_seq, now)
            if decision.fired:
                self._log.warning("deadman fired", segment=slot.segment.name, seq=decision.seq, online=online)
                if online:
                    await self.write(slot, decision.writes, command=False, safe=True)
                await self._show_held(slot)
                continue  # the writer's last result stands: safe values are not its command
            if not decision.writes and not decision.seq_advanced:
                continue
            if not online:
                if decision.writes:
                    self._limited.warning("command not delivered: device unreachable",
                                          key=("unreachable", slot.segment.name), segment=slot.segment.name,
                                      fields=sorted(decision.writes))
                slot.result = Result.DEVICE_ERROR
            elif decision.writes:
                try:
                    slot.result = await self.write(slot, decision.writes, atomic=True)
                except TransportError:
                    await self._guard(slot, slot.shm.report(decision.seq, Result.DEVICE_ERROR, Quality.COMM_LOST))
                    raise
            else:
                slot.result = slot.tracker.standing_result()  # the device has every value from us already
            quality = Quality.GOOD if online else Quality.COMM_LOST
            await self._guard(slot, slot.shm.report(decision.seq, slot.result, quality))
            slot.written = True  # the report carried the heartbeat
            await self._show_held(slot)

    async def write(self, slot: Slot, values: Mapping[str, Value], *, atomic: bool = False, command: bool = True,
                    safe: bool = False) -> Result:
        """Encode, range-check and write these fields in as few requests as possible; the worst outcome.

        `atomic` (a writer's command): one refused field refuses the whole command, nothing of it is written.
        A command block such as the HC10's (target, action, then the id that starts it) must never go out
        with a field missing: the device would act on what its registers held before. The tracker learns
        what the device now has (`settle`); `safe` values, once written, are what the device holds."""
        tracker = slot.tracker
        assert tracker is not None
        words: dict[Any, int] = {}
        results: dict[str, Result] = {}
        refused: list[str] = []
        for name, value in values.items():
            enc = encode(slot.segment.field(name), value)
            results[name] = enc.result
            if enc.result is Result.REFUSED:
                refused.append(name)
                self._limited.warning("command refused", key=(slot.segment.name, name), segment=slot.segment.name,
                                      field=name, reason=enc.reason)
            else:
                if enc.result is Result.CLAMPED:
                    self._stats.clamped += 1
                words.update(enc.words)
        worst = max(results.values(), default=Result.APPLIED)
        if refused:
            self._stats.refused += 1
            for name in values if atomic else refused:
                tracker.forget(name)  # never replayed after a reconnect either
            if atomic:
                self._limited.warning("command refused whole: nothing written", key=("whole", slot.segment.name),
                                      segment=slot.segment.name,
                                  refused=refused, held_back=sorted(set(values) - set(refused)))
                return Result.REFUSED
        if words:
            batch = plan_writes(words, write_fc=self._device.write_fc)
            try:
                await self._send(batch)
            except DeviceError as exc:
                self._stats.device_errors += 1
                self._limited.error("command failed", key=("failed", slot.segment.name), segment=slot.segment.name,
                                error=str(exc))
                tracker.settle(values, {}, command=command)
                return Result.DEVICE_ERROR
            except TransportError:
                tracker.settle(values, {}, command=command)
                raise
            self._stats.commands += 1
        if safe:
            tracker.applied_safe({n: v for n, v in values.items() if results[n] is not Result.REFUSED})
        else:
            tracker.settle(values, results, command=command)
        return worst
