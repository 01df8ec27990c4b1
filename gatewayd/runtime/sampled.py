"""The task of a device that is not a register map: a serial BMS, CANopen drives, a raw-CAN charger.

Its driver (a `SampleDriver`, gatewayd/types.py) knows only its protocol: it produces named values and takes
named commands. This task owns the rest, exactly as `DeviceTask` does for register devices:

- Segments: opened, checked every cycle (a peer may unlink or truncate them), reopened after failure.
- device -> ROS: the driver calls `publish(values, stamp)` whenever it has a consistent set of values (a BMS
  reply, a PDO, a SYNC cycle's snapshot); every to_ros field whose `Point.key` is among them is updated, and
  each segment touched is packed and published at once, without waiting for the next poll. A segment whose
  semaphore is busy is published from a flusher task, latest values winning.
- Quality: GOOD on publish; STALE when a segment's newest sample outlives `stale_after` (checked by a watcher
  that sleeps until the earliest moment a sample could turn stale); COMM_LOST after three misses in a row
  (timeouts, bad frames), at once on a transport error or when the driver says so (heartbeat loss).
- ROS -> device: command segments are looked at every cycle by the same command path as register devices
  (gatewayd/runtime/outputs.py with its `DriverWire`: `CommandTracker` rules, range checks by
  gatewayd/codecs/limits.py, one refused field refuses the whole command); on deadman expiry or a lost command
  segment the safe values go out and `halt` is called.
- Start: the bus is opened (shared by the devices on it, with backoff), the driver started (boot, PDO
  configuration); after every (re)start, outputs are restored: constants, safe values, then the level commands
  of this run unless the deadman fired.
- Stop: at a cycle boundary; safe values, `halt("shutdown")`, `close()`, to_ros segments marked COMM_LOST.
"""

from __future__ import annotations

import asyncio
import struct
import time
from collections.abc import Mapping
from typing import Any

import structlog

from gatewayd.drivers.backoff import Backoff
from gatewayd.errors import DeviceError, DeviceTimeout, GatewayError, SegmentError, TransportError
from gatewayd.model import Bus, Device, Direction, Quality, ShmSettings, Value
from gatewayd.ratelog import RateLimitedLog
from gatewayd.runtime.commands import CommandTracker
from gatewayd.runtime.keeper import Grid, Observer, SegmentKeeper
from gatewayd.runtime.link import LinkDown, Reconnecting
from gatewayd.runtime.outputs import LOG_EVERY, DriverWire, Outputs
from gatewayd.runtime.scheduler import Scheduler
from gatewayd.runtime.slots import MISSES_FOR_COMM_LOST, DeviceStats, Slot, status_of
from gatewayd.shm.layout import layout_of
from gatewayd.types import SampleBus, SampleDriver

log = structlog.get_logger()

PACK_ERRORS = (ValueError, OverflowError, TypeError, struct.error)


class SampleLink(Reconnecting):
    """One non-register bus (a UART, a CAN interface) shared by its devices: opened on demand, backed off."""

    def __init__(self, bus: Bus, sample_bus: SampleBus) -> None:
        super().__init__(bus)
        self.driver = sample_bus
        self.arbiter = None

    @property
    def up(self) -> bool:
        """Whether the bus is open now."""
        return self.driver.up

    async def _open(self) -> None:
        await self.driver.open()

    async def _close(self) -> None:
        await self.driver.close()


