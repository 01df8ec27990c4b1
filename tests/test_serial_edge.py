"""The serial-port edge against a real pseudo-terminal peer: reads with timestamps, bursts, writes, loss, close."""

from __future__ import annotations

import asyncio
import fcntl
import os
import select
import struct
import termios
import time
import tty
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field

import pytest

from gatewayd.drivers.serial_edge import SerialEdge
from gatewayd.errors import TransportError
from gatewayd.model import Rs485, SerialBus

pytestmark = pytest.mark.timeout(15)

WAIT = 5.0  # seconds any awaited event may take


@dataclass
class Calls:
    """What the edge handed its owner: each chunk with its timestamp, and each loss reported."""

    chunks: list[tuple[bytes, float]] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    got: asyncio.Event = field(default_factory=asyncio.Event)
    gone: asyncio.Event = field(default_factory=asyncio.Event)

    def on_data(self, data: bytes, when: float) -> None:
        self.chunks.append((data, when))
        self.got.set()

    def on_lost(self, reason: str) -> None:
        self.lost.append(reason)
        self.gone.set()

    @property
    def data(self) -> bytes:
        return b"".join(chunk for chunk, _ in self.chunks)

    async def bytes_in(self, count: int) -> bytes:
        """Wait (bounded) until `count` bytes arrived in all; what arrived."""
        async with asyncio.timeout(WAIT):
            while len(self.data) < count:
                self.got.clear()
                await self.got.wait()
        return self.data


class Pty:
    """A raw pseudo-terminal: the edge opens `path` (its slave side), the test is the device at `master`."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)  # our own slave descriptor keeps the master up when the edge closes

    def hang_up(self) -> None:
        """The device goes away: the edge's descriptor then reads EIO."""
        os.close(self.master)
        self.master = -1

    def close(self) -> None:
        for fd in (self.master, self._slave):
            if fd >= 0:
                os.close(fd)
        self.master = self._slave = -1

    async def read(self, count: int) -> bytes:
        """What the edge wrote, `count` bytes of it, read as it arrives (bounded)."""
        loop = asyncio.get_running_loop()
        got = bytearray()
        more = asyncio.Event()
        loop.add_reader(self.master, more.set)
        try:
            async with asyncio.timeout(WAIT):
                while len(got) < count:
                    await more.wait()
                    more.clear()
                    try:
                        got += os.read(self.master, 65536)
                    except BlockingIOError:  # a readiness the loop reported but another read took: wait again
                        continue
        finally:
            loop.remove_reader(self.master)
        return bytes(got)


def _pending_input(fd: int) -> int:
    return int(struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0])


def _wait_for_input(fd: int, count: int) -> None:
    """Block (bounded) until the kernel holds `count` unread bytes at `fd`: the pty moves written bytes to the
    other side in a kernel worker, so a burst must have landed before the loop may wake the edge."""
    deadline = time.monotonic() + WAIT
    poller = select.poll()
    poller.register(fd, select.POLLIN)
    while _pending_input(fd) < count:
        assert time.monotonic() < deadline, "the burst did not reach the edge's side"
        poller.poll(1)


@pytest.fixture
def pty() -> Iterator[Pty]:
    p = Pty()
    yield p
    p.close()


@pytest.fixture
async def edge(pty: Pty) -> AsyncIterator[tuple[SerialEdge, Calls]]:
    calls = Calls()
    e = SerialEdge(SerialBus("uart", pty.path, baudrate=115200), calls.on_data, calls.on_lost)
    e.open()
    yield e, calls
    e.close()


