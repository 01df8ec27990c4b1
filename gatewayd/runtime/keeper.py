"""A device's segments as its task keeps them, whatever the device speaks: open, check, age, close.

The device task (runtime/device.py) holds one `SegmentKeeper` over its slots. It opens every segment (one that
fails is reported and retried every REOPEN_AFTER seconds; the rest carry on), checks them for a peer's unlink
or truncation (a re-created command segment gets a new baseline; a fresh one is seeded with the safe values),
contains segment errors (`guard`), marks to_ros segments STALE when a sample outlives `stale_after` (a
scheduler entry at the earliest moment one could), heartbeats what a cycle left untouched, and closes them.
`Grid` is the fixed-period loop the task cycles on.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

import structlog

from gatewayd.errors import SegmentError
from gatewayd.model import Device, Direction, Quality, ShmSettings, Value
from gatewayd.runtime.scheduler import Entry, Scheduler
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
        self._fresh: tuple[Scheduler, dict[str, float], float] | None = None
        self._fresh_entry: Entry | None = None
        self._marking: set[asyncio.Task[None]] = set()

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
        if slot.tracker is not None and handle.created:
            # A command segment this process created starts from its seed (maintain writes it unless a writer
            # was first): a writer's advance before the first look is then a command, not a baseline.
            seed = slot.layout.unpack(slot.layout.pack(self.seed_of(slot)))
            slot.tracker.fresh(seed, handle.writer_seq, time.monotonic())
        # A new handle's sidecar says NOT_YET: the next publish or touch writes the real quality.
        slot.shm, slot.error, slot.quality = handle, None, Quality.NOT_YET

    @staticmethod
    def seed_of(slot: Slot) -> dict[str, Value]:
        """What a fresh command segment starts out holding: the device's constants and safe values."""
        assert slot.tracker is not None
        return {**slot.tracker.constants(), **slot.tracker.safe_values()}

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
                # What the sidecar says, so freshness can turn it STALE if the new task never publishes.
                slot.quality, slot.last_good = prev.quality, prev.last_good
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
                # A re-creation is logged once, by the segment (segment_recreated).
                if check and slot.shm.check() and slot.tracker is not None:
                    slot.tracker.rebaseline()
                if slot.tracker is not None and slot.shm.created:
                    # A fresh command segment starts out holding the safe values the device gets first.
                    await slot.shm.seed(slot.layout.pack(self.seed_of(slot)))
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

    def start_freshness(self, scheduler: Scheduler, slack: float) -> None:
        """Mark a to_ros segment STALE as soon as its sample outlives stale_after, even mid-cycle (a read stuck
        in its timeout): one scheduler entry at the earliest moment a GOOD sample could turn stale, served up to
        `slack` (the device's poll period) late so that it rides along the device's own next poll slot."""
        limits = {s.name: self.device.stale_after(s) for s in self.device.segments if s.direction is Direction.TO_ROS}
        if not limits:
            return
        self._fresh = (scheduler, limits, slack)
        self._fresh_entry = scheduler.at(scheduler.time() + min(limits.values()), self._fresh_check, slack=slack)

    def stop_freshness(self) -> None:
        """The task stops: no more freshness checks."""
        if self._fresh_entry is not None:
            self._fresh_entry.cancel()
        self._fresh = self._fresh_entry = None

    def _fresh_check(self) -> None:
        if self._fresh is None:
            return
        scheduler, limits, slack = self._fresh
        now = time.monotonic()
        due = [slot.last_good + limits[slot.segment.name] for slot in self.slots
               if slot.quality is Quality.GOOD and slot.segment.name in limits]
        if any(d < now for d in due):  # rare (a stuck cycle): the marking takes the semaphores, so in a task
            task = asyncio.get_running_loop().create_task(self.mark_stale(now))
            self._marking.add(task)
            task.add_done_callback(self._marking.discard)
        later = [d for d in due if d >= now]
        wait = max(0.005, min(later) - now + 0.001) if later else min(limits.values())
        self._fresh_entry = scheduler.at(scheduler.time() + wait, self._fresh_check, slack=slack)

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
    """The fixed-period loop a device task cycles on: a late cycle skips the slots it missed, never drifts.

    Slots are multiples of the period on the loop's clock (the first cycle runs at once), so every device of
    one period, and every other slot of a device at twice that, wakes the loop at the same instant through
    the Gateway's one Scheduler. Not with `align=False`: devices sharing an arbitrated serial line keep the
    phase of their start, since aligned slots would phase-lock a fast device's polls onto a slow device's
    long transactions (each would then cost the fast one a slot)."""

    def __init__(self, period: float, stats: DeviceStats, scheduler: Scheduler | None = None, *,
                 align: bool = True) -> None:
        self.period = period
        self._stats = stats
        self._scheduler = scheduler
        self._align = align
        self._stop = asyncio.Event()
        self._waker: asyncio.Future[None] | None = None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def scheduler(self) -> Scheduler:
        """The scheduler this grid sleeps on (its own when the task was built without the Gateway's)."""
        if self._scheduler is None:
            self._scheduler = Scheduler()
        return self._scheduler

    def request_stop(self) -> None:
        """Finish the current cycle, then return from run()."""
        self._stop.set()
        if self._waker is not None:
            _wake(self._waker)

    async def run(self, cycle: Callable[[float], Awaitable[None]]) -> None:
        """Call `cycle(next_due)` every period until a stop is requested (next_due: loop time of the next)."""
        scheduler = self.scheduler
        period = self.period
        start = scheduler.time()
        due = math.floor(start / period) * period if self._align else start
        first = True
        while not self._stop.is_set():
            await cycle(due + period)
            due += period
            now = scheduler.time()
            if due <= now:
                missed = math.floor((now - due) / period) + 1
                if not first:  # the first slot after an aligned start may be short: not an overrun
                    self._stats.overruns += missed
                due += missed * period
            first = False
            await self._sleep(scheduler, due)

    async def _sleep(self, scheduler: Scheduler, due: float) -> None:
        """Until the slot at `due`, or a stop request."""
        waker = scheduler.sleep_until(due)
        self._waker = waker
        try:
            await waker
        finally:
            self._waker = None
