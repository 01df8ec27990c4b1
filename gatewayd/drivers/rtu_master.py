"""An RTU master's transactions over any byte transport (a serial line, a TCP stream): silence, send, reply.

One transaction at a time (one lock per line):

1. Wait until the line has been quiet for `gap` since the last byte received (a late reply or noise pushes
   the wait on), and past the turnaround after a broadcast. The wait uses a timerfd (`FineTimer`), so the
   silence kept is the configured one, not rounded up to asyncio's milliseconds.
2. Drop whatever is in the receive buffer (counted as junk), send the frame.
3. A broadcast (unit 0) is done once sent: the line is kept quiet for `turnaround`. Otherwise await the
   reply: it is complete at its predicted length (`rtu_frame.reply_length`; 5 bytes for an exception),
   found past any garbage in front (`rtu_frame.scan_reply`), never by waiting for silence.
4. The deadline is the timeout plus the wire time of both frames (a 256-byte frame takes 267 ms at 9600
   baud, so the timeout is the slave's time to answer, not the frames').

Outcomes: the reply PDU; FrameError when only a corrupt reply (CRC) came and the line then went quiet, so
a corrupt reply costs a few milliseconds, not a timeout; DeviceTimeout when nothing usable came; the
transport's TransportError when it failed (the port vanished). The link stays up after a timeout or a
corrupt reply: a shared RS-485 line must not drop every unit for one unit's fault. A reply arriving after
its timeout is dropped as junk before the next request, or skipped as not matching its unit and function;
RTU has no transaction ids, so a late reply from the same unit to the same function with the same length,
arriving during that unit's next request, cannot be told apart (the runtime backs a unit off after a
timeout, which makes that unlikely). A transaction whose caller was cancelled keeps the line quiet until
its reply's deadline, since the slave may still be answering it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.codecs.rtu_frame import BROADCAST, EXCEPTION_LENGTH, encode_adu, reply_length, scan_reply
from gatewayd.drivers.finetimer import FineTimer
from gatewayd.drivers.pdu_runner import PduRunner
from gatewayd.drivers.stats import BusStats
from gatewayd.errors import DeviceTimeout, FrameError, TransportError

_MAX_BUFFER = 4096  # received bytes kept while no reply is awaited (noise beyond that is dropped and counted)
_CORRUPT_QUIET_MIN = 0.01  # the least quiet time after a corrupt reply before giving up on a good one


class FramePort(Protocol):
    """Where a master's frames go; it feeds received bytes to `RtuMaster.received` and reports `lost`."""

    async def transmit(self, adu: bytes) -> None:
        """Put one frame on the line; raise TransportError when the transport failed."""
        ...


@dataclass(frozen=True, slots=True)
class LineTiming:
    """The line's timing: seconds per character (0: none, as over TCP), the silence kept before a request,
    the quiet after a broadcast, and the default per-request timeout."""

    char_time: float
    gap: float
    turnaround: float
    timeout: float


