"""One bus shared by the devices on it: open on demand, back off after failures, count."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

import structlog

from gatewayd.drivers.backoff import Backoff
from gatewayd.errors import LinkDown, TransportError
from gatewayd.model import Bus
from gatewayd.types import SampleBus

log = structlog.get_logger()


@dataclass(slots=True)
class LinkStats:
    """Counters of one bus link, for `gatewayctl status`."""

    connects: int = 0
    reconnects: int = 0
    failures: int = 0


class BusLink:
    """One bus (a Modbus connection, a UART, a CAN interface) and its `SampleBus`, shared by its devices: opened
    on demand under one lock, backed off after failures, counted. Devices call `ensure()` before they need it
    and `lost()` when a request says it died."""

    def __init__(self, bus: Bus, driver: SampleBus) -> None:
        self.bus = bus
        self.driver = driver
        self.stats = LinkStats()
        self._backoff = Backoff(bus.backoff_min, bus.backoff_max)
        self._retry_at = 0.0
        self._was_up = False
        self._lock = asyncio.Lock()  # devices sharing the bus must not open it twice
        self.last_error = f"bus {bus.name}: not connected yet"
        self.generation = 0  # advances on every successful connect

    @property
    def up(self) -> bool:
        """Whether the bus is open now."""
        return self.driver.up

    async def ensure(self, *, force: bool = False) -> None:
        """Connect if down and the backoff allows (`force`: regardless, for the safe values at stop); raise
        LinkDown while the link cannot be used."""
        if self.up:
            return
        async with self._lock:
            if self.up:
                return
            now = time.monotonic()
            if now < self._retry_at and not force:
                raise LinkDown(f"{self.last_error}; next reconnect attempt in {self._retry_at - now:.2f}s")
            try:
                await self.driver.open()
            except TransportError as exc:
                self._fail(str(exc))
                raise LinkDown(str(exc)) from exc
            self._backoff.reset()
            self.stats.connects += 1
            if self._was_up:
                self.stats.reconnects += 1
            self._was_up = True
            self.generation += 1
            log.info("bus connected", bus=self.bus.name, generation=self.generation)

    async def lost(self, reason: str) -> None:
        """A request failed with a transport error: drop the connection and start backing off."""
        await self.driver.close()
        self._fail(reason)

    def _fail(self, reason: str) -> None:
        self.last_error = reason
        self.stats.failures += 1
        self._retry_at = time.monotonic() + self._backoff.next_delay()

    async def close(self) -> None:
        """Close the connection for good (the daemon stops, or a reload dropped this bus)."""
        await self.driver.close()

