"""One device's task: poll its to_ros segments, carry its to_device commands, keep quality honest.

A cycle runs on a fixed grid of `device.poll`. Each cycle: segments are checked (a peer may have unlinked or
truncated them), the bus link is ensured, outputs are restored after a loss of contact (safe values first,
then the level commands of this run unless the deadman fired), to_ros segments are read and published, and
to_device segments are looked at and their commands written. Command segments are looked at even while the
device is unreachable, so the deadman keeps time. A unit that times out is backed off on its own, so it costs
the other devices of a shared bus at most one timeout per backoff step. The ROS -> device half (restore,
commands, writes) is gatewayd/runtime/outputs.py.
"""

from __future__ import annotations

import asyncio
import struct
import time
from collections.abc import Mapping, Sequence
from typing import Any

import structlog

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest, plan_reads
from gatewayd.drivers.backoff import Backoff
from gatewayd.errors import DeviceError, DeviceTimeout, GatewayError, TransportError
from gatewayd.model import Device, Direction, Quality, Result, ShmSettings, Table, Value
from gatewayd.runtime.keeper import Grid, Observer, SegmentKeeper
from gatewayd.runtime.link import BusLink, LinkDown
from gatewayd.runtime.outputs import Outputs, RegisterWire
from gatewayd.runtime.scheduler import Scheduler
from gatewayd.runtime.slots import MISSES_FOR_COMM_LOST, DeviceStats, Slot, status_of

log = structlog.get_logger()




