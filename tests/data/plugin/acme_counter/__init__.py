"""An out-of-tree bus kind: `kind: acme_counter` buses whose devices count up by `step` every poll.

Everything a kind owns, as a third party writes it: the bus's and the device's typed settings, their parsers
(with gatewayd's located-error helpers), the device's segment, the --expand writers and the driver.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gatewayd.config.durations import duration
from gatewayd.config.reading import Report, check_keys, get_duration, get_int, get_str
from gatewayd.config.yamlmarks import MapNode
from gatewayd.model import Device, DeviceProtocol, Direction, Field, Point, Prim, Result, Scalar, Segment
from gatewayd.protocols import BusKind
from gatewayd.types import SampleDriver, Sink

KIND = BusKind("acme_counter", "acme_counter:parse_bus", "acme_counter:CounterBus",
               parse_device="acme_counter:parse_device", render_device="acme_counter:render_device",
               render_bus="acme_counter:render_bus")


@dataclass(frozen=True, slots=True)
class AcmeBus:
    """The bus's typed settings."""

    name: str
    step: int = 1
    timeout: float = 0.5
    backoff_min: float = 0.1
    backoff_max: float = 1.0

    kind = "acme_counter"


@dataclass(frozen=True, slots=True)
class CounterSettings:
    """A counting device's own settings."""

    start: int = 0


def parse_bus(report: Report, name: str, kind: str, mapping: MapNode, path: str) -> AcmeBus | None:
    check_keys(report, mapping, path, ("kind", "step"))
    step = get_int(report, mapping, "step", path, 1, 1000)
    return AcmeBus(name, step or 1)


def parse_device(report: Report, name: str, node: MapNode, path: str, kind: str, context: Any) -> Device | None:
    check_keys(report, node, path, ("bus", "poll", "start", "segment"))
    bus = get_str(report, node, "bus", path, required=True)
    poll = get_duration(report, node, "poll", path) or 0.1
    start = get_int(report, node, "start", path, 0, 1_000_000)
    segment = get_str(report, node, "segment", path) or f"{name}_count"
    if bus is None:
        return None
    count = Field("count", Scalar(Prim.DINT), point=Point("count"))
    return Device(name, bus, 0, poll, (Segment(segment, Direction.TO_ROS, (count,)),),
                  protocol=DeviceProtocol("acme_counter", CounterSettings(start or 0)))


def render_bus(bus: AcmeBus) -> dict[str, Any]:
    return {"kind": bus.kind, "step": bus.step}


def render_device(device: Device) -> dict[str, Any]:
    settings = device.protocol.settings if device.protocol is not None else None
    assert isinstance(settings, CounterSettings)
    return {"bus": device.bus, "poll": duration(device.poll), "start": settings.start,
            "segment": device.segments[0].name}


class Counter:
    """The SampleDriver of one counting device."""

    def __init__(self, bus: AcmeBus, device: Device) -> None:
        settings = device.protocol.settings if device.protocol is not None else None
        assert isinstance(settings, CounterSettings)
        self._step = bus.step
        self.value = settings.start
        self._sink: Sink | None = None

    async def start(self, sink: Sink) -> None:
        self._sink = sink

    async def cycle(self) -> None:
        self.value += self._step
        if self._sink is not None:
            self._sink.publish({"count": self.value})

    async def command(self, segment: str, values: Mapping[str, Any]) -> Result:
        return Result.REFUSED

    async def halt(self, reason: str) -> None:
        pass

    async def close(self) -> None:
        self._sink = None

    def status(self) -> dict[str, Any]:
        return {"count": self.value}


class CounterBus:
    """The SampleBus of an acme_counter bus: nothing to open."""

    reconnects_in_place = False

    def __init__(self, bus: AcmeBus) -> None:
        self.bus = bus
        self.up = False

    async def open(self) -> None:
        self.up = True

    def attach(self, device: Device) -> SampleDriver:
        return Counter(self.bus, device)

    async def close(self) -> None:
        self.up = False

    def status(self) -> dict[str, Any]:
        return {"kind": self.bus.kind}