async def test_bytes_split_across_reads_arrive_in_order_with_their_receive_times(
        pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """Two writes read in two wake-ups: the chunks in order, each stamped with the loop time it was read at."""
    e, calls = edge
    loop = asyncio.get_running_loop()
    before = loop.time()
    os.write(pty.master, b"\x01\x03\x02")
    await calls.bytes_in(3)
    middle = loop.time()
    os.write(pty.master, b"\x00\x07\xf9\x86")
    assert await calls.bytes_in(7) == b"\x01\x03\x02\x00\x07\xf9\x86"
    stamps = [when for _, when in calls.chunks]
    assert before <= stamps[0] <= middle <= stamps[-1] <= loop.time()
    assert stamps == sorted(stamps)
    assert e.rx_bytes == 7 and calls.lost == []


async def test_a_burst_is_read_in_one_wake_up(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """3000 bytes waiting when the loop wakes the edge reach its owner in one call."""
    e, calls = edge
    burst = bytes(range(256)) * 11 + bytes(184)
    os.write(pty.master, burst)
    _wait_for_input(e.fileno(), len(burst))
    assert await calls.bytes_in(len(burst)) == burst
    assert len(calls.chunks) == 1


async def test_writes_reach_the_peer(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """A frame sent with transmit arrives whole at the device; one sent from a callback too."""
    e, _ = edge
    await e.transmit(b"\x01\x03\x00\x00\x00\x01\x84\x0a")
    assert await pty.read(8) == b"\x01\x03\x00\x00\x00\x01\x84\x0a"
    e.send_nowait(b"\xdd\xa5\x03\x00\xff\xfd\x77")
    assert await pty.read(7) == b"\xdd\xa5\x03\x00\xff\xfd\x77"
    assert e.tx_bytes == 15


async def test_a_stalled_line_keeps_the_bytes_in_order(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """More than the kernel's buffer takes: the rest of a send_nowait is written as the device reads, a
    transmit behind it follows it in order and returns once all of it is written."""
    e, _ = edge
    big = bytes(i % 251 for i in range(300_000))  # far beyond a pty's buffer
    e.send_nowait(big)
    assert e.tx_bytes < len(big)  # the kernel took only part of it
    sending = asyncio.create_task(e.transmit(b"after"))
    got = await pty.read(len(big) + 5)
    async with asyncio.timeout(WAIT):
        await sending
    assert got == big + b"after" and e.tx_bytes == len(big) + 5


async def test_the_peer_closing_is_reported_once(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """The device hanging up closes the port and calls on_lost exactly once; later sends and closes do not."""
    e, calls = edge
    pty.hang_up()
    async with asyncio.timeout(WAIT):
        await calls.gone.wait()
    assert not e.up and e.fileno() == -1
    with pytest.raises(TransportError, match="not open"):
        e.send_nowait(b"x")
    with pytest.raises(TransportError, match="not open"):
        await e.transmit(b"x")
    e.close()
    for _ in range(10):  # let any stale callback run: there is none
        await asyncio.sleep(0)
    assert len(calls.lost) == 1 and calls.lost[0].startswith("port")


async def test_the_peer_closing_fails_a_waiting_transmit(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """A transmit waiting for room on a stalled line fails with TransportError when the device goes, and the
    loss is reported once."""
    e, calls = edge
    sending = asyncio.create_task(e.transmit(bytes(300_000)))
    await asyncio.sleep(0)  # the task's first write fills the kernel's buffer
    assert not sending.done()
    pty.hang_up()
    with pytest.raises(TransportError):
        async with asyncio.timeout(WAIT):
            await sending
    assert len(calls.lost) == 1 and not e.up


async def test_close_is_idempotent_and_the_port_reopens(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """Closing twice is harmless and reports no loss; open() afterwards serves the same path again."""
    e, calls = edge
    e.close()
    e.close()
    assert not e.up and calls.lost == []
    e.open()
    os.write(pty.master, b"again")
    assert await calls.bytes_in(5) == b"again"


async def test_a_close_fails_a_waiting_transmit_without_a_loss(pty: Pty, edge: tuple[SerialEdge, Calls]) -> None:
    """The owner closing while a transmit waits for room: that transmit fails, on_lost is not called."""
    e, calls = edge
    sending = asyncio.create_task(e.transmit(bytes(300_000)))
    await asyncio.sleep(0)
    e.close()
    with pytest.raises(TransportError, match="port closed"):
        async with asyncio.timeout(WAIT):
            await sending
    assert calls.lost == []


@pytest.mark.parametrize(("mode", "message"), [("ioctl", "TIOCSRS485"), ("rts", "RTS")])
async def test_rs485_modes_a_pty_cannot_do_fail_open(pty: Pty, mode: str, message: str) -> None:
    """A pty has neither the kernel's RS-485 mode nor modem lines: open() says so and leaves the port closed."""
    calls = Calls()
    e = SerialEdge(SerialBus("uart", pty.path, rs485=Rs485(mode=mode)), calls.on_data, calls.on_lost)
    with pytest.raises(TransportError, match=f"rs485 mode {mode} is not possible on this port.*{message}"):
        e.open()
    assert not e.up and calls.lost == []


async def test_a_missing_port_fails_open_clearly() -> None:
    """No device at the path: TransportError naming it."""
    calls = Calls()
    e = SerialEdge(SerialBus("uart", "/nonexistent/ttyX"), calls.on_data, calls.on_lost)
    with pytest.raises(TransportError, match=r"ttyX.*cannot open the port"):
        e.open()
    assert not e.up