class RtuMaster:
    """The transactions of one RTU line; the driver attaches a port when connected and detaches it when not."""

    def __init__(self, where: str, timing: LineTiming, stats: BusStats) -> None:
        self.lock = asyncio.Lock()
        self._where = where
        self._timing = timing
        self._stats = stats
        self._runner = PduRunner(where, stats, self._transact, broadcast=True)
        self._port: FramePort | None = None
        self._timer = FineTimer()
        self._buffer = bytearray()
        self._last_rx = 0.0
        self._quiet_until = 0.0
        self._expect: tuple[int, int, int] | None = None  # unit, function, normal reply length
        self._reply: asyncio.Future[bytes] | None = None
        self._corrupt = False
        self._give_up: asyncio.TimerHandle | None = None

    @property
    def attached(self) -> bool:
        return self._port is not None

    def attach(self, port: FramePort) -> None:
        """A transport is up: requests go to it from now on."""
        self._timer.open()
        self._buffer.clear()
        self._port = port

    def detach(self, reason: str) -> None:
        """The transport is gone (closed or lost): a transaction in flight fails with TransportError."""
        self._port = None
        self._timer.close()
        if self._reply is not None and not self._reply.done():
            self._reply.set_exception(TransportError(f"{self._where}: {reason}"))

    async def read(self, unit: int, plan: Sequence[ReadRequest], timeout: float | None) -> RegisterImage:
        """Run a read plan (see `PduRunner.read`)."""
        return await self._runner.read(unit, plan, timeout)

    async def write(self, unit: int, batch: Sequence[WriteRequest], timeout: float | None) -> None:
        """Run a write batch; to unit 0 it is broadcast (see `PduRunner.write`)."""
        await self._runner.write(unit, batch, timeout)

    # -- receiving ------------------------------------------------------------------------------------------

    def received(self, data: bytes, when: float) -> None:
        """Bytes arrived at loop time `when` (the transport's reader calls this)."""
        self._last_rx = when
        self._buffer += data
        reply, expect = self._reply, self._expect
        if reply is None or expect is None or reply.done():
            if len(self._buffer) > _MAX_BUFFER:
                self._discard()
            return
        scan = scan_reply(self._buffer, *expect)
        if scan.skipped:
            self._stats.junk_bytes += scan.skipped
            del self._buffer[: scan.skipped]
        if scan.adu is not None:
            del self._buffer[: len(scan.adu)]
            self._cancel_give_up()
            reply.set_result(scan.adu)
        elif scan.corrupt or self._corrupt:
            # A reply came but failed its CRC. A good one may still follow (what failed was garbage that
            # looked like one); once the line stays quiet, there is none.
            self._corrupt = True
            self._cancel_give_up()
            quiet = max(self._timing.gap, _CORRUPT_QUIET_MIN)
            self._give_up = asyncio.get_running_loop().call_later(quiet, self._corrupt_only)

    def _corrupt_only(self) -> None:
        self._give_up = None
        if self._reply is not None and not self._reply.done():
            self._reply.set_exception(FrameError("corrupt"))

    def _cancel_give_up(self) -> None:
        if self._give_up is not None:
            self._give_up.cancel()
            self._give_up = None

    def _discard(self) -> None:
        self._stats.junk_bytes += len(self._buffer)
        self._buffer.clear()

    # -- one transaction ------------------------------------------------------------------------------------

    async def _transact(self, unit: int, pdu: bytes, what: str, timeout: float | None) -> bytes | None:
        async with self.lock:
            await self._quiet()
            port = self._port
            assert port is not None  # _quiet() raised otherwise
            self._discard()
            adu = encode_adu(unit, pdu)
            if unit == BROADCAST:
                await self._broadcast(port, adu)
                return None
            limit = self._timing.timeout if timeout is None else timeout
            return (await self._exchange(port, unit, adu, limit, what))[1:-2]

    async def _quiet(self) -> None:
        """Wait until the line has been silent for the gap (and past a broadcast's turnaround)."""
        loop = asyncio.get_running_loop()
        while True:
            if self._port is None:  # not connected, or the port went away while we waited
                raise TransportError(f"{self._where}: not connected")
            ready = max(self._last_rx + self._timing.gap, self._quiet_until)
            if loop.time() >= ready:
                return
            await self._timer.sleep_until(ready)

    async def _broadcast(self, port: FramePort, adu: bytes) -> None:
        loop = asyncio.get_running_loop()
        start = loop.time()
        self._stats.transactions += 1
        self._stats.broadcasts += 1
        try:
            await port.transmit(adu)
        finally:
            self._quiet_until = loop.time() + len(adu) * self._timing.char_time + self._timing.turnaround
            self._stats.busy += self._quiet_until - start

    async def _exchange(self, port: FramePort, unit: int, adu: bytes, limit: float, what: str) -> bytes:
        loop = asyncio.get_running_loop()
        length = reply_length(adu[1:-2])
        self._expect = (unit, adu[1], length)
        reply: asyncio.Future[bytes] = loop.create_future()
        self._reply = reply
        self._corrupt = False
        start = loop.time()
        self._stats.transactions += 1
        deadline = start + (len(adu) + max(length, EXCEPTION_LENGTH)) * self._timing.char_time + limit
        try:
            async with asyncio.timeout_at(deadline):
                await port.transmit(adu)
                return await reply
        except asyncio.CancelledError:
            # Our caller gave up, the slave may not have: the line counts as busy until the reply's deadline.
            self._quiet_until = max(self._quiet_until, deadline)
            raise
        except FrameError:  # set by _corrupt_only: a corrupt reply, then quiet
            raise self._crc_error(unit, what) from None
        except TimeoutError:
            if self._corrupt:
                raise self._crc_error(unit, what) from None
            self._stats.count(self._stats.timeouts, unit)
            raise DeviceTimeout(f"{self._where}: unit {unit} did not answer {what} within {limit * 1000:.0f} ms"
                                ) from None
        finally:
            self._cancel_give_up()
            self._expect = self._reply = None
            self._stats.busy += loop.time() - start

    def _crc_error(self, unit: int, what: str) -> FrameError:
        self._stats.crc_errors += 1
        self._stats.frame_errors += 1
        return FrameError(f"{self._where}: unit {unit} answered {what} with a corrupt frame (CRC error)")
