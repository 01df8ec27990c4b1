"""Modbus RTU slaves on the far end of a pseudo-terminal, with fault injection and optional baud-rate pacing.

The driver opens `bus.device`, a symlink this simulator points at the slave side of a fresh pty; the
simulator reads and writes the pty's master side. Framing is gatewayd's own codec (`rtu_frame`), so the
simulator speaks exactly what the daemon parses; `tools.sim.rtu_pymodbus` puts pymodbus's serial server on
a line instead, so the driver is not only tested against ourselves.

Faults and modes (they affect only requests from the line, never `get`/`set`):
- several unit ids on one line, each with its own four tables; `mute_units`: those never answer.
- `exception_codes = {2: 4}`: unit 2 answers every request with exception 4.
- `corrupt_ratio = 0.1` (seeded): one bit flipped in that share of replies; `corrupt_next(n)`: in the next n.
- `inject(b"...")`: garbage on the line now; `junk_before_next = b"..."`: garbage in front of the next reply.
- `paced=True`: bytes go out at the bus's baud rate (a pty itself delivers at once): a request counts as
  received its wire time after its bytes arrived, the reply starts one inter-frame silence later and each
  byte leaves at the end of its character time.
- `record = True`: `timeline` collects (request arrival, reply end) pairs in loop time, for the benchmark
  and the tests of the driver's inter-frame silence.
- `unplug()` closes the pty (the driver reads end-of-file, as when a USB adapter is pulled) and removes the
  symlink; `plug()` makes a new pty and points the symlink at it.

Run alone (for benchmarks and demos): `python -m tools.sim.rtu --link PATH [--baudrate N] [--units 1,2]
[--paced] [--timeline FILE]`; it prints `ready PATH`, serves until SIGTERM, then writes the timeline.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import signal
import sys
import tty
from collections.abc import Sequence
from pathlib import Path
from typing import Self

from gatewayd.codecs.rtu_frame import BROADCAST, RequestSplitter, decode_adu, encode_adu
from gatewayd.drivers.finetimer import FineTimer
from gatewayd.model import ModbusRtuBus, Parity, Table
from tools.sim.rtu_tables import Tables

# Broadcasts carry only writes (functions 5, 6, 15, 16); a broadcast read is ignored, as slaves do.
_WRITES = frozenset((5, 6, 15, 16))


class PtyPort:
    """One pseudo-terminal with a stable symlink to its slave side; `close()` is the cable pulled."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self._slave = -1

    def open(self) -> int:
        """Create the pty (raw, no echo) and point the symlink at it; the master descriptor, non-blocking."""
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        # Keep our own slave descriptor open: when the driver closes its side the master must not hang up.
        self.master, self._slave = master, slave
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.link)  # atomic: the path always names a working pty or nothing
        return master

    def close(self) -> None:
        """Remove the symlink and close the pty: the driver's descriptor reads end-of-file."""
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        for fd in (self.master, self._slave):
            if fd >= 0:
                os.close(fd)
        self.master = self._slave = -1