class SampleDeviceTask:
    """Owns one non-register device's segments, its driver's lifecycle and its command segments."""

    def __init__(self, device: Device, link: SampleLink, shm: ShmSettings, timeout: float,
                 observer: Observer | None = None, scheduler: Scheduler | None = None) -> None:
        self.device = device
        self.observer = observer  # told of every to_ros update (gatewayd.shm.segment.Segment.observer)
        self.link = link
        self.stats = DeviceStats()
        self.state = Quality.NOT_YET
        self._timeout = device.timeout if device.timeout is not None else timeout
        self._slots: list[Slot] = []
        self._values: list[dict[str, Value]] = []
        self._routes: dict[str, list[tuple[int, str]]] = {}
        for index, segment in enumerate(device.segments):
            layout = layout_of(segment)
            tracker = CommandTracker(segment) if segment.direction is Direction.TO_DEVICE else None
            self._slots.append(Slot(segment=segment, layout=layout, tracker=tracker))
            self._values.append(layout.unpack(bytes(layout.size)))
            if tracker is None:
                for f in segment.fields:
                    if f.point is not None:
                        self._routes.setdefault(f.point.key, []).append((index, f.name))
        # A healthy cycle: the driver's exchange, a command per command segment and a start, each one timeout.
        writes = sum(1 for s in self._slots if s.tracker is not None)
        self.cycle_budget = device.poll + self._timeout * (4 + 2 * writes)
        self._driver: SampleDriver | None = None
        self._started = False
        self._restore = True
        self._backoff = Backoff(link.bus.backoff_min, link.bus.backoff_max)
        self._retry_at = 0.0
        self._misses = 0
        self._flushing: set[int] = set()
        self._background: set[asyncio.Task[None]] = set()
        self._pack_failed: set[int] = set()
        self._last_start = 0.0
        self.last_beat = time.monotonic()
        self._log = log.bind(device=device.name)
        self._limited = RateLimitedLog(self._log, LOG_EVERY)  # repeating command problems (outputs.py)
        self._segments = SegmentKeeper(device, self._slots, shm, observer, self._log)
        self._guard = self._segments.guard
        self._lose = self._segments.lose
        self._grid = Grid(device.poll, self.stats, scheduler)
        self._outputs = Outputs(self._slots, self.stats, DriverWire(lambda: self._driver), self._guard, self._log,
                                run=self._exchange, halt=self._halt)

    @property
    def slots(self) -> tuple[Slot, ...]:
        """This device's segments with their state."""
        return tuple(self._slots)

    # -- segments -----------------------------------------------------------------------------------------

    def open_segments(self) -> None:
        """Create or attach every segment; one that fails is reported and retried, the rest carry on."""
        self._segments.open_all()

    def adopt(self, old: SampleDeviceTask) -> None:
        """Take over the open segments (same layout) and, on the same bus, the command state of the task this
        one replaces on a reload; the driver itself starts afresh (its settings may have changed)."""
        by_name = self._segments.take_over(old._slots)
        if old.link is not self.link:
            return
        for slot in self._slots:
            prev = by_name.get(slot.segment.name)
            if slot.tracker is not None and prev is not None and prev.segment == slot.segment:
                slot.tracker, slot.result = prev.tracker, prev.result

    async def _maintain(self) -> None:
        await self._segments.maintain()

    # -- the Sink: what the driver calls, on the loop ----------------------------------------------------------

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None:
        """Update every to_ros field fed by these keys and publish each segment touched, now."""
        touched: list[int] = []
        routes = self._routes
        for key, value in values.items():
            route = routes.get(key)
            if route is None:
                continue
            for index, name in route:
                self._values[index][name] = value
                if index not in touched:
                    touched.append(index)
        if not touched:
            return
        stamp_ns = time.time_ns() if stamp is None else int(stamp * 1e9)
        now = time.monotonic()
        for index in touched:
            self._emit(index, stamp_ns, now)
        self._misses = 0
        if self.state is not Quality.GOOD:
            if self.state in (Quality.COMM_LOST, Quality.DEVICE_ERROR):
                self._log.info("device back", was=self.state.name)
                self._restore = True
            self.state = Quality.GOOD

    def _emit(self, index: int, stamp_ns: int, now: float) -> None:
        slot = self._slots[index]
        if slot.shm is None:
            return
        try:
            data = slot.layout.pack(self._values[index])
        except PACK_ERRORS as exc:
            if index not in self._pack_failed:
                self._pack_failed.add(index)
                self._log.error("device value does not fit the segment", segment=slot.segment.name, error=str(exc))
            self.stats.device_errors += 1
            return
        self._pack_failed.discard(index)
        try:
            if not slot.shm.try_publish(data, Quality.GOOD, stamp_ns):
                self._flush_later(index, stamp_ns)
        except SegmentError as exc:
            self._lose(slot, exc)
            return
        slot.quality, slot.last_good, slot.written = Quality.GOOD, now, True

    def _flush_later(self, index: int, stamp_ns: int) -> None:
        """The semaphore is busy (a reader holds it): publish from a task, with the latest values then."""
        if index in self._flushing:
            return
        self._flushing.add(index)

        async def flush() -> None:
            try:
                slot = self._slots[index]
                if slot.shm is not None:
                    await self._guard(slot, slot.shm.publish(slot.layout.pack(self._values[index]), Quality.GOOD,
                                                              stamp_ns))
            finally:
                self._flushing.discard(index)

        self._spawn(flush())

    def lost(self, quality: Quality, reason: str) -> None:
        """The driver says the device is gone (COMM_LOST) or in error (DEVICE_ERROR)."""
        self._spawn(self._failed(quality, reason))

    def _spawn(self, work: Any) -> None:
        task = asyncio.get_running_loop().create_task(work)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _failed(self, quality: Quality, reason: str) -> None:
        if self.state is not quality:
            self._log.error("device failed", quality=quality.name, error=reason)
            self._restore = True
        self.state = quality
        self.stats.last_error = reason
        await self._segments.set_to_ros(quality)

    # -- the loop -----------------------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Finish the current cycle, then return from run()."""
        self._grid.request_stop()

    async def run(self) -> None:
        """Cycle at `device.poll` on a fixed grid; a watcher marks samples STALE in between."""
        with structlog.contextvars.bound_contextvars(device=self.device.name):
            self._segments.start_freshness(self._grid.scheduler, slack=self.device.poll)
            try:
                await self._grid.run(lambda _due: self.cycle())
            finally:
                self._segments.stop_freshness()

    async def cycle(self) -> None:
        """One cycle: segments checked, driver started if needed, outputs restored if due, the driver's
        exchange, command segments looked at, untouched segments heartbeaten."""
        start = time.monotonic()
        if self._last_start:
            self.stats.period_ms = (start - self._last_start) * 1000
        self._last_start = start
        await self._maintain()
        online = await self._ensure_started()
        if online and self._restore:
            await self._exchange(self._restore_outputs())
        if self._started:
            await self._exchange(self._driver_cycle())
        await self._commands(online=self._started and self.state is not Quality.COMM_LOST)
        await self._touch()
        self.stats.polls += 1
        self.stats.latency_ms = (time.monotonic() - start) * 1000
        self.last_beat = time.monotonic()

    async def _ensure_started(self) -> bool:
        if self._started:
            return True
        now = time.monotonic()
        if now < self._retry_at:
            return False
        try:
            await self.link.ensure()
            if self._driver is None:
                self._driver = self.link.driver.attach(self.device)
            async with asyncio.timeout(self.cycle_budget):
                await self._driver.start(self)
        except (GatewayError, TimeoutError) as exc:
            reason = str(exc) or "start timed out"
            self.stats.errors += 1
            await self._failed(Quality.COMM_LOST, reason)
            self._retry_at = now + self._backoff.next_delay()
            if self._driver is not None and not isinstance(exc, LinkDown):
                await self._close_driver()
            return False
        self._backoff.reset()
        self._started = True
        self._restore = True
        self._log.info("device started")
        return True

    async def _driver_cycle(self) -> None:
        assert self._driver is not None
        async with asyncio.timeout(self.cycle_budget):
            await self._driver.cycle()

    async def _exchange(self, work: Any) -> None:
        """Run a driver exchange; sort what goes wrong into misses, losses and device errors."""
        try:
            await work
        except (DeviceTimeout, TimeoutError) as exc:  # FrameError is a DeviceTimeout: a miss too
            self.stats.timeouts += 1
            self.stats.errors += 1
            self._misses += 1
            self.stats.last_error = str(exc) or "timed out"
            if self._misses >= MISSES_FOR_COMM_LOST:
                await self._failed(Quality.COMM_LOST, self.stats.last_error)
        except TransportError as exc:
            self.stats.errors += 1
            await self._drop(str(exc))
        except DeviceError as exc:
            self.stats.errors += 1
            self.stats.device_errors += 1
            await self._failed(Quality.DEVICE_ERROR, str(exc))

    async def _drop(self, reason: str) -> None:
        """The device's transport failed: COMM_LOST, driver closed, started again with backoff."""
        await self._failed(Quality.COMM_LOST, reason)
        await self._close_driver()
        if not self.link.up:  # the bus itself failed (port gone, interface down): reopen it with backoff
            await self.link.lost(reason)
        self._retry_at = time.monotonic() + self._backoff.next_delay()

    async def _close_driver(self) -> None:
        driver, self._driver, self._started = self._driver, None, False
        if driver is not None:
            try:
                await driver.close()
            except GatewayError as exc:
                self._log.warning("driver close failed", error=str(exc))

    async def _touch(self) -> None:
        await self._segments.touch(self.state)

    # -- ROS -> device ------------------------------------------------------------------------------------

    async def _restore_outputs(self) -> None:
        await self._outputs.restore()
        self._restore = False

    def outputs_dropped(self, reason: str) -> None:
        """The driver says the device no longer holds what it was sent (a drive halted, faulted, rebooted or was
        re-enabled at zero): every level value is sent again at the writer's next advance, so APPLIED keeps
        meaning the device has it."""
        for slot in self._slots:
            if slot.tracker is not None:
                slot.tracker.invalidate()
        self._limited.info("device dropped its outputs; the next command is sent again", key="dropped",
                           reason=reason)

    async def _commands(self, *, online: bool) -> None:
        await self._outputs.look(online=online)

    async def _halt(self, reason: str) -> None:
        if self._driver is not None:
            await self._driver.halt(reason)

    # -- stop ---------------------------------------------------------------------------------------------

    async def stop(self) -> None:
        """Safe values, the protocol's halt, driver closed; to_ros segments COMM_LOST; segments closed.

        Called after run() returned at a cycle boundary. A failure is logged at ERROR: the device then keeps
        its last command (a CANopen drive still stops by itself when gatewayd's heartbeat ends)."""
        if self._started and self._driver is not None:
            if await self._outputs.stop_all("gatewayd stopping", self._timeout * 2):
                self._log.info("device halted")
            else:
                self._log.error("SAFE STOP NOT CONFIRMED at stop: the device keeps its last command")
        await self._close_driver()
        for task in list(self._background):
            task.cancel()
        await self._segments.close_all(mark_lost=True)

    async def failsafe(self) -> None:
        """After a crash of this task: safe values and the protocol's halt now, each step on its own; never
        raises. The driver is restarted (and the outputs restored from safe values) when the supervisor runs us
        again."""
        self._outputs.drop_commands()
        try:
            if (self._driver is not None and self._started
                    and not await self._outputs.stop_all("device task crashed", self._timeout * 2)):
                self._log.error("SAFE STOP NOT CONFIRMED after a crash")
        except Exception as exc:  # a crashed task's last act must not crash the supervisor too
            self._log.error("SAFE STOP NOT CONFIRMED after a crash", error=repr(exc))
        try:
            await self._close_driver()
        except Exception as exc:
            self._log.error("driver close failed after a crash", error=repr(exc))
        self._restore = True

    async def release(self, names: set[str]) -> None:
        """Safe values for these command segments, which a reload drops."""
        await self._outputs.stop_all("dropped by a reload", self._timeout * 2, names)

    def close_segments(self) -> None:
        """Close (never unlink) segments without touching the device (a reload replaces us)."""
        self._segments.close_now()

    def status(self) -> dict[str, Any]:
        """A JSON-ready picture of this device for the control socket, with the driver's own counters."""
        entry = status_of(self.device, self.state, self.stats, self._slots, self.link.stats.reconnects)
        if self._driver is not None:
            entry["driver"] = self._driver.status()
        return entry
