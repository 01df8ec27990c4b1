"""The Gateway: the object graph built from one Config — bus links, device tasks — and its reload."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import structlog

from gatewayd import drivers, health, protocols
from gatewayd.drivers.backoff import Backoff
from gatewayd.model import Bus, Config, Device, Quality
from gatewayd.runtime.device import DeviceTask
from gatewayd.runtime.health import HealthWriter
from gatewayd.runtime.keeper import Observer
from gatewayd.runtime.link import BusLink
from gatewayd.runtime.registers import RegisterBus
from gatewayd.runtime.scheduler import Scheduler
from gatewayd.types import RegisterDriver, SampleBus

log = structlog.get_logger()

DriverFactory = Callable[[Bus], RegisterDriver]
SampleBusFactory = Callable[[Bus], SampleBus]


@dataclass(frozen=True, slots=True)
class ReloadReport:
    """Which devices a reload kept polling, started, restarted and stopped."""

    kept: tuple[str, ...]
    started: tuple[str, ...]
    restarted: tuple[str, ...]
    stopped: tuple[str, ...]


class Gateway:
    """Owns every bus link and device task of one map; the event loop is the only thread touching it."""

    def __init__(
        self,
        config: Config,
        driver_factory: DriverFactory = drivers.create,
        sample_bus_factory: SampleBusFactory = drivers.create_sample_bus,
        observer: Observer | None = None,
    ) -> None:
        self.config = config
        self._observer = observer  # told of every to_ros update of every segment (the zenoh publisher)
        self._factory = driver_factory
        self._sample_factory = sample_bus_factory
        self._links: dict[str, BusLink] = {}
        self._tasks: dict[str, DeviceTask] = {}
        self._runners: dict[str, asyncio.Task[None]] = {}
        self._scheduler = Scheduler()  # one timer for every device's poll slots and freshness deadlines
        self._health: HealthWriter | None = None  # the health segment's writer (gateway.health)
        self.started_at = time.monotonic()

    # -- lifecycle ----------------------------------------------------------------------------------------

    async def start(self) -> None:
        """Open every segment (failures are recorded, not fatal) and start one task per device."""
        for device in self.config.devices:
            self._start_device(device, self.config)
        self._start_health(self.config)

    def _start_health(self, config: Config) -> None:
        plan = health.plan_of(config)
        if plan is None:
            return
        # Not the map segments' observer: the zenoh publisher reads the health segment itself, once a period.
        self._health = HealthWriter(plan, config.gateway.shm, self.status, None, self._scheduler)
        self._health.start()

    async def _reload_health(self, new: Config) -> None:
        """A new writer when the health segment's layout, period or permissions change; else the same one."""
        old = self._health
        plan = health.plan_of(new)
        if old is not None and plan == old.plan and new.gateway.shm == old.shm:
            return
        if old is not None:
            await old.stop(mark_lost=plan is None or plan.segment.name != old.name)
            self._health = None
        self._start_health(new)

    def _link(self, bus: Bus) -> BusLink:
        link = self._links.get(bus.name)
        if link is None or link.bus != bus:
            if protocols.registers(bus.kind):
                link = BusLink(bus, RegisterBus(bus, self._factory(bus)))
            else:
                link = BusLink(bus, self._sample_factory(bus))
            self._links[bus.name] = link
        return link

    def _start_device(self, device: Device, config: Config, old: DeviceTask | None = None) -> None:
        bus = config.bus(device.bus)
        task = DeviceTask(device, self._link(bus), config.gateway.shm, bus.timeout, self._observer, self._scheduler)
        if old is not None:
            task.adopt(old)
        task.open_segments()
        self._tasks[device.name] = task
        self._runners[device.name] = asyncio.create_task(self._supervise(task), name=f"device:{device.name}")

    async def _supervise(self, task: DeviceTask) -> None:
        """The device-task boundary: an unexpected error is logged, the device marked, the task restarted."""
        backoff = Backoff(1.0, 30.0)
        while True:
            try:
                await task.run()
                return  # stopped at a cycle boundary
            except asyncio.CancelledError:
                raise
            except Exception:  # the one broad handler: a bug in one device must not stop the others
                log.exception("device task crashed", device=task.device.name)
                task.state = Quality.DEVICE_ERROR
                # Nothing looks at its command segments until it runs again, so no deadman either: stop the
                # device now rather than let its last command stand through the backoff.
                await task.failsafe()
                await asyncio.sleep(backoff.next_delay())

    async def _halt(self, name: str) -> DeviceTask:
        """Let the device finish its cycle (never cut a request or a command in half), then take it out."""
        task = self._tasks.pop(name)
        runner = self._runners.pop(name)
        task.request_stop()
        try:
            await asyncio.wait_for(asyncio.shield(runner), max(1.0, 2 * task.cycle_budget))
        except TimeoutError:
            log.error("device did not finish its cycle in time; cancelled", device=name)
            runner.cancel()
            await asyncio.gather(runner, return_exceptions=True)
        return task

    async def _stop_device(self, name: str, *, safe: bool) -> DeviceTask:
        task = await self._halt(name)
        if safe:
            await task.stop()
        return task

    async def stop(self) -> None:
        """Safe values out (all devices at once, each bounded by its timeout), segments closed, links closed."""
        await asyncio.gather(*(self._stop_device(n, safe=True) for n in list(self._tasks)))
        if self._health is not None:
            await self._health.stop()
            self._health = None
        for link in self._links.values():
            await link.close()
        self._links.clear()

    async def reload(self, new: Config) -> ReloadReport:
        """Swap to a new map: unchanged devices keep polling without a gap; the rest restart or stop."""
        old = self.config
        kept: list[str] = []
        started: list[str] = []
        restarted: list[str] = []
        stopped: list[str] = []
        before = list(self._links.values())
        new_names = {d.name for d in new.devices}
        for name in list(self._tasks):
            if name not in new_names:
                await self._stop_device(name, safe=True)
                stopped.append(name)
        for device in new.devices:
            prev = self._tasks.get(device.name)
            if prev is not None and self._same(prev.device, old, device, new):
                kept.append(device.name)
                continue
            if prev is not None:
                old_task = await self._stop_device(device.name, safe=False)
                kept_names = {s.name for s in device.segments}
                dropped = {s.name for s in prev.device.segments if s.name not in kept_names}
                if dropped:  # no task will look at them again: their commands must not stand unguarded
                    await self._release(old_task, dropped)
                try:
                    self._start_device(device, new, old_task)
                except Exception:  # a device the new map cannot start must not be left running unwatched
                    log.exception("device could not be restarted with the new map; stopped with safe values",
                                  device=device.name)
                    await old_task.stop()
                    stopped.append(device.name)
                    continue
                old_task.close_segments()
                restarted.append(device.name)
            else:
                self._start_device(device, new)
                started.append(device.name)
        in_use = {id(t.link) for t in self._tasks.values()}
        for link in before:
            if id(link) not in in_use:
                await link.close()
        self._links = {n: link for n, link in self._links.items() if id(link) in in_use}
        self.config = new
        await self._reload_health(new)
        report = ReloadReport(tuple(kept), tuple(started), tuple(restarted), tuple(stopped))
        log.info("map reloaded", kept=report.kept, started=report.started, restarted=report.restarted,
                 stopped=report.stopped)
        return report

    @staticmethod
    async def _release(task: DeviceTask, names: set[str]) -> None:
        """Safe values for command segments a reload drops from a restarted device (bounded, logged)."""
        try:
            async with asyncio.timeout(max(1.0, task.cycle_budget)):
                await task.release(names)
        except Exception as exc:  # reported; the reload goes on
            log.error("SAFE VALUES NOT WRITTEN for segments the new map drops", device=task.device.name,
                      segments=sorted(names), error=repr(exc))

    @staticmethod
    def _same(a: Device, old: Config, b: Device, new: Config) -> bool:
        return a == b and old.bus(a.bus) == new.bus(b.bus) and old.gateway.shm == new.gateway.shm

    @property
    def links(self) -> Mapping[str, BusLink]:
        """The bus links by bus name, read-only (for `gatewayctl capture`'s taps)."""
        return MappingProxyType(self._links)

    # -- health -------------------------------------------------------------------------------------------

    def alive(self) -> bool:
        """Every device task is running and has finished a cycle recently (for the systemd watchdog)."""
        now = time.monotonic()
        for name, task in self._tasks.items():
            if self._runners[name].done():
                return False
            if now - task.last_beat > max(5.0, 2 * task.cycle_budget):
                return False
        return True

    def failed_segments(self) -> list[tuple[str, str]]:
        """(name, error) of every segment that cannot be opened now: the daemon runs DEGRADED."""
        failed = [(s.segment.name, s.error) for t in self._tasks.values() for s in t.slots if s.error]
        if self._health is not None and self._health.slot.error:
            failed.append((self._health.name, self._health.slot.error))
        return failed

    def summary(self) -> str:
        """One line for systemd's STATUS=."""
        states = [t.state for t in self._tasks.values()]
        good = sum(1 for s in states if s is Quality.GOOD)
        failed = self.failed_segments()
        text = f"{good}/{len(states)} devices good"
        if failed:
            text += f"; DEGRADED: {len(failed)} segment(s) failed ({', '.join(n for n, _ in failed)})"
        return text

    @staticmethod
    def _bus_status(link: BusLink) -> dict[str, Any]:
        return {"kind": link.bus.kind, "up": link.up, "connects": link.stats.connects,
                "reconnects": link.stats.reconnects, "failures": link.stats.failures,
                "traffic": link.driver.status()}

    def status(self) -> dict[str, Any]:
        """The whole picture for `gatewayctl status`."""
        return {
            "map": str(self.config.path),
            "uptime_s": round(time.monotonic() - self.started_at, 1),
            "timer_wakeups": self._scheduler.wakeups,
            "summary": self.summary(),
            "buses": {n: self._bus_status(link) for n, link in self._links.items()},
            "devices": {n: t.status() for n, t in self._tasks.items()},
            **({"health": self._health.status()} if self._health is not None else {}),
        }