class RtuSlave(Tables):
    """Unit ids `units` answering on the line of `bus` (its `device` is the symlink path the driver opens).

    Subclasses model devices: they override `on_write` (async, called in order after a write reached the
    table) and use the typed `get`/`set` or raw `get_words`/`set_words`, as with `tools.sim.server.SimServer`.
    """

    def __init__(self, bus: ModbusRtuBus, *, units: tuple[int, ...] = (1,), size: int = 1024,
                 paced: bool = False, seed: int = 0) -> None:
        super().__init__(units, size)
        self.bus = bus
        self.paced = paced
        self.mute_units: set[int] = set()
        self.exception_codes: dict[int, int] = {}
        self.corrupt_ratio = 0.0
        self.junk_before_next = b""
        self.requests = 0  # frames addressed to one of our units or broadcast, as received
        self.replies = 0
        self.corrupted = 0  # replies sent with a bit flipped
        self.record = False
        self.timeline: list[tuple[float, float]] = []  # (request arrival, reply end) in loop time, if `record`
        self._rng = random.Random(seed)
        self._corrupt_next = 0
        self._port = PtyPort(Path(bus.device))
        self._splitter = RequestSplitter(frozenset(units))
        self._loop: asyncio.AbstractEventLoop | None = None
        self._idle: asyncio.TimerHandle | None = None
        # (when to start, bytes, the reply's timeline index or -1)
        self._outbox: asyncio.Queue[tuple[float, bytes, int]] = asyncio.Queue()
        self._sender: asyncio.Task[None] | None = None
        self._timer = FineTimer()

    @property
    def plugged(self) -> bool:
        return self._port.master >= 0

    @property
    def junk(self) -> int:
        """Garbage bytes the slave's splitter dropped (requests it could not parse)."""
        return self._splitter.junk

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Create the pty and serve it (the tables keep their contents across stop/start and unplug/plug)."""
        self._loop = asyncio.get_running_loop()
        self._timer.open()
        self.start_writes()
        self.plug()

    async def stop(self) -> None:
        self.unplug()
        self._timer.close()
        await self.stop_writes()

    def plug(self) -> None:
        """A new pty at the same path (the symlink re-pointed): a driver can open it again."""
        if self.plugged:
            return
        assert self._loop is not None, "start() first"
        master = self._port.open()
        self._splitter = RequestSplitter(frozenset(self.units))
        self._loop.add_reader(master, self._readable)
        self._sender = self._loop.create_task(self._send_loop(master), name=f"rtu sim {self.bus.device}")

    def unplug(self) -> None:
        """Close the pty: the driver's next read sees end-of-file; the symlink is gone until `plug()`."""
        if not self.plugged:
            return
        assert self._loop is not None
        self._loop.remove_reader(self._port.master)
        if self._sender is not None:
            self._sender.cancel()
            self._sender = None
        self._outbox = asyncio.Queue()
        if self._idle is not None:
            self._idle.cancel()
        self._port.close()

    def corrupt_next(self, count: int = 1) -> None:
        """Flip one bit in each of the next `count` replies."""
        self._corrupt_next += count

    def inject(self, junk: bytes) -> None:
        """Put garbage on the line now (between frames)."""
        self._outbox.put_nowait((0.0, junk, -1))

    # -- the line ---------------------------------------------------------------------------------------------

    def _readable(self) -> None:
        assert self._loop is not None
        try:
            data = os.read(self._port.master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: no slave side open at the moment (cannot happen while we hold ours)
            return
        now = self._loop.time()
        if self._idle is not None:
            self._idle.cancel()
        for frame in self._splitter.feed(data):
            self._handle(frame, now)
        # 3.5 characters of silence end whatever is left: a frame may hide behind garbage.
        self._idle = self._loop.call_later(max(self.bus.frame_gap, 0.002), self._silence)

    def _silence(self) -> None:
        assert self._loop is not None
        for frame in self._splitter.idle():
            self._handle(frame, self._loop.time())

    def _handle(self, frame: bytes, arrival: float) -> None:
        unit, pdu = decode_adu(frame)
        self.requests += 1
        if unit == BROADCAST:
            if pdu[0] in _WRITES:
                for u in self.units:
                    self.apply(u, pdu)
            return
        if unit in self.mute_units:
            return
        code = self.exception_codes.get(unit)
        reply = bytes((pdu[0] | 0x80, code)) if code is not None else self.apply(unit, pdu)
        adu = self._damage(encode_adu(unit, reply))
        if self.junk_before_next:
            adu, self.junk_before_next = self.junk_before_next + adu, b""
        # When paced, the request is all in only after its wire time, and the reply starts a silence later.
        start = arrival + len(frame) * self.bus.char_time + self.bus.frame_gap if self.paced else 0.0
        index = -1
        if self.record:
            index = len(self.timeline)
            self.timeline.append((arrival, 0.0))
        self._outbox.put_nowait((start, adu, index))
        self.replies += 1

    def _damage(self, adu: bytes) -> bytes:
        if self._corrupt_next > 0 or (self.corrupt_ratio > 0 and self._rng.random() < self.corrupt_ratio):
            self._corrupt_next = max(0, self._corrupt_next - 1)
            self.corrupted += 1
            bit = self._rng.randrange(len(adu) * 8)
            damaged = bytearray(adu)
            damaged[bit // 8] ^= 1 << (bit % 8)
            return bytes(damaged)
        return adu

    async def _send_loop(self, master: int) -> None:
        assert self._loop is not None
        while True:
            start, data, index = await self._outbox.get()
            if self.paced and start:
                await self._paced(master, start, data)
            else:
                _write_all(master, data)
            if 0 <= index < len(self.timeline):
                self.timeline[index] = (self.timeline[index][0], self._loop.time())

    async def _paced(self, master: int, start: float, data: bytes) -> None:
        # Byte k is complete on the wire at start + (k + 1) character times: write each when it is due
        # (several at once when a wake-up comes late, so the rate never falls behind the baud rate).
        assert self._loop is not None
        char = self.bus.char_time
        sent = 0
        while sent < len(data):
            due = start + (sent + 1) * char
            await self._timer.sleep_until(due)
            ready = min(len(data), int((self._loop.time() - start) / char))
            ready = max(ready, sent + 1)
            _write_all(master, data[sent:ready])
            sent = ready


def _write_all(fd: int, data: bytes) -> None:
    # A pty takes kilobytes before it blocks; a reply is at most 256 bytes, and a driver that does not read
    # (closed) loses what does not fit, as a line without a listener would.
    with contextlib.suppress(BlockingIOError, OSError):
        os.write(fd, data)


# ---------------------------------------------------------------------------------------------------------------
# command line


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m tools.sim.rtu", description=__doc__.split("\n")[0])
    parser.add_argument("--link", type=Path, required=True, help="symlink path the driver opens")
    parser.add_argument("--baudrate", type=int, default=19200)
    parser.add_argument("--parity", choices=[p.value for p in Parity], default="E")
    parser.add_argument("--stopbits", type=int, choices=(1, 2), default=1)
    parser.add_argument("--silence", type=float, help="inter-frame silence in seconds (default: the spec's)")
    parser.add_argument("--units", default="1", help="comma-separated unit ids")
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--paced", action="store_true", help="send at the baud rate")
    parser.add_argument("--timeline", type=Path, help="write (arrival, reply end) pairs here as JSON at exit")
    return parser.parse_args(argv)


async def run(argv: Sequence[str] | None = None) -> int:
    """Serve until SIGINT/SIGTERM; the exit status."""
    args = _parse(argv)
    bus = ModbusRtuBus("sim", str(args.link), baudrate=args.baudrate, parity=Parity(args.parity),
                       stopbits=args.stopbits, silence=args.silence)
    units = tuple(int(u) for u in args.units.split(","))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    sim = RtuSlave(bus, units=units, size=args.size, paced=args.paced)
    sim.record = args.timeline is not None
    for u in units:  # something recognisable to read: holding register n holds n
        await sim.set_words(Table.HOLDING, 0, list(range(min(args.size, 1000))), unit=u)
    async with sim:
        print(f"ready {args.link}", flush=True)
        await stop.wait()
    if args.timeline is not None:
        args.timeline.write_text(json.dumps({"gap": bus.frame_gap, "timeline": sim.timeline}))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return asyncio.run(run(argv))


if __name__ == "__main__":
    sys.exit(main())

