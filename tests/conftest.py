"""Suite-wide fixtures: logging configuration (the one process-global) is reset around every test; `plc`, a
Modbus TCP simulator on loopback for the tests that need nothing more of it."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator

import pytest

from gatewayd import logs
from tools.sim.server import SimServer


@pytest.fixture(autouse=True)
def _reset_logging() -> Iterator[None]:
    logs.reset()
    yield
    logs.reset()


@pytest.fixture
async def plc() -> AsyncIterator[SimServer]:
    """A pymodbus server on 127.0.0.1 with empty tables (a test module may define its own `plc` instead)."""
    async with SimServer() as server:
        yield server
