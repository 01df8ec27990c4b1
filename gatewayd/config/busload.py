"""How much of a Modbus RTU line's time its devices' polls need, worst case: bytes on the wire plus silences.

Pure arithmetic on the model (no IO, no clock), so `gatewayctl validate` warns with it and the runtime's
status can show the same figures next to the measured ones. Per device and poll:

- the reads of its read plan (`gatewayd.codecs.modbus.plan_reads` over its to_ros fields, as the runtime
  polls them): request 8 bytes, response 5 + 2n bytes for n registers or 5 + ceil(n/8) for n bits;
- the worst-case writes of each to_device segment — every commanded field changing in the same poll,
  coalesced as the runtime writes them (`plan_writes`): FC5/FC6 8 bytes each way; FC15 9 + ceil(n/8) and
  FC16 9 + 2n bytes out, 8 back. Constant fields (`value:`) are written only when outputs are restored and
  are not counted. A broadcast (unit 0) gets no response.

A transaction takes (request + response bytes) × bits per character / baud rate, plus one inter-frame silence
per frame (`ModbusRtuBus.frame_gap`: the end of the request, the end of the response), plus a turnaround
allowance for the device to start its reply (`reply`, DEFAULT_REPLY = 1 ms). A broadcast takes its request,
one silence and the bus's broadcast `turnaround` (the quiet time the master keeps so every slave has handled
it). Utilisation is the sum over devices of time per poll / poll period.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import ceil

from gatewayd.codecs.modbus import ReadRequest, WriteRequest, plan_reads, plan_writes, type_span
from gatewayd.model import Device, Direction, ModbusRtuBus, Segment, Table

DEFAULT_REPLY = 0.001
WARN_ABOVE = 1.0  # the polls cannot all be met
NOTE_ABOVE = 0.7  # little room for retries, slow replies and the scheduler's own gaps

READ_REQUEST = 8  # unit, function, address (2), count (2), CRC (2)
READ_RESPONSE = 5  # unit, function, byte count, CRC (2), then the data
WRITE_SINGLE = 8  # FC5/FC6 request, and its echo: unit, function, address (2), value (2), CRC (2)
WRITE_MULTIPLE = 9  # FC15/FC16 request: unit, function, address (2), count (2), byte count, CRC (2), then data
WRITE_RESPONSE = 8  # FC15/FC16 response: unit, function, address (2), count (2), CRC (2)
BROADCAST = 0


@dataclass(frozen=True, slots=True)
class Transaction:
    """One request and its response, in bytes on the wire (response 0: a broadcast, nobody answers)."""

    request: int
    response: int

    @property
    def frames(self) -> int:
        return 2 if self.response else 1


@dataclass(frozen=True, slots=True)
class DeviceLoad:
    """What one device asks of the line each poll, at worst."""

    device: str
    poll: float
    reads: tuple[Transaction, ...]
    writes: tuple[Transaction, ...]
    read_seconds: float
    write_seconds: float

    @property
    def seconds(self) -> float:
        """Line time one poll needs at worst (reads and worst-case writes)."""
        return self.read_seconds + self.write_seconds

    @property
    def share(self) -> float:
        """Fraction of the line's time this device needs at worst (1.0 = all of it)."""
        return self.seconds / self.poll

    @property
    def read_share(self) -> float:
        """Fraction of the line's time its reads alone need."""
        return self.read_seconds / self.poll

    @property
    def transactions(self) -> int:
        """Transactions per poll."""
        return len(self.reads) + len(self.writes)


@dataclass(frozen=True, slots=True)
class BusLoad:
    """The estimate for one RTU line: its timing and each device's figures."""

    bus: str
    baudrate: int
    bits_per_char: int
    frame_gap: float
    reply: float
    devices: tuple[DeviceLoad, ...]

    @property
    def utilisation(self) -> float:
        """Fraction of the line's time all polls need at worst; above 1.0 they cannot all be met."""
        return sum(d.share for d in self.devices)

    @property
    def read_utilisation(self) -> float:
        """Fraction of the line's time the reads alone need (no command changing)."""
        return sum(d.read_share for d in self.devices)

    @property
    def transactions_per_second(self) -> float:
        """Transactions per second the polls ask for, at worst."""
        return sum(d.transactions / d.poll for d in self.devices)


def estimate(bus: ModbusRtuBus, devices: Sequence[Device], reply: float = DEFAULT_REPLY) -> BusLoad:
    """The worst-case load of the devices on `bus` (devices on other buses are ignored); `reply` is the
    turnaround allowance for a device to start answering."""
    loads = tuple(_device(bus, d, reply) for d in devices if d.bus == bus.name)
    return BusLoad(bus.name, bus.baudrate, bus.bits_per_char, bus.frame_gap, reply, loads)


def duration(bus: ModbusRtuBus, transaction: Transaction, reply: float = DEFAULT_REPLY) -> float:
    """Seconds one transaction holds the line: its bytes, a silence per frame, and the reply allowance (the
    bus's broadcast turnaround for a broadcast)."""
    wire = (transaction.request + transaction.response) * bus.char_time
    return wire + transaction.frames * bus.frame_gap + (reply if transaction.response else bus.turnaround)


def read_transaction(request: ReadRequest) -> Transaction:
    """Bytes of a read (FC1 to FC4) and its response."""
    data = ceil(request.count / 8) if request.table.is_bits else 2 * request.count
    return Transaction(READ_REQUEST, READ_RESPONSE + data)


def write_transaction(request: WriteRequest, broadcast: bool = False) -> Transaction:
    """Bytes of a write (FC5, FC6, FC15 or FC16) and its response (none for a broadcast)."""
    if request.single:
        out, back = WRITE_SINGLE, WRITE_SINGLE
    else:
        n = len(request.values)
        out, back = WRITE_MULTIPLE + (ceil(n / 8) if request.table.is_bits else 2 * n), WRITE_RESPONSE
    return Transaction(out, 0 if broadcast else back)


def worst_writes(device: Device, segment: Segment) -> tuple[WriteRequest, ...]:
    """The requests of one look at a to_device segment in which every commanded field changed."""
    words: dict[tuple[Table, int], int] = {}
    for f in segment.fields:
        if f.target is None or f.constant is not None:
            continue
        for address in range(f.target.address, f.target.address + type_span(f.type, f.target)):
            words[(f.target.table, address)] = 0
    return plan_writes(words, write_fc=device.write_fc) if words else ()


def _device(bus: ModbusRtuBus, device: Device, reply: float) -> DeviceLoad:
    fields = [f for s in device.segments if s.direction is Direction.TO_ROS for f in s.fields]
    reads = tuple(read_transaction(r) for r in plan_reads(fields, max_gap=device.max_gap))
    broadcast = device.unit_id == BROADCAST
    writes = tuple(
        write_transaction(w, broadcast)
        for s in device.segments
        if s.direction is Direction.TO_DEVICE
        for w in worst_writes(device, s)
    )
    read_seconds = sum(duration(bus, t, reply) for t in reads)
    write_seconds = sum(duration(bus, t, reply) for t in writes)
    return DeviceLoad(device.name, device.poll, reads, writes, read_seconds, write_seconds)
