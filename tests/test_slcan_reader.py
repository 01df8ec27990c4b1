"""canio's own slcan reader against a peer on a real pty: the adapter's end is the test, writing slcan text."""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import AsyncIterator, Iterator, Mapping

import can
import pytest

from gatewayd.codecs import slcan
from gatewayd.drivers.canio import BatchSink, CanLink
from gatewayd.errors import TransportError
from gatewayd.model import Quality, Value
from tests.rig import until

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    """A pty pair: the master (the adapter's end, blocking) and the slave's path (gatewayd's channel)."""
    master, slave = os.openpty()
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        with contextlib.suppress(OSError):
            os.close(fd)


@pytest.fixture
async def link(pty: tuple[int, str]) -> AsyncIterator[tuple[CanLink, list[can.Message], int]]:
    """An open slcan link on the pty, every frame it delivers recorded."""
    master, path = pty
    got: list[can.Message] = []
    link = CanLink("slcan", path, 1_000_000)
    link.subscribe(got.append)
    await link.open()
    yield link, got, master
    await link.close()


def write_all(fd: int, data: bytes) -> None:
    """All of `data` into the blocking master (from a worker thread: the reader runs on the loop)."""
    while data:
        data = data[os.write(fd, data) :]


def line(n: int) -> bytes:
    return slcan.encode(0x182, n.to_bytes(4, "little"))


def numbers(got: list[can.Message]) -> list[int]:
    return [int.from_bytes(m.data, "little") for m in got]


async def test_open_sends_python_cans_commands_and_frames_go_out_as_its_text(
        link: tuple[CanLink, list[can.Message], int]) -> None:
    """The adapter sees C, S8, O at open, then each sent frame as the line python-can would write."""
    can_link, _, master = link
    can_link.send(0x601, b"\x40\x41\x60\x00")
    can_link.send(0x1ABCDE, b"", remote=True)
    expected = b"C\rS8\rO\r" + b"t601440416000\r" + b"R001ABCDE0\r"
    seen = b""
    for _ in range(20):  # bounded: a few reads at most
        seen += await asyncio.to_thread(os.read, master, 4096)
        if len(seen) >= len(expected):
            break
    assert seen == expected and can_link.frames_out == 2


async def test_a_line_split_across_reads_is_one_frame(link: tuple[CanLink, list[can.Message], int]) -> None:
    """Frame 1 and half of frame 2 in one read, the rest of 2 and frame 3 in the next: 1, 2, 3."""
    _, got, master = link
    two = line(2)
    await asyncio.to_thread(write_all, master, line(1) + two[:5])
    await until(lambda: got, 3, "frame 1 (the read that also held half of frame 2)")
    await asyncio.to_thread(write_all, master, two[5:] + line(3))
    await until(lambda: len(got) == 3, 3, "frames 2 and 3")
    assert numbers(got) == [1, 2, 3]


async def test_garbage_between_frames_resyncs(link: tuple[CanLink, list[can.Message], int]) -> None:
    """Noise (80 bytes), a bad frame line and acks between frames: every good frame arrives, bad lines are counted."""
    can_link, got, master = link
    noise = bytes(range(0x80, 0xD0)) + b"\r" + b"t1829\r" + b"z\r\a"
    await asyncio.to_thread(write_all, master, line(1) + noise + line(2) + noise + line(3))
    await until(lambda: len(got) == 3, 3, "the three good frames")
    assert numbers(got) == [1, 2, 3]
    assert can_link.status()["bad_lines"] == 4 and can_link.frames_in == 3


async def test_a_burst_of_1000_frames_is_all_parsed(link: tuple[CanLink, list[can.Message], int]) -> None:
    """1,000 frames written back to back (22 KB, more than one read) all arrive, in order, stamped."""
    can_link, got, master = link
    await asyncio.to_thread(write_all, master, b"".join(line(n) for n in range(1000)))
    await until(lambda: len(got) == 1000, 10, "1,000 frames")
    assert numbers(got) == list(range(1000)) and can_link.frames_in == 1000
    assert all(m.timestamp > 0 for m in got)


class Recorder:
    """A real Sink that records each publish."""

    def __init__(self) -> None:
        self.samples: list[dict[str, Value]] = []

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None:
        self.samples.append(dict(values))

    def lost(self, quality: Quality, reason: str) -> None:
        pass

    def outputs_dropped(self, reason: str) -> None:
        pass


async def test_a_burst_publishes_once_per_wake_up_and_counts_the_rest(
        link: tuple[CanLink, list[can.Message], int]) -> None:
    """Frames read in one wake-up publish once, latest value; publishes + coalesced = frames, none lost."""
    can_link, got, master = link
    recorder = Recorder()
    sink = BatchSink(recorder, can_link)
    can_link.subscribe(lambda msg: sink.publish({"n": int.from_bytes(msg.data, "little")}))
    os.write(master, b"".join(line(n) for n in range(100)))  # 2.2 KB, one write before the loop reads: one read
    await until(lambda: len(got) == 100, 5, "100 frames")
    assert recorder.samples == [{"n": 99}]
    assert sink.coalesced == 99 and can_link.status()["coalesced"] == 99


async def test_the_pty_vanishing_fails_the_link(pty: tuple[int, str]) -> None:
    """The adapter's end closing is a TransportError for the link's watchers; sends then fail too."""
    master, path = pty
    link = CanLink("slcan", path, 500_000)
    lost: list[TransportError] = []
    link.on_lost(lost.append)
    await link.open()
    try:
        os.close(master)
        await until(lambda: lost, 3, "the loss")
        assert not link.up and "receiving failed" in str(lost[0])
        with pytest.raises(TransportError):
            link.send(0x000, b"\x01\x00")
    finally:
        await link.close()


async def test_a_rate_slcan_cannot_set_is_a_transport_error(pty: tuple[int, str]) -> None:
    """800 kbit/s has no slcan code: open raises TransportError naming the interface."""
    with pytest.raises(TransportError, match=r"slcan.*800000"):
        await CanLink("slcan", pty[1], 800_000).open()
