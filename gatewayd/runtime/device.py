"""One device's task: poll its to_ros segments, carry its to_device commands, keep quality honest."""

from __future__ import annotations

import asyncio
import math
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import structlog

from gatewayd.codecs.modbus import decode, encode, plan_reads, plan_writes
from gatewayd.errors import DeviceError, DeviceTimeout, GatewayError, SegmentError, TransportError
from gatewayd.model import Device, Direction, Quality, Result, Segment, ShmSettings, Value
from gatewayd.runtime.commands import CommandTracker
from gatewayd.runtime.link import BusLink, LinkDown
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.segment import Segment as ShmSegment

log = structlog.get_logger()

REOPEN_AFTER = 5.0  # seconds between attempts to open a segment that failed


@dataclass(slots=True)
class DeviceStats:
    """What `gatewayctl status` shows per device."""

    polls: int = 0
    errors: int = 0
    timeouts: int = 0
    device_errors: int = 0
    overruns: int = 0
    commands: int = 0
    refused: int = 0
    clamped: int = 0
    latency_ms: float = 0.0
    period_ms: float = 0.0
    last_error: str | None = None


@dataclass(slots=True)
class Slot:
    """A segment of this device: its model, layout, shm handle (None while it cannot be opened), state."""

    segment: Segment
    layout: Layout
    shm: ShmSegment | None = None
    error: str | None = None
    failed_at: float = 0.0
    quality: Quality = Quality.NOT_YET
    last_good: float = 0.0
    tracker: CommandTracker | None = None
    result: Result = Result.NONE
    fields: tuple[Any, ...] = field(default=())


