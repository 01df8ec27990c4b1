"""The health segment's writer: the daemon's status picture packed into the health segment every period.

One status walk and one pack per `gateway.health.period` (gatewayd/health.py lays the segment out and fills
it), written like any to_ros segment: the same SegmentKeeper opens it, checks it for a peer's unlink,
truncation or chmod, loses and reopens it (a name squatted in /dev/shm costs this segment, never the daemon)
and the Gateway's observer (the zenoh publisher) hears each sample. The writer never unlinks it; stopping marks
it COMM_LOST, so the nodes show every device STALE rather than the last picture as current.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import Any

import structlog

from gatewayd import health
from gatewayd.errors import SegmentError
from gatewayd.health import HealthPlan
from gatewayd.model import Device, Quality, ShmSettings
from gatewayd.runtime.keeper import Observer, SegmentKeeper
from gatewayd.runtime.scheduler import Scheduler
from gatewayd.runtime.slots import Slot
from gatewayd.shm.packing import PACK_ERRORS

log = structlog.get_logger()

Status = Callable[[], Mapping[str, Any]]


class HealthWriter:
    """Writes one map's health segment every period from `status` (Gateway.status), on the event loop."""

    def __init__(self, plan: HealthPlan, shm: ShmSettings, status: Status, observer: Observer | None = None,
                 scheduler: Scheduler | None = None) -> None:
        self.plan = plan
        self.shm = shm
        self.slot = Slot.of(plan.segment)
        self.writes = 0
        self._status = status
        self._scheduler = scheduler or Scheduler()
        self._log = log.bind(segment=plan.segment.name)
        # The keeper's device is the daemon itself: nothing of it but the name and the period is used.
        owner = Device("gatewayd", "", 0, plan.period, (plan.segment,))
        self._keeper = SegmentKeeper(owner, [self.slot], shm, observer, self._log)
        self._task: asyncio.Task[None] | None = None
        self._pack_failed = False

    @property
    def name(self) -> str:
        return self.plan.segment.name

    def start(self) -> None:
        """Open the segment (a failure is recorded on the slot and retried) and write it every period."""
        self._keeper.open_all()
        self._task = asyncio.get_running_loop().create_task(self._run(), name="health")

    async def _run(self) -> None:
        scheduler = self._scheduler
        due = scheduler.time()
        while True:
            await self.write()
            due += self.plan.period
            now = scheduler.time()
            if due <= now:  # a late write (a stalled loop) skips the slots it missed
                due = now + self.plan.period
            await scheduler.sleep_until(due)

    async def write(self) -> None:
        """One picture: the segment checked (reopened when due), the status packed and published."""
        await self._keeper.maintain()
        slot = self.slot
        if slot.shm is None:
            return
        try:
            data = slot.layout.pack(health.values(self.plan, self._status()))
        except PACK_ERRORS as exc:  # health.values bounds every value: a bug, reported once, not a crash
            if not self._pack_failed:
                self._log.error("health picture does not fit its segment", error=str(exc))
            self._pack_failed = True
            return
        self._pack_failed = False
        try:
            if not slot.shm.try_publish(data, Quality.GOOD):
                await self._keeper.guard(slot, slot.shm.publish(data, Quality.GOOD))
        except SegmentError as exc:
            self._keeper.lose(slot, exc)
            return
        slot.quality = Quality.GOOD
        self.writes += 1

    async def stop(self, *, mark_lost: bool = True) -> None:
        """No more writes; the segment says COMM_LOST (unless `mark_lost` is False: a reload's writer follows)
        and is closed, never unlinked."""
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        if mark_lost:
            await self._keeper.close_all(mark_lost=True)
        else:
            self._keeper.close_now()

    def status(self) -> dict[str, Any]:
        """The writer for `gatewayctl status`."""
        st = self.slot.counters
        return {"segment": self.name, "period_s": self.plan.period, "writes": self.writes, "error": self.slot.error,
                "failures": self.slot.failures, "recreations": st.recreations, "lock_recoveries": st.lock_recoveries}
