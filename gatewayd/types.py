"""The Protocols that join gatewayd's parts: what a driver must offer the runtime."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.model import Device, Quality, Result, Value


class TrafficStats(Protocol):
    """A driver's counters of its bus traffic (requests, errors per kind, utilisation), as `status` shows them."""

    def as_json(self, now: float | None = None) -> dict[str, object]: ...


class RegisterDriver(Protocol):
    """A register-oriented bus link (Modbus TCP, RTU, RTU over TCP, UDP), shared by the devices on that bus.

    The constructor only stores its typed bus config; IO starts in `connect()`. Methods raise
    `TransportError` (link down: the caller reconnects with backoff), `DeviceTimeout` or `DeviceError`
    (the link stays up). `timeout` applies per request (default: the bus's). Requests of concurrent
    callers are serialized by the driver. `stats`: its traffic, shown by `gatewayctl status` for every bus.
    """

    @property
    def connected(self) -> bool: ...

    @property
    def stats(self) -> TrafficStats: ...

    async def connect(self) -> None: ...

    async def read(
        self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None
    ) -> RegisterImage: ...

    async def write(
        self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None
    ) -> None: ...

    async def close(self) -> None: ...


# -- every device, whatever it speaks: the driver contract of the one device task ----------------------------
#
# A register device (Modbus TCP/UDP/RTU) is one more SampleDriver: gatewayd/runtime/registers.py puts its read
# plan and writes behind this contract over a RegisterDriver above.


class Sink(Protocol):
    """Where a device's driver hands what it learned; called on the event loop thread only, never blocks.

    `publish(values, stamp)`: a consistent set of values keyed by `Point.key` (one BMS reply, one PDO, one
    SYNC cycle's snapshot), taken at wall-clock `stamp` (seconds; None: now). Every to_ros field whose point
    has one of these keys is updated; each segment touched is packed and published at once, GOOD. A key no
    field uses is ignored, but every call says the device was heard (its misses end, it is GOOD).
    `publish_segment(segment, values, stamp)`: one whole to_ros segment by field name (a register device's
    decoded read plan), published at once, GOOD. `lost(quality, reason)`: the device stopped answering or
    vanished (COMM_LOST), or reports an error of its own (DEVICE_ERROR); its to_ros segments say so until the
    next publish. `outputs_dropped(reason)`: the device no longer holds the commands it was sent (a drive
    halted, faulted, rebooted, or was enabled from zero): the next command is sent again even if its value is
    unchanged, so a result of APPLIED keeps meaning the device has that value. `restore_outputs(reason)`: the
    device dropped its outputs and settings by itself (an I/O module's communication watchdog expired): at the
    next cycle its constants, safe values and the level commands of this run are written again, exactly as after
    a loss of contact. `deadline`: loop time at which the device's next poll is due (a driver on a shared
    serial line orders its turns by it).
    """

    @property
    def deadline(self) -> float: ...

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None: ...

    def publish_segment(self, segment: str, values: Mapping[str, Value], stamp: float | None = None) -> None: ...

    def lost(self, quality: Quality, reason: str) -> None: ...

    def outputs_dropped(self, reason: str) -> None: ...

    def restore_outputs(self, reason: str) -> None: ...


class SampleDriver(Protocol):
    """One device on its bus: it produces named values and carries named commands.

    The runtime (gatewayd/runtime/device.py) owns segments, quality, stale_after, the deadman, range checks and
    safe values; the driver knows only its protocol. Methods raise `TransportError` (bus gone: the runtime
    marks COMM_LOST and reconnects with backoff), `DeviceTimeout`/`FrameError` (a miss: the device is backed off
    from the second in a row, three in a row are COMM_LOST) or `DeviceError` (DEVICE_ERROR; the commands still
    go out).

    - `start(sink)`: open/boot/configure the device (NMT, PDO mapping by SDO, a BMS's first request); from now
      on the driver may call the sink at any time from the loop (event-driven PDOs, a BMS that talks alone).
    - `cycle()`: called every `device.poll`: request/response exchanges (a register read plan, a BMS poll,
      SDO-polled values); may do nothing for event-driven devices. Publishes through the sink.
    - `command(segment, values)`: values keyed by `Point.key` (by field name for register fields), already
      range-checked (clamped or refused as the map says) and with the segment's safe values when the deadman
      fired; returns the Result once the device has them.
    - `halt(reason)`: the protocol's own safe state now (quick stop, zero velocity), beyond safe values:
      deadman expiry, shutdown, loss of the commanding side.
    - `close()`: release everything (threads, notifiers, the port); `status()`: JSON-ready counters.
    """

    async def start(self, sink: Sink) -> None: ...

    async def cycle(self) -> None: ...

    async def command(self, segment: str, values: Mapping[str, Value]) -> Result: ...

    async def halt(self, reason: str) -> None: ...

    async def close(self) -> None: ...

    def status(self) -> dict[str, Any]: ...


class SampleBus(Protocol):
    """A bus of devices (one UART, one CAN interface, one Modbus connection), shared by the devices on it.

    `open()` opens the port or interface (raises TransportError); `attach(device)` makes the device's
    driver on this bus (no IO); `close()` releases the bus after every device is closed. `up` says whether
    the bus is open now; `status()` gives its traffic counters.

    `reconnects_in_place`: True for a request/response master that holds no device state (Modbus over TCP,
    UDP or a serial line): the runtime re-makes a dropped connection between two exchanges under the running
    drivers, starting a driver does nothing to its device, and every request is bounded by its own timeout.
    False: after the bus fails a device's driver is closed and started again (a CANopen boot, a BMS
    handshake), which the device may not survive holding its outputs: they are restored after every start.
    """

    @property
    def reconnects_in_place(self) -> bool: ...

    @property
    def up(self) -> bool: ...

    async def open(self) -> None: ...

    def attach(self, device: Device) -> SampleDriver: ...

    async def close(self) -> None: ...

    def status(self) -> dict[str, Any]: ...