class DeviceTask:
    """Owns one device's segments and runs its poll loop at a fixed period without drift."""

    def __init__(self, device: Device, link: BusLink, shm: ShmSettings) -> None:
        self.device = device
        self.link = link
        self.stats = DeviceStats()
        self.state = Quality.NOT_YET
        self._shm_settings = shm
        self._slots = [self._slot(s) for s in device.segments]
        to_ros_fields = [f for s in device.segments if s.direction is Direction.TO_ROS for f in s.fields]
        self._plan = plan_reads(to_ros_fields, max_gap=device.max_gap)
        self._generation = 0
        self._last_start = 0.0
        self.last_beat = time.monotonic()  # end of the last cycle, for the watchdog
        self._log = log.bind(device=device.name)

    def _slot(self, segment: Segment) -> Slot:
        tracker = CommandTracker(segment) if segment.direction is Direction.TO_DEVICE else None
        return Slot(segment=segment, layout=layout_of(segment), tracker=tracker)

    @property
    def slots(self) -> tuple[Slot, ...]:
        return tuple(self._slots)

    # -- segments -----------------------------------------------------------------------------------------

    def open_segments(self) -> None:
        """Create or attach every segment; a segment that fails is reported and retried, the rest carry on."""
        for slot in self._slots:
            self._open(slot)

    def _open(self, slot: Slot) -> None:
        handle = ShmSegment(slot.layout, slot.segment.direction, self._shm_settings)
        try:
            handle.open()
        except SegmentError as exc:
            if slot.error != str(exc):
                self._log.error("segment failed", segment=slot.segment.name, error=str(exc))
            slot.error, slot.failed_at = str(exc), time.monotonic()
            return
        if slot.error is not None:
            self._log.info("segment recovered", segment=slot.segment.name)
        slot.shm, slot.error = handle, None

    def adopt(self, old: DeviceTask) -> None:
        """Take over the open segments of the task this one replaces (same names and layouts only)."""
        by_name = {s.segment.name: s for s in old._slots}
        for slot in self._slots:
            prev = by_name.get(slot.segment.name)
            if prev and prev.shm is not None and prev.layout == slot.layout:
                slot.shm, prev.shm = prev.shm, None

    def _maintain(self) -> None:
        now = time.monotonic()
        for slot in self._slots:
            if slot.shm is not None:
                try:
                    if slot.shm.check():
                        self._log.warning("segment re-created", segment=slot.segment.name)
                        if slot.tracker is not None:
                            slot.tracker.rebaseline()  # a peer's fresh (zeroed) segment is not a command
                except SegmentError as exc:
                    self._log.error("segment lost", segment=slot.segment.name, error=str(exc))
                    slot.shm.close()
                    slot.shm, slot.error, slot.failed_at = None, str(exc), now
            elif now - slot.failed_at >= REOPEN_AFTER:
                self._open(slot)

    # -- the loop -----------------------------------------------------------------------------------------

    async def run(self) -> None:
        """Poll forever at `device.poll`, on a fixed grid: a late cycle skips missed slots, it never drifts."""
        loop = asyncio.get_running_loop()
        period = self.device.poll
        due = loop.time()
        with structlog.contextvars.bound_contextvars(device=self.device.name):
            watcher = asyncio.create_task(self._watch_freshness(), name=f"fresh:{self.device.name}")
            try:
                while True:
                    await self.cycle()
                    due += period
                    now = loop.time()
                    if due <= now:
                        missed = math.floor((now - due) / period) + 1
                        self.stats.overruns += missed
                        due += missed * period
                    await asyncio.sleep(due - now)
            finally:
                watcher.cancel()

    async def _watch_freshness(self) -> None:
        """Mark a to_ros segment STALE as soon as its sample outlives stale_after, even mid-request.

        A poll stuck in a slow request (a long timeout, a slow serial line) must not leave GOOD on data that
        is older than the map allows; this runs beside the poll loop on the same event loop.
        """
        limits = [self.device.stale_after(s) for s in self.device.segments if s.direction is Direction.TO_ROS]
        if not limits:
            return
        step = max(0.01, min(limits) / 4)
        while True:
            await asyncio.sleep(step)
            await self._mark_stale(time.monotonic())

    async def _mark_stale(self, now: float) -> None:
        for slot in self._slots:
            if (
                slot.shm is not None
                and slot.segment.direction is Direction.TO_ROS
                and slot.quality is Quality.GOOD
                and now - slot.last_good > self.device.stale_after(slot.segment)
            ):
                slot.quality = Quality.STALE
                await slot.shm.set_quality(Quality.STALE)

    async def cycle(self) -> None:
        """One poll: segments checked, link ensured, to_ros read and published, commands carried."""
        start = time.monotonic()
        if self._last_start:
            interval = (start - self._last_start) * 1000
            self.stats.period_ms = interval if not self.stats.polls else 0.9 * self.stats.period_ms + 0.1 * interval
        self._last_start = start
        self._maintain()
        try:
            await self.link.ensure()
            if self.link.generation != self._generation:
                await self._connected()
            poll_error: DeviceError | None = None
            try:
                await self._poll()
            except DeviceError as exc:  # commands still go out when only a read was refused
                poll_error = exc
            await self._commands()
            if poll_error is not None:
                raise poll_error
        except DeviceError as exc:
            self.stats.device_errors += 1
            await self._failed(Quality.DEVICE_ERROR, exc)
        except TransportError as exc:
            if isinstance(exc, DeviceTimeout):
                self.stats.timeouts += 1
            if not isinstance(exc, LinkDown) and (not isinstance(exc, DeviceTimeout) or not self.link.up):
                await self.link.lost(str(exc))
            await self._failed(Quality.COMM_LOST, exc)
        else:
            self._ok()
        finally:
            self.stats.polls += 1
            await self._touch()
        self.last_beat = time.monotonic()
        self.stats.latency_ms = (self.last_beat - start) * 1000

    def _ok(self) -> None:
        if self.state is not Quality.GOOD and self.state is not Quality.NOT_YET:
            self._log.info("device recovered", was=self.state.name)
        self.state = Quality.GOOD

    async def _failed(self, quality: Quality, exc: GatewayError) -> None:
        self.stats.errors += 1
        self.stats.last_error = str(exc)
        if self.state is not quality:
            self._log.error("device failed", quality=quality.name, error=str(exc))
        self.state = quality
        for slot in self._slots:
            if slot.segment.direction is Direction.TO_ROS and slot.shm is not None:
                slot.quality = quality
                await slot.shm.set_quality(quality)

    async def _touch(self) -> None:
        """Heartbeat every segment; a to_ros sample older than stale_after turns STALE; command segments follow
        the device's state."""
        await self._mark_stale(time.monotonic())
        for slot in self._slots:
            if slot.shm is None:
                continue
            if slot.tracker is not None and slot.quality is not self.state:
                # A command segment's quality is the state of the link its commands travel on.
                slot.quality = self.state
                await slot.shm.set_quality(self.state)
            else:
                await slot.shm.heartbeat()

    # -- device -> ROS ------------------------------------------------------------------------------------

    async def _poll(self) -> None:
        if not self._plan:
            return
        image = await self.link.driver.read(self.device.unit_id, self._plan, timeout=self.device.timeout)
        stamp = time.time_ns()
        now = time.monotonic()
        for slot in self._slots:
            if slot.segment.direction is not Direction.TO_ROS or slot.shm is None:
                continue
            try:
                values = {f.name: decode(f, image) for f in slot.segment.fields}
                data = slot.layout.pack(values)
            except (ValueError, OverflowError, struct.error) as exc:
                raise DeviceError(f"segment {slot.segment.name}: device sent a value that does not fit: {exc}") from exc
            await slot.shm.publish(data, Quality.GOOD, stamp)
            slot.quality, slot.last_good = Quality.GOOD, now

    # -- ROS -> device ------------------------------------------------------------------------------------

    async def _connected(self) -> None:
        """Fresh connection: safe values first (startup and comm-loss recovery), then replay level commands."""
        for slot in self._slots:
            if slot.tracker is None:
                continue
            safe = slot.tracker.safe_values()
            if safe:
                await self._write(slot, safe)
            replay = slot.tracker.replay_values()
            if replay:
                await self._write(slot, replay)
        self._generation = self.link.generation

    async def _commands(self) -> None:
        now = time.monotonic()
        for slot in self._slots:
            if slot.tracker is None or slot.shm is None:
                continue
            snap = await slot.shm.read()
            values = slot.layout.unpack(snap.data)
            decision = slot.tracker.observe(values, snap.writer_seq, now)
            if decision.fired:
                self._log.warning("deadman fired", segment=slot.segment.name, seq=decision.seq)
            if decision.writes:
                try:
                    slot.result = await self._write(slot, decision.writes)
                except TransportError:
                    await slot.shm.report(decision.seq, Result.DEVICE_ERROR, Quality.COMM_LOST)
                    raise
                if decision.fired:
                    slot.tracker.applied_safe(decision.writes)
                await slot.shm.report(decision.seq, slot.result, Quality.GOOD)
            elif decision.seq_advanced:
                slot.result = Result.APPLIED
                await slot.shm.report(decision.seq, Result.APPLIED, Quality.GOOD)

    async def _write(self, slot: Slot, values: Mapping[str, Value]) -> Result:
        """Encode, range-check and write these fields in as few requests as possible; the worst outcome."""
        assert slot.tracker is not None
        words: dict[Any, int] = {}
        worst = Result.APPLIED
        for name, value in values.items():
            enc = encode(slot.segment.field(name), value)
            if enc.result is Result.REFUSED:
                self.stats.refused += 1
                slot.tracker.forget(name)
                self._log.warning("command refused", segment=slot.segment.name, field=name, reason=enc.reason)
            else:
                if enc.result is Result.CLAMPED:
                    self.stats.clamped += 1
                words.update(enc.words)
            worst = max(worst, enc.result)
        if not words:
            return worst
        batch = plan_writes(words, write_fc=self.device.write_fc)
        try:
            await self.link.driver.write(self.device.unit_id, batch, timeout=self.device.timeout)
        except DeviceError as exc:
            self.stats.device_errors += 1
            self._log.error("command failed", segment=slot.segment.name, error=str(exc))
            return Result.DEVICE_ERROR
        self.stats.commands += 1
        return worst

    # -- stop ---------------------------------------------------------------------------------------------

    async def stop(self) -> None:
        """Write safe values (best effort, bounded by the driver's timeout), mark segments, close them."""
        if self.link.up:
            for slot in self._slots:
                if slot.tracker is None:
                    continue
                safe = slot.tracker.safe_values()
                if not safe:
                    continue
                try:
                    await self._write(slot, safe)
                except GatewayError as exc:
                    self._log.error("safe values not written at stop", segment=slot.segment.name, error=str(exc))
        for slot in self._slots:
            if slot.shm is not None:
                if slot.segment.direction is Direction.TO_ROS:
                    await slot.shm.set_quality(Quality.COMM_LOST)
                slot.shm.close()
                slot.shm = None

    def close_segments(self) -> None:
        """Close (never unlink) segments without touching the device (used when a reload replaces us)."""
        for slot in self._slots:
            if slot.shm is not None:
                slot.shm.close()
                slot.shm = None

    def status(self) -> dict[str, Any]:
        """A JSON-ready picture of this device for the control socket."""
        segs: dict[str, Any] = {}
        for slot in self._slots:
            entry: dict[str, Any] = {
                "direction": slot.segment.direction.value,
                "quality": slot.quality.name,
                "error": slot.error,
            }
            if slot.shm is not None:
                st = slot.shm.stats
                entry.update(lock_recoveries=st.lock_recoveries, overposts_fixed=st.overposts_fixed,
                             recreations=st.recreations)
            if slot.tracker is not None:
                entry.update(deadman=slot.tracker.deadman.value, writer_seq=slot.tracker.seq,
                             last_result=slot.result.name)
            segs[slot.segment.name] = entry
        s = self.stats
        return {
            "bus": self.device.bus,
            "state": self.state.name,
            "poll_ms": self.device.poll * 1000,
            "period_ms": round(s.period_ms, 2),
            "latency_ms": round(s.latency_ms, 2),
            "polls": s.polls,
            "errors": s.errors,
            "timeouts": s.timeouts,
            "device_errors": s.device_errors,
            "overruns": s.overruns,
            "commands": s.commands,
            "clamped": s.clamped,
            "refused": s.refused,
            "reconnects": self.link.stats.reconnects,
            "last_error": s.last_error,
            "segments": segs,
        }
