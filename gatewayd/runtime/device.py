"""One device's task, whatever it speaks: its segments, its driver's lifecycle, its quality and its commands.

The driver (a `SampleDriver`, gatewayd/types.py; a register device's is gatewayd/runtime/registers.py) knows
only its protocol: it produces named values and takes named commands. This task owns the rest:

- A cycle runs on a fixed grid of `device.poll` (gatewayd/runtime/keeper.py `Grid`, on the Gateway's one
  Scheduler): segments checked (a peer may unlink or truncate them), the driver started if it is not, the
  outputs restored if due, the driver's cycle, the command segments looked at, untouched segments heartbeaten.
- device -> ROS: the driver calls `publish(values)` (by point key) or `publish_segment(segment, values)` (by
  field name) whenever it has a consistent set of values (a register read plan, a BMS reply, a PDO); every
  segment touched is packed and published at once. A segment whose semaphore is busy is published from a
  flusher task, latest values winning.
- Quality, one state machine for every device: GOOD on publish; STALE when a segment's newest sample outlives
  `stale_after` (a Scheduler entry at the earliest moment one could); a miss (timeout, corrupt reply) only ages
  the data, from the second miss in a row the device is backed off on its own (so a dead unit costs the other
  devices of a shared bus at most one timeout per backoff step), COMM_LOST after MISSES_FOR_COMM_LOST in a row,
  at once on a transport error or when the driver says so; DEVICE_ERROR when the device answers with an error
  (its commands still go out).
- ROS -> device (gatewayd/runtime/outputs.py): looked at every cycle, even while the device is unreachable, so
  the deadman keeps time. After startup and after every loss of contact the outputs are restored: constants,
  safe values, then the level commands of this run unless the deadman fired.
- The bus (`BusLink`): opened on demand, shared, backed off. A bus that reconnects in place (Modbus) is re-made
  between two polls under the running driver; any other bus failure closes the driver, which is started again
  (with its own backoff) once the bus is back.
- Stop: at a cycle boundary; safe values and the protocol's halt, driver closed, to_ros segments COMM_LOST.
"""

from __future__ import annotations

import asyncio
import struct
import time
from collections.abc import Awaitable, Coroutine, Mapping
from typing import Any

import structlog

from gatewayd.codecs.modbus import plan_reads
from gatewayd.drivers.backoff import Backoff
from gatewayd.errors import DeviceError, DeviceTimeout, GatewayError, LinkDown, SegmentError, TransportError
from gatewayd.model import Device, Direction, Quality, ShmSettings, Value
from gatewayd.ratelog import RateLimitedLog
from gatewayd.runtime.keeper import Grid, Observer, SegmentKeeper
from gatewayd.runtime.link import BusLink
from gatewayd.runtime.outputs import LOG_EVERY, DriverWire, Outputs
from gatewayd.runtime.registers import arbitrated, register_fields
from gatewayd.runtime.scheduler import Scheduler
from gatewayd.runtime.slots import MISSES_FOR_COMM_LOST, DeviceStats, Slot, status_of
from gatewayd.types import SampleDriver

log = structlog.get_logger()

PACK_ERRORS = (ValueError, OverflowError, TypeError, struct.error)


