"""A device's segments as its task keeps them, whatever the device speaks: open, check, age, close.

Both device tasks — register devices (runtime/device.py) and devices whose drivers produce named values
(runtime/sampled.py) — hold one `SegmentKeeper` over their slots. It opens every segment (one that fails is
reported and retried every REOPEN_AFTER seconds; the rest carry on), checks them for a peer's unlink or
truncation (a re-created command segment gets a new baseline; a fresh one is seeded with the safe values),
contains segment errors (`guard`), marks to_ros segments STALE when a sample outlives `stale_after` (a watcher
that sleeps until the earliest moment one could), heartbeats what a cycle left untouched, and closes them.
`Grid` is the fixed-period loop both tasks cycle on.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

import structlog

from gatewayd.errors import SegmentError
from gatewayd.model import Device, Direction, Quality, ShmSettings
from gatewayd.runtime.slots import DeviceStats, Slot
from gatewayd.shm.segment import Segment as ShmSegment

# Seconds between attempts to open a segment that failed (a name squatted in /dev/shm, a mode that locks us out):
# the segment-check interval, so the segment is back within a second of the obstacle going.
REOPEN_AFTER = 1.0
# How often segments are checked for a peer's unlink, truncation or chmod (a stat and two fstats each): a
# fast-polled device would otherwise spend a good part of its per-cycle cost on it.
CHECK_EVERY = 0.25

Observer = Callable[[ShmSegment], None]


def _wake(waker: asyncio.Future[None]) -> None:
    if not waker.done():
        waker.set_result(None)


class SegmentKeeper:
    """The segments (slots) of one device: their shm handles, errors, quality and freshness."""

    def __init__(self, device: Device, slots: list[Slot], shm: ShmSettings, observer: Observer | None,
                 log: structlog.typing.FilteringBoundLogger) -> None:
        self.device = device
        self.slots = slots
        self._settings = shm
        self.observer = observer
        self._log = log
        self._checked_at = 0.0

    # -- opening and losing -------------------------------------------------------------------------------

    def open_all(self) -> None:
        """Create or attach every segment that is not open."""
        for slot in self.slots:
            if slot.shm is None:
                self.open(slot)

    def open(self, slot: Slot) -> None:
        """Open one segment; a failure is recorded on the slot (and logged once), not raised."""
        handle = ShmSegment(slot.layout, slot.segment.direction, self._settings, slot.counters)
        handle.observer = self.observer
        try:
            handle.open()
        except SegmentError as exc:
            if slot.error != str(exc):
                self._log.error("segment failed", segment=slot.segment.name, error=str(exc))
            slot.error, slot.failed_at = str(exc), time.monotonic()
            slot.failures += 1
            return
        if slot.error is not None:
            self._log.info("segment recovered", segment=slot.segment.name)
        # A new handle's sidecar says NOT_YET: the next publish or touch writes the real quality.
        slot.shm, slot.error, slot.quality = handle, None, Quality.NOT_YET

    def lose(self, slot: Slot, exc: SegmentError) -> None:
        """A segment stopped working mid-run: close it, report it, retry it later; the device carries on."""
        self._log.error("segment lost", segment=slot.segment.name, error=str(exc))
        slot.failures += 1
        if slot.shm is not None:
            slot.shm.close()
        slot.shm, slot.error, slot.failed_at = None, str(exc), time.monotonic()

    async def guard(self, slot: Slot, op: Awaitable[Any]) -> Any:
        """Await a segment operation; a SegmentError loses the segment (None returned) instead of the device."""
        try:
            return await op
        except SegmentError as exc:
            self.lose(slot, exc)
            return None

    def take_over(self, old: list[Slot]) -> dict[str, Slot]:
        """Move the open handles of `old` slots with the same name and layout into ours (a reload); the old
        slots by name, for the caller to carry command state over."""
        by_name = {s.segment.name: s for s in old}
        for slot in self.slots:
            prev = by_name.get(slot.segment.name)
            if prev is not None and prev.shm is not None and prev.layout == slot.layout:
                slot.shm, prev.shm = prev.shm, None
        return by_name

    async def maintain(self) -> None:
        """Reopen failed segments when due; every CHECK_EVERY, look for a peer's unlink, truncation or chmod
        (re-created command segments get a new baseline); seed a command segment this process just created."""
        now = time.monotonic()
        check = now - self._checked_at >= CHECK_EVERY
        if check:
            self._checked_at = now
        for slot in self.slots:
            if slot.shm is None and now - slot.failed_at >= REOPEN_AFTER:
                self.open(slot)
            if slot.shm is None or not (check or slot.shm.created):
                continue
            try:
                if check and slot.shm.check():
                    self._log.warning("segment re-created", segment=slot.segment.name)
                    if slot.tracker is not None:
                        slot.tracker.rebaseline()
                if slot.tracker is not None and slot.shm.created:
                    # A fresh command segment starts out holding the safe values the device gets first.
                    seed = {**slot.tracker.constants(), **slot.tracker.safe_values()}
                    await slot.shm.seed(slot.layout.pack(seed))
            except SegmentError as exc:
                self.lose(slot, exc)

    # -- quality and freshness ----------------------------------------------------------------------------

    async def set_to_ros(self, quality: Quality) -> None:
        """Every to_ros segment says `quality` (COMM_LOST, DEVICE_ERROR) until the next sample."""
        for slot in self.slots:
            if slot.segment.direction is Direction.TO_ROS and slot.shm is not None:
                slot.quality = quality
                await self.guard(slot, slot.shm.set_quality(quality))

    async def touch(self, state: Quality) -> None:
        """End of a cycle: STALE where a sample outlived stale_after; command segments follow the device's
        state; every segment the cycle left untouched gets a heartbeat (a publish or report carried one)."""
        await self.mark_stale(time.monotonic())
        for slot in self.slots:
            written, slot.written = slot.written, False
            if slot.shm is None:
                continue
            if slot.tracker is not None and slot.quality is not state:
                slot.quality = state
                await self.guard(slot, slot.shm.set_quality(state))
            elif not written:
                await self.guard(slot, slot.shm.heartbeat())

    async def watch_freshness(self) -> None:
        """Mark a to_ros segment STALE as soon as its sample outlives stale_after, even mid-cycle; sleeps until
        the earliest moment a GOOD sample could turn stale, so a healthy device costs one wake-up per stale_after."""
        limits = {s.name: self.device.stale_after(s) for s in self.device.segments if s.direction is Direction.TO_ROS}
        if not limits:
            return
        shortest = min(limits.values())
        while True:
            now = time.monotonic()
            due = [slot.last_good + limits[slot.segment.name] for slot in self.slots
                   if slot.quality is Quality.GOOD and slot.segment.name in limits]
            await asyncio.sleep(max(0.005, min(due) - now + 0.001) if due else shortest)
            await self.mark_stale(time.monotonic())

    async def mark_stale(self, now: float) -> None:
        """STALE on every GOOD to_ros segment whose newest sample is older than its stale_after."""
        for slot in self.slots:
            if (
                slot.shm is not None
                and slot.segment.direction is Direction.TO_ROS
                and slot.quality is Quality.GOOD
                and now - slot.last_good > self.device.stale_after(slot.segment)
            ):
                slot.quality = Quality.STALE
                await self.guard(slot, slot.shm.set_quality(Quality.STALE))

    # -- closing ------------------------------------------------------------------------------------------

    async def close_all(self, *, mark_lost: bool) -> None:
        """Close every segment (never unlink); with `mark_lost`, to_ros ones say COMM_LOST first (a stop)."""
        for slot in self.slots:
            if slot.shm is not None and mark_lost and slot.segment.direction is Direction.TO_ROS:
                await self.guard(slot, slot.shm.set_quality(Quality.COMM_LOST))
            if slot.shm is not None:
                slot.shm.close()
            slot.shm = None

    def close_now(self) -> None:
        """Close every segment at once, touching nothing (a reload replaces the task)."""
        for slot in self.slots:
            if slot.shm is not None:
                slot.shm.close()
                slot.shm = None


class Grid:
    """The fixed-period loop a device task cycles on: a late cycle skips the slots it missed, never drifts."""

    def __init__(self, period: float, stats: DeviceStats) -> None:
        self.period = period
        self._stats = stats
        self._stop = asyncio.Event()
        self._waker: asyncio.Future[None] | None = None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def request_stop(self) -> None:
        """Finish the current cycle, then return from run()."""
        self._stop.set()
        if self._waker is not None:
            _wake(self._waker)

    async def run(self, cycle: Callable[[float], Awaitable[None]]) -> None:
        """Call `cycle(next_due)` every period until a stop is requested (next_due: loop time of the next)."""
        loop = asyncio.get_running_loop()
        period = self.period
        due = loop.time()
        while not self._stop.is_set():
            await cycle(due + period)
            due += period
            now = loop.time()
            if due <= now:
                missed = math.floor((now - due) / period) + 1
                self._stats.overruns += missed
                due += missed * period
            await self._sleep(loop, due - now)

    async def _sleep(self, loop: asyncio.AbstractEventLoop, delay: float) -> None:
        """Until the next slot of the grid, or a stop request (a timer and a future: no task per cycle)."""
        waker: asyncio.Future[None] = loop.create_future()
        self._waker = waker
        timer = loop.call_later(delay, _wake, waker)
        try:
            await waker
        finally:
            timer.cancel()
            self._waker = None
