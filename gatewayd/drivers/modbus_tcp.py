"""Modbus TCP driver: one pymodbus asyncio connection per bus, requests serialized and timed here.

What this driver takes from pymodbus 3.16 and what it does itself:

- pymodbus frames requests, matches replies by transaction id and decodes PDUs. Its own auto-reconnect
  (`reconnect_delay=0`) and retries (`retries=0`) are off, and its timeout is pushed out of the way: the
  runtime owns reconnecting (with `gatewayd.drivers.backoff`), and this driver times every request itself.
- One asyncio.Lock serializes the requests of every caller on the connection; at most one is on the wire.
- Timeouts are per request: `read(..., timeout=)` / `write(..., timeout=)`, else the bus's `timeout`. The
  connect attempt is bounded by the bus's timeout.
- A request that times out leaves its reply possibly still on the way. A late reply must never be taken
  for the answer to the next request (a pymodbus server that answers late even stamps the *next*
  request's transaction id on it), so on a timeout the driver closes the connection and raises
  DeviceTimeout; the next request dials a fresh connection first (one attempt: if that fails it raises
  TransportError and the runtime backs off). `connected` is False in between.
- Outcomes: an exception response -> DeviceError(code), the link stays up; no answer in time ->
  DeviceTimeout; refused, unreachable, lost (also mid-request) or a reply that does not fit the request
  -> TransportError, the connection is closed and the next request raises TransportError until
  `connect()` succeeds.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from pymodbus import ModbusException
from pymodbus.client import AsyncModbusTcpClient
from pymodbus.constants import ExcCodes

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.errors import DeviceError, DeviceTimeout, TransportError
from gatewayd.model import ModbusTcpBus, Table

# pymodbus's own response timeout, far beyond any per-request timeout so that ours always fires first.
_FAR = 3600.0

# Read function per table: (client method name, function code).
_READS: dict[Table, tuple[str, int]] = {
    Table.COIL: ("read_coils", 1),
    Table.DISCRETE: ("read_discrete_inputs", 2),
    Table.HOLDING: ("read_holding_registers", 3),
    Table.INPUT: ("read_input_registers", 4),
}

# Write function per (table, single): (client method name, function code).
_WRITES: dict[tuple[Table, bool], tuple[str, int]] = {
    (Table.COIL, True): ("write_coil", 5),
    (Table.COIL, False): ("write_coils", 15),
    (Table.HOLDING, True): ("write_register", 6),
    (Table.HOLDING, False): ("write_registers", 16),
}

_Call = Callable[[AsyncModbusTcpClient], Awaitable[Any]]
# What is wrong with a reply that has the right function code (None: nothing), e.g. a short register list.
_Check = Callable[[Any], str | None]


class ModbusTcpDriver:
    """The link to one Modbus TCP server, shared by every unit id behind it (a PLC, a gateway to RTU)."""

    def __init__(self, bus: ModbusTcpBus) -> None:
        self._bus = bus
        self._where = f"{bus.name} ({bus.host}:{bus.port})"
        self._lock = asyncio.Lock()
        self._client: AsyncModbusTcpClient | None = None
        self._lost: asyncio.Future[None] | None = None
        self._redial = False

    @property
    def bus(self) -> ModbusTcpBus:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether a TCP connection is up now (False after the peer closed it or a request timed out)."""
        return self._client is not None and bool(self._client.connected)

    async def connect(self) -> None:
        """Open the connection (a no-op when up). Raises TransportError when refused or not up in time."""
        async with self._lock:
            await self._dial()

    async def close(self) -> None:
        """Close the connection; a request in flight fails at once with TransportError."""
        self._drop()
        self._redial = False

    async def __aenter__(self) -> ModbusTcpDriver:
        await self.connect()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def read(self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None) -> RegisterImage:
        """Run every request of a read plan in order; the image holds each word or bit (0/1) read."""
        image: dict[tuple[Table, int], int] = {}
        for request in plan:
            values = await self._read_one(unit, request, timeout)
            table, start = request.table, request.address
            image.update(zip([(table, start + i) for i in range(len(values))], values, strict=True))
        return image

    async def write(self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None) -> None:
        """Run every write request in order; stops at the first failure (earlier ones stay written)."""
        for request in batch:
            await self._write_one(unit, request, timeout)

    # -----------------------------------------------------------------------------------------------------------

    async def _read_one(self, unit: int, request: ReadRequest, timeout: float | None) -> list[int]:
        method, fc = _READS[request.table]

        def what() -> str:
            return f"read of {request.count} {request.table.value} at {request.address}"

        def call(client: AsyncModbusTcpClient) -> Awaitable[Any]:
            read: Callable[..., Awaitable[Any]] = getattr(client, method)
            return read(request.address, count=request.count, device_id=unit)

        def wrong(response: Any) -> str | None:
            got = len(response.bits if request.table.is_bits else response.registers)
            short = got < request.count or (not request.table.is_bits and got != request.count)
            return f"{got} values" if short else None

        response = await self._request(unit, fc, what, call, timeout, wrong)
        values = response.bits if request.table.is_bits else response.registers
        return [int(v) for v in values[: request.count]]

    async def _write_one(self, unit: int, request: WriteRequest, timeout: float | None) -> None:
        if not request.table.writable:
            raise ValueError(f"the {request.table.value} table is read-only")
        if request.single and len(request.values) != 1:
            raise ValueError(f"a single write carries one value, not {len(request.values)}")
        address, values = request.address, request.values

        def what() -> str:
            return f"write of {len(values)} {request.table.value} at {address}"
        method, fc = _WRITES[(request.table, request.single)]
        payload: object
        if request.table is Table.COIL:
            payload = bool(values[0]) if request.single else [bool(v) for v in values]
        else:
            payload = values[0] if request.single else list(values)

        def call(client: AsyncModbusTcpClient) -> Awaitable[Any]:
            write: Callable[..., Awaitable[Any]] = getattr(client, method)
            return write(address, payload, device_id=unit)

        def wrong(response: Any) -> str | None:
            return None if response.address == address else f"an acknowledgement for address {response.address}"

        await self._request(unit, fc, what, call, timeout, wrong)

    async def _request(
        self, unit: int, fc: int, what: Callable[[], str], call: _Call, timeout: float | None, wrong: _Check
    ) -> Any:
        """One transaction under the lock, with the outcome mapped to our errors (see the module docstring).

        The pymodbus call is awaited directly under a deadline (no extra task per request); a connection
        that drops meanwhile moves the deadline to now, since pymodbus 3.16 does not fail the pending request."""
        limit = self._bus.timeout if timeout is None else timeout
        async with self._lock:
            if not self.connected:
                if not self._redial:
                    raise TransportError(f"{self._where}: not connected")
                await self._dial()
            assert self._client is not None and self._lost is not None
            lost = self._lost
            loop = asyncio.get_running_loop()
            try:
                async with asyncio.timeout(limit) as deadline:

                    def on_lost(_: asyncio.Future[None]) -> None:
                        if not deadline.expired():
                            deadline.reschedule(loop.time())

                    lost.add_done_callback(on_lost)
                    try:
                        response = await call(self._client)
                    finally:
                        lost.remove_done_callback(on_lost)
            except TimeoutError:
                was_lost = lost.done()
                self._drop()
                if was_lost:
                    raise TransportError(f"{self._where}: connection lost during {what()}") from None
                self._redial = True
                raise DeviceTimeout(
                    f"{self._where}: unit {unit} did not answer {what()} within {limit * 1000:.0f} ms"
                ) from None
            except asyncio.CancelledError:
                # Our caller gave up: the request may still be answered, so this connection is spoilt.
                self._drop()
                self._redial = True
                raise
            except ModbusException as exc:
                self._drop()
                raise TransportError(f"{self._where}: {what()} failed: {exc}") from exc
            return self._checked(unit, fc, what, response, wrong)

    def _checked(self, unit: int, fc: int, what: Callable[[], str], response: Any, wrong: _Check) -> Any:
        if response.isError():
            code = int(response.exception_code)
            raise DeviceError(f"{self._where}: unit {unit} refused {what()}: exception {_describe(code)}", code=code)
        if response.function_code != fc:
            self._drop()
            raise TransportError(
                f"{self._where}: unit {unit} answered {what()} with function {response.function_code}, not {fc}"
            )
        if (mismatch := wrong(response)) is not None:
            self._drop()
            raise TransportError(f"{self._where}: unit {unit} answered {what()} with {mismatch}")
        return response

    async def _dial(self) -> None:
        if self.connected:
            return
        self._drop()
        lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def on_link(up: bool) -> None:
            if not up and not lost.done():
                lost.set_result(None)

        bus = self._bus
        client = AsyncModbusTcpClient(
            bus.host,
            port=bus.port,
            name=f"gatewayd:{bus.name}",
            reconnect_delay=0,
            timeout=_FAR,
            retries=0,
            trace_connect=on_link,
        )
        try:
            async with asyncio.timeout(bus.timeout):
                up = await client.connect()
        except TimeoutError:
            client.close()
            raise TransportError(f"{self._where}: no connection within {bus.timeout * 1000:.0f} ms") from None
        except asyncio.CancelledError:
            client.close()
            raise
        if not up:
            client.close()
            raise TransportError(f"{self._where}: connection refused or host unreachable")
        # Our own deadline bounds every request (see _request); pymodbus's per-response wait_for would only
        # add a second timer to the loop's heap per request, so its response timeout is switched off once
        # connected (wait_for(timeout=None) sets no timer). A new connection gets a new client.
        client.ctx.comm_params.timeout_connect = None  # type: ignore[assignment]  # None: wait_for without a timer
        self._client, self._lost, self._redial = client, lost, False

    def _drop(self) -> None:
        client, lost = self._client, self._lost
        self._client = self._lost = None
        if client is not None:
            client.close()
        if lost is not None and not lost.done():
            lost.set_result(None)


def _describe(code: int) -> str:
    try:
        return f"{code} ({ExcCodes(code).name.lower().replace('_', ' ')})"
    except ValueError:
        return str(code)