class DeviceTask:
    """Owns one device's segments, its driver's lifecycle and its command segments; the driver's Sink."""

    def __init__(self, device: Device, link: BusLink, shm: ShmSettings, timeout: float,
                 observer: Observer | None = None, scheduler: Scheduler | None = None) -> None:
        self.device = device
        self.link = link
        self.stats = DeviceStats()
        self.state = Quality.NOT_YET
        self._timeout = device.timeout if device.timeout is not None else timeout
        self._slots: list[Slot] = []
        self._values: list[dict[str, Value]] = []
        self._index: dict[str, int] = {}
        self._routes: dict[str, list[tuple[int, str]]] = {}
        for index, segment in enumerate(device.segments):
            slot = Slot.of(segment)
            self._slots.append(slot)
            values = slot.layout.unpack(bytes(slot.layout.size))
            if segment.direction is Direction.TO_ROS:  # constants of a to_ros segment (JointState's names)
                values.update({f.name: f.constant for f in segment.fields if f.constant is not None})
            self._values.append(values)
            self._index[segment.name] = index
            if segment.direction is Direction.TO_ROS:
                for f in segment.fields:
                    if f.point is not None:
                        self._routes.setdefault(f.point.key, []).append((index, f.name))
        # The longest a healthy cycle can take: every request of a register read plan (at least a start and an
        # exchange), two per command segment and two more, each one timeout.
        requests = len(plan_reads(register_fields(device), max_gap=device.max_gap))
        writes = sum(1 for s in self._slots if s.tracker is not None)
        self.cycle_budget = device.poll + self._timeout * (max(requests, 2) + 2 * writes + 2)
        self.deadline = 0.0  # when this device's next poll is due (the Sink's: orders turns on a shared line)
        self._in_place = link.driver.reconnects_in_place
        self._driver: SampleDriver | None = None
        self._started = False
        self._restore = True  # outputs to restore at the next contact: startup, or after a loss
        self._backoff = Backoff(link.bus.backoff_min, link.bus.backoff_max)
        self._retry_at = 0.0
        self._misses = 0  # consecutive timeouts / corrupt replies
        self._cycling = False  # inside cycle(): a device heard ends its misses only if nothing else missed
        self._heard_in_cycle = False
        self._missed_in_cycle = False
        self._flushing: set[int] = set()
        self._background: set[asyncio.Task[None]] = set()
        self._pack_failed: set[int] = set()
        self._last_start = 0.0
        self.last_beat = time.monotonic()  # end of the last cycle, for the watchdog
        self._log = log.bind(device=device.name)
        self._limited = RateLimitedLog(self._log, LOG_EVERY)
        self._segments = SegmentKeeper(device, self._slots, shm, observer, self._log)
        self._guard = self._segments.guard
        self._lose = self._segments.lose
        self._grid = Grid(device.poll, self.stats, scheduler, align=not arbitrated(link.bus))
        self._outputs = Outputs(self._slots, self.stats, DriverWire(lambda: self._driver), self._guard, self._log,
                                run=self._exchange, halt=self._halt)

    @property
    def slots(self) -> tuple[Slot, ...]:
        """This device's segments with their state (the gateway's status and degraded check read them)."""
        return tuple(self._slots)

    # -- segments -----------------------------------------------------------------------------------------

    def open_segments(self) -> None:
        """Create or attach every segment; one that fails is reported and retried, the rest carry on."""
        self._segments.open_all()

    def adopt(self, old: DeviceTask) -> None:
        """Take over what the task this one replaces on a reload holds: open segments with the same layout and,
        where the segment and the bus are unchanged, its command state; when all of it carried over, also
        whether a restore is due (so a reload neither re-sends safe values nor forgets a standing command). The
        driver itself starts afresh (its settings may have changed); one that boots its device restores it."""
        by_name = self._segments.take_over(old._slots)
        if old.link is not self.link:
            return
        carried = True
        for slot in self._slots:
            prev = by_name.get(slot.segment.name)
            if slot.tracker is None:
                continue
            if prev is not None and prev.segment == slot.segment and prev.tracker is not None:
                slot.tracker, slot.result = prev.tracker, prev.result
            else:
                carried = False
        if carried:
            self._restore = old._restore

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
        if touched:
            stamp_ns = time.time_ns() if stamp is None else int(stamp * 1e9)
            now = time.monotonic()
            for index in touched:
                self._emit(index, stamp_ns, now)
        self._heard()

    def publish_segment(self, segment: str, values: Mapping[str, Value], stamp: float | None = None) -> None:
        """One whole to_ros segment by field name, published now."""
        index = self._index[segment]
        # The driver hands over a dict made for this sample (registers.py): kept as is, not copied every poll.
        self._values[index] = values if isinstance(values, dict) else dict(values)
        self._emit(index, time.time_ns() if stamp is None else int(stamp * 1e9), time.monotonic())
        self._heard()

    def _heard(self) -> None:
        """The device answered: GOOD now; its misses end now between cycles (an event-driven device), or at the
        end of a cycle in which nothing else missed (a unit that answers reads but not writes keeps missing)."""
        if self.state is not Quality.GOOD:
            if self.state is not Quality.NOT_YET:
                self._log.info("device recovered", was=self.state.name)
            self.state = Quality.GOOD
        if self._cycling:
            self._heard_in_cycle = True
        else:
            self._clear_misses()

    def _clear_misses(self) -> None:
        if self._misses:
            self._misses = 0
            self._backoff.reset()
            if self._started:  # a miss backoff ends with the device heard
                self._retry_at = 0.0

    def _emit(self, index: int, stamp_ns: int, now: float) -> None:
        slot = self._slots[index]
        if slot.shm is None:
            return
        try:
            data = slot.layout.pack(self._values[index])
        except PACK_ERRORS as exc:  # the device sent a value its field cannot hold: this segment ages, STALE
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
                    try:
                        data = slot.layout.pack(self._values[index])
                    except PACK_ERRORS:  # logged and counted by the publish that stored these values
                        return
                    await self._guard(slot, slot.shm.publish(data, Quality.GOOD, stamp_ns))
            finally:
                self._flushing.discard(index)

        self._spawn(flush())

    def lost(self, quality: Quality, reason: str) -> None:
        """The driver says the device is gone (COMM_LOST) or in error (DEVICE_ERROR)."""
        self._spawn(self._failed(quality, reason))

    def outputs_dropped(self, reason: str) -> None:
        """The driver says the device no longer holds what it was sent (a drive halted, faulted, rebooted or was
        re-enabled at zero): every level value is sent again at the writer's next advance, so APPLIED keeps
        meaning the device has it."""
        for slot in self._slots:
            if slot.tracker is not None:
                slot.tracker.invalidate()
        self._limited.info("device dropped its outputs; the next command is sent again", key="dropped",
                           reason=reason)

    def restore_outputs(self, reason: str) -> None:
        """The driver says the device dropped its outputs and settings by itself (an I/O module's watchdog
        expired): restore them at the next cycle, exactly as after a loss of contact."""
        self._log.warning("device dropped its outputs; restoring them", reason=reason)
        self._restore = True

    def _spawn(self, work: Coroutine[Any, Any, None]) -> None:
        task = asyncio.get_running_loop().create_task(work)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _failed(self, quality: Quality, reason: str) -> None:
        if self.state is not quality:
            self._log.error("device failed", quality=quality.name, error=reason)
        if quality is Quality.COMM_LOST:
            self._restore = True  # what the device holds from us is unknown from now on
        self.state = quality
        self.stats.last_error = reason
        await self._segments.set_to_ros(quality)

    # -- the loop -----------------------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Finish the current cycle, then return from run() (a cycle is never cut in the middle)."""
        self._grid.request_stop()

    async def run(self) -> None:
        """Cycle at `device.poll` on a fixed grid: a late cycle skips missed slots, it never drifts."""
        with structlog.contextvars.bound_contextvars(device=self.device.name):
            self._segments.start_freshness(self._grid.scheduler, slack=self.device.poll)
            try:
                await self._grid.run(lambda due: self.cycle(deadline=due))
            finally:
                self._segments.stop_freshness()

    async def cycle(self, deadline: float | None = None) -> None:
        """One cycle: segments checked, driver started if needed, outputs restored if due, the driver's cycle,
        command segments looked at, untouched segments heartbeaten. `deadline` (loop time): when the next poll
        is due."""
        start = time.monotonic()
        if self._last_start:
            interval = (start - self._last_start) * 1000
            self.stats.period_ms = interval if self.stats.polls < 2 else 0.9 * self.stats.period_ms + 0.1 * interval
        self._last_start = start
        await self._segments.maintain()
        self.deadline = deadline if deadline is not None else start + self.device.poll
        self._cycling, self._heard_in_cycle, self._missed_in_cycle = True, False, False
        try:
            await self._cycle(start)
        finally:
            self._cycling = False
        if self._heard_in_cycle and not self._missed_in_cycle:
            self._clear_misses()
        await self._segments.touch(self.state)
        self.stats.polls += 1
        self.last_beat = time.monotonic()
        self.stats.observe_latency((self.last_beat - start) * 1000)

    async def _cycle(self, start: float) -> None:
        if not self._started:
            online = await self._ensure_started()
        elif start < self._retry_at:
            # Backed off after a second miss in a row: nothing goes to the device in this slot. Before COMM_LOST
            # that is not an error: the data ages (STALE if it lasts). The commands are looked at offline, so
            # the deadman keeps time (a stop it owes goes out at the next look that reaches the device).
            online = False
        elif self._in_place:  # a connection dropped since the last poll is re-made now, before anything is sent
            online = await self._exchange(self.link.ensure())
        else:
            online = True
        # Restored before the cycle's reads, so that a read right after shows what the restore did (an I/O
        # module's "watchdog expired" bit clears; set again later, it asks for the next restore). A request/
        # response master's first exchange after a loss is the restore itself; a device its driver reports lost
        # is restored once it is heard again, not while it is silent: after the cycle that heard it.
        if online and self._restore and (self._in_place or self.state is not Quality.COMM_LOST):
            online = await self._exchange(self._restore_outputs())
        if online:
            online = await self._exchange(self._driver_cycle())
        if online and self._restore and not self._in_place and self.state is Quality.GOOD:
            online = await self._exchange(self._restore_outputs())
        await self._outputs.look(online=online and self._started and self.state is not Quality.COMM_LOST)

    async def _ensure_started(self) -> bool:
        now = time.monotonic()
        if now < self._retry_at:
            return False
        try:
            await self.link.ensure()
            await self._start_driver()
        except LinkDown as exc:  # the bus is down and backing off: its backoff says when to try again
            await self._failed(Quality.COMM_LOST, str(exc))
            return False
        except (GatewayError, TimeoutError) as exc:
            self.stats.errors += 1
            await self._failed(Quality.COMM_LOST, str(exc) or "start timed out")
            self._retry_at = now + self._backoff.next_delay()
            await self._close_driver()
            return False
        self._backoff.reset()
        self._started = True
        if not self._in_place:  # a boot or a handshake: the device may hold none of our outputs now
            self._restore = True
            self._log.info("device started")
        return True

    async def _start_driver(self) -> None:
        if self._driver is None:
            self._driver = self.link.driver.attach(self.device)
        async with asyncio.timeout(self.cycle_budget):
            await self._driver.start(self)

    async def _driver_cycle(self) -> None:
        assert self._driver is not None
        if self._in_place:  # each request is bounded by its own timeout
            await self._driver.cycle()
            return
        async with asyncio.timeout(self.cycle_budget):
            await self._driver.cycle()

    async def _exchange(self, work: Awaitable[None]) -> bool:
        """Run a driver exchange; sort what goes wrong into misses, losses and device errors. False when the
        device was not reached (nothing more should go to it this cycle)."""
        try:
            await work
        except (DeviceTimeout, TimeoutError) as exc:  # FrameError is a DeviceTimeout: a miss too
            self.stats.timeouts += 1
            self.stats.errors += 1
            self._misses += 1
            self.stats.last_error = str(exc) or "timed out"
            self._missed_in_cycle = True
            if self._misses > 1:  # a lone miss is retried at the next poll; from the second on, back off
                self._retry_at = time.monotonic() + self._backoff.next_delay()
            if self._misses >= MISSES_FOR_COMM_LOST or self.state is not Quality.GOOD:
                await self._failed(Quality.COMM_LOST, self.stats.last_error)
            return False
        except LinkDown as exc:  # a shared connection that another device's request lost, backing off
            await self._failed(Quality.COMM_LOST, str(exc))
            return False
        except TransportError as exc:
            self.stats.errors += 1
            await self._drop(str(exc))
            return False
        except DeviceError as exc:
            self.stats.errors += 1
            self.stats.device_errors += 1
            await self._failed(Quality.DEVICE_ERROR, str(exc))
        return True

    async def _drop(self, reason: str) -> None:
        """The device's transport failed: COMM_LOST; a connection that reconnects in place is dropped and re-made
        with the bus's backoff; any other driver is closed and started again with the device's."""
        await self._failed(Quality.COMM_LOST, reason)
        if self._in_place:
            await self.link.lost(reason)
            return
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

    # -- ROS -> device ------------------------------------------------------------------------------------

    async def _restore_outputs(self) -> None:
        await self._outputs.restore()
        self._restore = False

    async def _halt(self, reason: str) -> None:
        if self._driver is not None:
            await self._driver.halt(reason)

    # -- stop ---------------------------------------------------------------------------------------------

    async def stop(self) -> None:
        """Safe values and the protocol's halt (a connection that reconnects in place is re-made for them, at
        once), driver closed, to_ros segments COMM_LOST, segments closed.

        Called after run() returned at a cycle boundary. A failure is logged at ERROR: the device then keeps
        its last command (a CANopen drive still stops by itself when gatewayd's heartbeat ends)."""
        names = [s.segment.name for s in self._slots if s.tracker is not None and s.tracker.safe_values()]
        force = self._in_place and bool(names)  # reachable now, whatever the backoff says: the last chance
        if self._started or force:
            try:
                if force:
                    async with asyncio.timeout(self._timeout * 2):
                        await self.link.ensure(force=True)
                        if not self._started:
                            await self._start_driver()
                            self._started = True
                confirmed = await self._outputs.stop_all("gatewayd stopping", self._timeout * 2)
            except (GatewayError, TimeoutError) as exc:
                self._log.error("SAFE VALUES NOT WRITTEN at stop: the device keeps its last command",
                                error=str(exc) or "timed out")
            else:
                if not confirmed:
                    self._log.error("SAFE VALUES NOT WRITTEN at stop: the device keeps its last command")
                elif names:
                    self._log.info("safe values written", segments=names)
        await self._close_driver()
        for task in list(self._background):
            task.cancel()
        await self._segments.close_all(mark_lost=True)

    async def failsafe(self) -> None:
        """After a crash of this task: safe values and the protocol's halt now, each step on its own; never
        raises. The driver is started again (and the outputs restored from safe values) when the supervisor runs
        us again."""
        self._outputs.drop_commands()
        try:
            if (self._driver is not None and self._started
                    and not await self._outputs.stop_all("device task crashed", self._timeout * 2)):
                self._log.error("SAFE VALUES NOT WRITTEN after a crash")
        except Exception as exc:  # a crashed task's last act must not crash the supervisor too
            self._log.error("SAFE VALUES NOT WRITTEN after a crash", error=repr(exc))
        try:
            await self._close_driver()
        except Exception as exc:
            self._log.error("driver close failed after a crash", error=repr(exc))
        self._restore = True

    async def release(self, names: set[str]) -> None:
        """Safe values for these command segments, which a reload drops."""
        if not await self._outputs.stop_all("dropped by a reload", self._timeout * 2, names):
            self._log.error("SAFE VALUES NOT WRITTEN for segments the new map drops", segments=sorted(names))

    def close_segments(self) -> None:
        """Close (never unlink) segments without touching the device (a reload replaces us)."""
        self._segments.close_now()

    def status(self) -> dict[str, Any]:
        """A JSON-ready picture of this device for the control socket, with the driver's own counters."""
        entry = status_of(self.device, self.state, self.stats, self._slots, self.link.stats.reconnects)
        if self._driver is not None:
            entry["driver"] = self._driver.status()
        return entry
