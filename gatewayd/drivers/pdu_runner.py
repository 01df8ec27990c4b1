"""Read plans and write batches run as PDU transactions, for drivers that frame Modbus PDUs themselves.

A driver supplies `transact(unit, request_pdu, what, timeout) -> reply PDU` (None for a broadcast, which no
one answers) and raises its own transport errors; this module builds the request PDUs, and turns replies into
values or errors: an exception reply -> DeviceError(code), a reply that does not answer the request ->
FrameError (the link stays up). Both are counted per unit in the driver's BusStats.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.codecs.modbus_pdu import (
    BadReply,
    check_write,
    describe_exception,
    exception_code,
    read_pdu,
    read_values,
    write_pdu,
)
from gatewayd.drivers.stats import BusStats
from gatewayd.errors import DeviceError, FrameError
from gatewayd.model import Table

# unit, request PDU, a description for messages, timeout (None: the bus's) -> the reply PDU, or None.
Transact = Callable[[int, bytes, str, float | None], Awaitable[bytes | None]]


def describe(request: ReadRequest | WriteRequest) -> str:
    """A request as messages name it: `read of 10 holding at 40`, `write of 2 coil at 5`."""
    if isinstance(request, ReadRequest):
        return f"read of {request.count} {request.table.value} at {request.address}"
    return f"write of {len(request.values)} {request.table.value} at {request.address}"


def check_refusal(where: str, stats: BusStats, unit: int, what: str, function: int, reply: bytes) -> None:
    """DeviceError(code), counted for the unit, when `reply` is an exception reply to `function`."""
    code = exception_code(reply, function)
    if code is not None:
        stats.count(stats.exceptions, unit)
        raise DeviceError(f"{where}: unit {unit} refused {what}: exception {describe_exception(code)}", code=code)


def misfit(where: str, stats: BusStats, unit: int, what: str, exc: BadReply) -> FrameError:
    """The FrameError, counted, for a reply that does not answer its request (the link stays up)."""
    stats.frame_errors += 1
    return FrameError(f"{where}: unit {unit} answered {what} with a reply that does not fit: {exc}")


class PduRunner:
    """Runs requests one transaction each, in order; stops at the first failure.

    `broadcast`: unit 0 is the broadcast address (RTU): writes to it are unanswered, reads are refused before
    anything is sent. Otherwise (Modbus TCP/UDP) unit 0 is an ordinary unit id.
    """

    def __init__(self, where: str, stats: BusStats, transact: Transact, *, broadcast: bool) -> None:
        self._where = where
        self._stats = stats
        self._transact = transact
        self._broadcast = broadcast

    async def read(self, unit: int, plan: Sequence[ReadRequest], timeout: float | None) -> RegisterImage:
        """Every request of a read plan; the image holds each word or bit (0/1) read."""
        if self._broadcast and unit == 0:
            raise ValueError("unit 0 is the broadcast address: nothing answers a read")
        image: dict[tuple[Table, int], int] = {}
        for request in plan:
            what = describe(request)
            reply = await self._call(unit, read_pdu(request), what, timeout)
            if reply is None:
                raise FrameError(f"{self._where}: unit {unit} sent no reply to {what}")
            try:
                values = read_values(request, reply)
            except BadReply as exc:
                raise self._bad(unit, what, exc) from None
            for i, value in enumerate(values):
                image[(request.table, request.address + i)] = value
        return image

    async def write(self, unit: int, batch: Sequence[WriteRequest], timeout: float | None) -> None:
        """Every write request in order (earlier ones stay written when a later one fails)."""
        for request in batch:
            what = describe(request)
            pdu = write_pdu(request)
            reply = await self._call(unit, pdu, what, timeout)
            if reply is None:
                continue  # a broadcast: sent, unanswered
            try:
                check_write(pdu, reply)
            except BadReply as exc:
                raise self._bad(unit, what, exc) from None

    async def _call(self, unit: int, pdu: bytes, what: str, timeout: float | None) -> bytes | None:
        reply = await self._transact(unit, pdu, what, timeout)
        if reply is not None:
            check_refusal(self._where, self._stats, unit, what, pdu[0], reply)
        return reply

    def _bad(self, unit: int, what: str, exc: BadReply) -> FrameError:
        return misfit(self._where, self._stats, unit, what, exc)