class DeviceTask:
    """Owns one device's segments and runs its poll loop at a fixed period without drift."""

    def __init__(self, device: Device, link: BusLink, shm: ShmSettings, timeout: float,
                 observer: Observer | None = None, scheduler: Scheduler | None = None) -> None:
        self.device = device
        self.observer = observer  # told of every to_ros update (gatewayd.shm.segment.Segment.observer)
        self.link = link
        self.stats = DeviceStats()
        self.state = Quality.NOT_YET
        self._slots = [Slot.of(s) for s in device.segments]
        to_ros_fields = [f for s in device.segments if s.direction is Direction.TO_ROS for f in s.fields]
        self._plan = plan_reads(to_ros_fields, max_gap=device.max_gap)
        self._timeout = device.timeout if device.timeout is not None else timeout
        writes = sum(1 for s in self._slots if s.tracker is not None)
        # The longest a healthy cycle can take: every request of the plan and two per command segment timing out.
        self.cycle_budget = device.poll + self._timeout * (len(self._plan) + 2 * writes + 2)
        self._restore = True  # safe values (and replay) due at the next contact: startup, or after a loss
        self._backoff = Backoff(link.bus.backoff_min, link.bus.backoff_max)
        self._retry_at = 0.0
        self._timeout_error = ""
        self._misses = 0  # consecutive timeouts / corrupt replies
        self._looked = False  # whether this cycle already looked at the command segments
        self._deadline = 0.0  # when this device's next poll is due (orders turns on a shared line)
        self._last_start = 0.0
        self.last_beat = time.monotonic()  # end of the last cycle, for the watchdog
        self._log = log.bind(device=device.name)
        self._restorers = {s.name: tuple(f.name for f in s.fields if f.restores_outputs)
                           for s in device.segments if any(f.restores_outputs for f in s.fields)}
        self._restorer_seen: dict[tuple[str, str], bool] = {}
        self._segments = SegmentKeeper(device, self._slots, shm, observer, self._log)
        self._guard = self._segments.guard
        self._grid = Grid(device.poll, self.stats, scheduler, align=link.arbiter is None)
        self._outputs = Outputs(self._slots, self.stats, RegisterWire(device, self._send), self._guard, self._log)

    @property
    def slots(self) -> tuple[Slot, ...]:
        """This device's segments with their state (the gateway's status and degraded check read them)."""
        return tuple(self._slots)

    # -- segments -----------------------------------------------------------------------------------------

    def open_segments(self) -> None:
        """Create or attach every segment; a segment that fails is reported and retried, the rest carry on."""
        self._segments.open_all()

    def adopt(self, old: DeviceTask) -> None:
        """Take over what the task this one replaces holds: open segments with the same layout and, where the
        segment and the link are unchanged, its command state (so a reload neither re-sends safe values nor
        forgets a standing command)."""
        same_link = old.link is self.link
        by_name = self._segments.take_over(old._slots)
        carried = True
        for slot in self._slots:
            prev = by_name.get(slot.segment.name)
            if slot.tracker is None:
                continue
            if same_link and prev is not None and prev.segment == slot.segment and prev.tracker is not None:
                slot.tracker, slot.result = prev.tracker, prev.result
            else:
                carried = False
        if same_link and carried:
            self._restore = old._restore

    async def _maintain(self) -> None:
        await self._segments.maintain()

    # -- the loop -----------------------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Finish the current cycle, then return from run() (a cycle is never cut in the middle)."""
        self._grid.request_stop()

    async def run(self) -> None:
        """Poll at `device.poll` on a fixed grid: a late cycle skips missed slots, it never drifts."""
        with structlog.contextvars.bound_contextvars(device=self.device.name):
            self._segments.start_freshness(self._grid.scheduler, slack=self.device.poll)
            try:
                await self._grid.run(lambda due: self.cycle(deadline=due))
            finally:
                self._segments.stop_freshness()

    async def cycle(self, deadline: float | None = None) -> None:
        """One poll: segments checked, link ensured, outputs restored if due, to_ros published, commands carried.

        `deadline` (loop time) is when the next poll is due: on a shared serial line it orders the turns."""
        start = time.monotonic()
        if self._last_start:
            interval = (start - self._last_start) * 1000
            self.stats.period_ms = interval if self.stats.polls < 2 else 0.9 * self.stats.period_ms + 0.1 * interval
        self._last_start = start
        await self._maintain()
        self._looked = False
        self._deadline = deadline if deadline is not None else start + self.device.poll
        if start < self._retry_at and self._misses < MISSES_FOR_COMM_LOST and self.state is Quality.GOOD:
            # Backed off after a second miss in a row: skip this slot; the data ages (and turns STALE if it lasts), the
            # commands wait for the next look. Not an error, not a loss of contact.
            self.stats.polls += 1
            await self._touch()
            self.last_beat = time.monotonic()
            return
        try:
            if start < self._retry_at:
                raise LinkDown(f"{self._timeout_error}; retrying in {self._retry_at - start:.2f}s")
            poll_error = await self._exchange()
            if poll_error is not None:
                raise poll_error
        except DeviceError as exc:
            self.stats.device_errors += 1
            await self._failed(Quality.DEVICE_ERROR, exc)
        except TransportError as exc:
            await self._lost_contact(exc)
            if not self._looked:  # the command segments still get their look: the deadman keeps time
                await self._commands(online=False)
        else:
            self._ok()
        finally:
            self.stats.polls += 1
            await self._touch()
        self.last_beat = time.monotonic()
        self.stats.latency_ms = (self.last_beat - start) * 1000

    async def _exchange(self) -> DeviceError | None:
        """The bus part of a cycle: link, restore, poll, commands; a refused read is returned, not raised,
        so that the commands still go out."""
        await self.link.ensure()
        if self._restore:
            await self._restore_outputs()
        poll_error: DeviceError | None = None
        try:
            await self._poll()
        except DeviceError as exc:
            poll_error = exc
        self._looked = True
        await self._commands(online=True)
        return poll_error

    async def _read(self, plan: Sequence[ReadRequest]) -> RegisterImage:
        """The read plan; on a shared serial line one earliest-deadline-first turn per transaction, so a slow
        device's long reads never hold the line for a whole cycle while a fast device waits."""
        driver, unit, arbiter = self.link.driver, self.device.unit_id, self.link.arbiter
        if arbiter is None:
            return await driver.read(unit, plan, timeout=self._timeout)
        image: dict[tuple[Table, int], int] = {}
        for request in plan:
            async with arbiter.turn(self._deadline):
                image.update(await driver.read(unit, (request,), timeout=self._timeout))
        return image

    async def _send(self, batch: Sequence[WriteRequest]) -> None:
        driver, unit, arbiter = self.link.driver, self.device.unit_id, self.link.arbiter
        if arbiter is None:
            await driver.write(unit, batch, timeout=self._timeout)
            return
        for request in batch:
            async with arbiter.turn(self._deadline):
                await driver.write(unit, (request,), timeout=self._timeout)

    async def _lost_contact(self, exc: TransportError) -> None:
        if isinstance(exc, DeviceTimeout):
            # This unit did not answer (or its answer was corrupt): back it off on its own; the link itself
            # may be fine for the others. A single miss is not a loss of contact: the data ages (and turns
            # STALE), but COMM_LOST, and the safe values on recovery, come after MISSES_FOR_COMM_LOST in a row.
            self.stats.timeouts += 1
            self._misses += 1
            self._timeout_error = str(exc)
            if self._misses > 1:  # a lone miss is retried at the next poll; from the second on, back off
                self._retry_at = time.monotonic() + self._backoff.next_delay()
            if self._misses < MISSES_FOR_COMM_LOST and self.state is Quality.GOOD:
                self.stats.last_error = str(exc)
                return
        elif not isinstance(exc, LinkDown):
            await self.link.lost(str(exc))
        self._restore = True
        await self._failed(Quality.COMM_LOST, exc)

    def _ok(self) -> None:
        if self.state is not Quality.GOOD and self.state is not Quality.NOT_YET:
            self._log.info("device recovered", was=self.state.name)
        self.state = Quality.GOOD
        self._misses = 0
        self._backoff.reset()

    async def _failed(self, quality: Quality, exc: GatewayError) -> None:
        if not isinstance(exc, LinkDown):  # a cycle skipped while backing off is not a new error
            self.stats.errors += 1
        self.stats.last_error = str(exc)
        if self.state is not quality:
            self._log.error("device failed", quality=quality.name, error=str(exc))
        self.state = quality
        await self._segments.set_to_ros(quality)

    async def _touch(self) -> None:
        await self._segments.touch(self.state)

    # -- device -> ROS ------------------------------------------------------------------------------------

    async def _poll(self) -> None:
        if not self._plan:
            return
        image = await self._read(self._plan)
        stamp = time.time_ns()
        now = time.monotonic()
        for slot in self._slots:
            if slot.segment.direction is not Direction.TO_ROS or slot.shm is None:
                continue
            try:
                values = {name: dec(image) for name, dec in slot.decoders}
                data = slot.layout.pack(values)
                if self._restorers:
                    self._watch_restorers(slot, values)
            except (ValueError, OverflowError, struct.error) as exc:
                raise DeviceError(f"segment {slot.segment.name}: device sent a value that does not fit: {exc}") from exc
            await self._guard(slot, slot.shm.publish(data, Quality.GOOD, stamp))
            slot.quality, slot.last_good, slot.written = Quality.GOOD, now, True

    def _watch_restorers(self, slot: Slot, values: Mapping[str, Value]) -> None:
        """A `restores_outputs` bit that turns true (e.g. the module's watchdog expired and dropped its outputs):
        restore them at the next cycle, exactly as after a loss of contact."""
        for name in self._restorers.get(slot.segment.name, ()):
            now_set = bool(values.get(name))
            key = (slot.segment.name, name)
            if now_set and not self._restorer_seen.get(key, False):
                self._log.warning("device dropped its outputs; restoring them", segment=slot.segment.name,
                                  field=name)
                self._restore = True
            self._restorer_seen[key] = now_set

    # -- ROS -> device: gatewayd/runtime/outputs.py ----------------------------------------------------------

    async def _restore_outputs(self) -> None:
        await self._outputs.restore()
        self._restore = False

    async def _commands(self, *, online: bool) -> None:
        await self._outputs.look(online=online)

    # -- stop ---------------------------------------------------------------------------------------------

    async def stop(self) -> None:
        """Write safe values (reconnecting once if needed, bounded by the timeout), then mark and close segments.

        Called after run() has returned at a cycle boundary. A failure is logged at ERROR: the device then
        keeps its last command, which is exactly what the operator must know.
        """
        pending = [s for s in self._slots if s.tracker is not None and s.tracker.safe_values()]
        if pending:
            try:
                async with asyncio.timeout(self._timeout * (2 + len(pending))):
                    await self.link.ensure(force=True)
                    for slot in pending:
                        assert slot.tracker is not None
                        if await self._outputs.write(slot, slot.tracker.safe_values()) is Result.DEVICE_ERROR:
                            raise DeviceError("the device refused the safe values")
                self._log.info("safe values written", segments=[s.segment.name for s in pending])
            except (GatewayError, TimeoutError) as exc:
                self._log.error("SAFE VALUES NOT WRITTEN at stop: the device keeps its last command",
                                error=str(exc) or "timed out")
        await self._segments.close_all(mark_lost=True)

    async def failsafe(self) -> None:
        """After a crash of this task: safe values to the device at once, each write bounded by the timeout;
        never raises (the supervisor restarts the task after its backoff, and the restore then starts from safe
        values)."""
        self._restore = True
        self._outputs.drop_commands()
        try:
            if not await self._outputs.stop_all("device task crashed", self._timeout * 2):
                self._log.error("SAFE VALUES NOT WRITTEN after a crash")
        except Exception as exc:  # a crashed task's last act must not crash the supervisor too
            self._log.error("SAFE VALUES NOT WRITTEN after a crash", error=repr(exc))

    async def release(self, names: set[str]) -> None:
        """Safe values for these command segments, which a reload drops."""
        await self._outputs.stop_all("dropped by a reload", self._timeout * 2, names)

    def close_segments(self) -> None:
        """Close (never unlink) segments without touching the device (used when a reload replaces us)."""
        self._segments.close_now()

    def status(self) -> dict[str, Any]:
        """A JSON-ready picture of this device for the control socket."""
        return status_of(self.device, self.state, self.stats, self._slots, self.link.stats.reconnects)
