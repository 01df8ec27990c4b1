"""Suite-wide fixtures: logging configuration (the one process-global) is reset around every test; `plc`, a
Modbus TCP simulator on loopback for the tests that need nothing more of it.

A suite started in the background of a shell (`make test &`, or make's asyncio pass, which runs alongside the
first) inherits SIGINT ignored, and so would every command a test starts: a Python or a shell started with it
ignored never sees a Ctrl-C. Tests that Ctrl-C a real command (the demo, the soak, roscore) need it at
its default, so the suite takes it back: a handler here means SIG_DFL in every child after exec.
"""

from __future__ import annotations

import signal
from collections.abc import AsyncIterator, Iterator

import pytest

from gatewayd import logs
from tools.sim.server import SimServer

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
