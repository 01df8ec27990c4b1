"""The Protocols that join gatewayd's parts: what a driver must offer the runtime."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest


class RegisterDriver(Protocol):
    """A register-oriented bus link (Modbus TCP, RTU, RTU over TCP, UDP), shared by the devices on that bus.

    The constructor only stores its typed bus config; IO starts in `connect()`. Methods raise
    `TransportError` (link down: the caller reconnects with backoff), `DeviceTimeout` or `DeviceError`
    (the link stays up). `timeout` applies per request (default: the bus's). Requests of concurrent
    callers are serialized by the driver.
    """

    @property
    def connected(self) -> bool: ...

    async def connect(self) -> None: ...

    async def read(
        self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None
    ) -> RegisterImage: ...

    async def write(
        self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None
    ) -> None: ...

    async def close(self) -> None: ...
