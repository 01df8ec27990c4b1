"""Helpers shared by the driver test files: a bounded wait for a condition, and reading words through a driver."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from gatewayd.codecs.modbus import ReadRequest
from gatewayd.model import Table
from gatewayd.types import RegisterDriver


async def until(condition: Callable[[], bool], within: float = 5.0) -> None:
    """Wait for a condition by polling the event loop, with a deadline (never a bare sleep for an event)."""
    deadline = time.monotonic() + within
    while not condition():
        assert time.monotonic() < deadline, "condition not reached in time"
        await asyncio.sleep(0.002)


async def read_words(driver: RegisterDriver, table: Table, address: int, count: int, unit: int = 1) -> list[int]:
    """`count` words (or bits) from `address` of `table`, through the driver's read path."""
    image = await driver.read(unit, [ReadRequest(table, address, count)])
    return [image[(table, address + i)] for i in range(count)]
