"""Register devices (Modbus TCP, UDP, RTU, RTU over TCP) behind the one driver contract of gatewayd/types.py.

A `RegisterBus` is the `SampleBus` of a register bus: it holds the bus's `RegisterDriver` (the MBAP or RTU
master, one connection for every unit on it) and, on a Modbus RTU line, the `Arbiter` its devices take turns
on. It reconnects in place: the master holds no device state, so a connection re-made between two polls goes
unnoticed by the devices, and starting a device's driver does nothing to the device.

A `RegisterDevice` is the `SampleDriver` of one unit: its cycle reads the device's read plan (on a shared
serial line one earliest-deadline-first turn per request, by the sink's `deadline`, so a slow device's long
reads never hold the line for a whole cycle while a fast device waits), decodes each to_ros segment and
publishes it whole; a `restores_outputs` bit that turns true asks the runtime to restore the outputs. Its
command takes field values already range-checked by the Modbus codec (gatewayd/runtime/outputs.py), encodes
them into register words and writes them in as few requests as the codec plans, in turns too.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from gatewayd.codecs.modbus import (
    ReadRequest,
    RegisterImage,
    WriteRequest,
    decoder,
    encode,
    plan_reads,
    plan_writes,
)
from gatewayd.errors import DeviceError
from gatewayd.model import Bus, Device, Direction, Field, ModbusRtuBus, Result, Table, Value
from gatewayd.runtime.arbiter import Arbiter
from gatewayd.types import RegisterDriver, Sink

DECODE_ERRORS = (ValueError, OverflowError, struct.error)


def arbitrated(bus: Bus) -> bool:
    """Whether the devices of this bus take turns on one line (Modbus RTU over RS-485)."""
    return isinstance(bus, ModbusRtuBus)


def register_fields(device: Device) -> list[Field]:
    """The to_ros fields of a device that come from registers (those its read plan covers)."""
    return [f for s in device.segments if s.direction is Direction.TO_ROS for f in s.fields if f.source is not None]


class RegisterBus:
    """The SampleBus of a register bus: its master, shared by every unit on it, and its line's arbiter."""

    reconnects_in_place = True

    def __init__(self, bus: Bus, driver: RegisterDriver) -> None:
        self.bus = bus
        self.driver = driver
        self.arbiter = Arbiter() if arbitrated(bus) else None

    @property
    def up(self) -> bool:
        """Whether the master holds a usable connection right now."""
        return self.driver.connected

    async def open(self) -> None:
        await self.driver.connect()

    def attach(self, device: Device) -> RegisterDevice:
        timeout = device.timeout if device.timeout is not None else self.bus.timeout
        return RegisterDevice(device, self.driver, self.arbiter, timeout)

    async def close(self) -> None:
        await self.driver.close()

    def status(self) -> dict[str, Any]:
        """The master's traffic (part of the RegisterDriver contract) and the line's turns."""
        entry: dict[str, Any] = dict(self.driver.stats.as_json())
        if self.arbiter is not None:
            entry["turns"] = self.arbiter.grants
        return entry


Decoders = tuple[tuple[str, Callable[[RegisterImage], Value]], ...]


class RegisterDevice:
    """One unit of a register bus as a SampleDriver: read plan → decode → publish; commands → words → writes."""

    def __init__(self, device: Device, driver: RegisterDriver, arbiter: Arbiter | None, timeout: float) -> None:
        self.device = device
        self._driver = driver
        self._arbiter = arbiter
        self._timeout = timeout
        self._unit = device.unit_id
        self._plan = plan_reads(register_fields(device), max_gap=device.max_gap)
        self._to_ros: list[tuple[str, Decoders, tuple[str, ...]]] = [
            (s.name, tuple((f.name, decoder(f)) for f in s.fields if f.source is not None),
             tuple(f.name for f in s.fields if f.restores_outputs))
            for s in device.segments if s.direction is Direction.TO_ROS
        ]
        self._segments = {s.name: s for s in device.segments}
        self._restorer_seen: dict[tuple[str, str], bool] = {}
        self._sink: Sink | None = None

    async def start(self, sink: Sink) -> None:
        """Nothing to do on the device: the bus's master reaches it request by request."""
        self._sink = sink

    async def cycle(self) -> None:
        """The read plan, then every to_ros segment decoded and published whole. A device with nothing to read
        (a command-only module, a broadcast address) is heard only through its acknowledged writes: a cycle
        without traffic proves nothing."""
        sink = self._sink
        assert sink is not None
        if not self._plan:
            return
        image = await self._read(self._plan)
        for name, decoders, restorers in self._to_ros:
            try:
                values = {field: dec(image) for field, dec in decoders}
            except DECODE_ERRORS as exc:
                raise DeviceError(f"segment {name}: device sent a value that does not fit: {exc}") from exc
            sink.publish_segment(name, values)
            if restorers:
                self._watch_restorers(sink, name, restorers, values)

    def _watch_restorers(self, sink: Sink, segment: str, names: tuple[str, ...], values: Mapping[str, Value]) -> None:
        """A `restores_outputs` bit that turns true (the module's watchdog expired and dropped its outputs)."""
        for name in names:
            now_set = bool(values.get(name))
            key = (segment, name)
            if now_set and not self._restorer_seen.get(key, False):
                sink.restore_outputs(f"{segment}.{name} turned true")
            self._restorer_seen[key] = now_set

    async def _read(self, plan: Sequence[ReadRequest]) -> RegisterImage:
        arbiter = self._arbiter
        if arbiter is None:
            return await self._driver.read(self._unit, plan, timeout=self._timeout)
        assert self._sink is not None
        image: dict[tuple[Table, int], int] = {}
        for request in plan:
            async with arbiter.turn(self._sink.deadline):
                image.update(await self._driver.read(self._unit, (request,), timeout=self._timeout))
        return image

    async def command(self, segment: str, values: Mapping[str, Value]) -> Result:
        """Field values (by name) the Modbus codec already checked: encoded again into words (the same words:
        they are in range now), written; APPLIED once the device acknowledged every request."""
        seg = self._segments[segment]
        words: dict[tuple[Table, int], int] = {}
        for name, value in values.items():
            encoded = encode(seg.field(name), value)
            if encoded.result is Result.REFUSED:
                return Result.REFUSED
            words.update(encoded.words)
        await self._write(plan_writes(words, write_fc=self.device.write_fc))
        if self._sink is not None:
            self._sink.publish({})  # acknowledged (a broadcast: sent): the device is heard
        return Result.APPLIED

    async def _write(self, batch: Sequence[WriteRequest]) -> None:
        arbiter = self._arbiter
        if arbiter is None:
            await self._driver.write(self._unit, batch, timeout=self._timeout)
            return
        assert self._sink is not None
        for request in batch:
            async with arbiter.turn(self._sink.deadline):
                await self._driver.write(self._unit, (request,), timeout=self._timeout)

    async def halt(self, reason: str) -> None:
        """Nothing beyond the safe values: a register device has no stop of its own."""

    async def close(self) -> None:
        """Nothing of its own to release: the connection belongs to the bus."""
        self._sink = None

    def status(self) -> dict[str, Any]:
        """The unit and the size of its read plan (the traffic is the bus's)."""
        return {"unit": self._unit, "reads_per_poll": len(self._plan)}
