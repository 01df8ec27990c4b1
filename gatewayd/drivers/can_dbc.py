"""Raw CAN devices described by a DBC file (`kind: can`): frames in by id, decoded at once; commands out cyclically.

    DbcBus (one CAN interface, through gatewayd.drivers.canio.CanLink)
      │  every received frame: one dict lookup by (id, extended) → the drivers that receive that message
      ▼
    DbcDevice (one device of the map)
      receive: the message's generated decoder (gatewayd.codecs.dbc) → sink.publish(values, frame stamp);
               the frames of one wake-up of the link are folded into one publish (canio.BatchSink)
               a frame whose length is not the DBC's is counted (wrong_length) and never published
      send:    per to_device segment, every `cycle` seconds, each of its messages that has been commanded,
               encoded from the latest values; `command()` updates them and sends at once; `halt()` sends
               them at once (the runtime has just written the safe values)

Before its first command a message is not sent at all (a charger without control frames stays off). Signals
a command did not give are encoded from their safe value, else from 0 brought into the signal's range.
The DBC is read again here (the map's parse checked it), as the model holds only where it is.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping
from typing import Any

import can
import structlog

from gatewayd.codecs.dbc import MessageCodec
from gatewayd.drivers.canio import BatchSink, CanLink
from gatewayd.errors import EncodeError, FrameError, GatewayError, TransportError
from gatewayd.model import CanBus, Device, Direction, Field, Quality, Result, Segment, Value
from gatewayd.protocols.dbc import DbcSettings
from gatewayd.types import Sink

log = structlog.get_logger()

EXTENDED = 1 << 31  # routing key bit of an extended (29-bit) id; CAN ids never use bit 31
Receiver = Callable[[can.Message], None]


def route_key(frame_id: int, extended: bool) -> int:
    """The dispatch key of a frame: its id, with bit 31 set for an extended id."""
    return frame_id | EXTENDED if extended else frame_id


class DbcBus:
    """The SampleBus of a `kind: can` bus: one python-can interface shared by the DBC devices on it."""

    reconnects_in_place = False  # a device's driver is started again after the interface returns

    def __init__(self, bus: CanBus) -> None:
        self.bus = bus
        self.link = CanLink.of(bus)
        self.unknown_frames = 0
        self._routes: dict[int, list[Receiver]] = {}
        self._devices: set[DbcDevice] = set()  # the started ones: told when the interface fails
        self.link.subscribe(self._dispatch)
        self.link.on_lost(self._lost)

    @property
    def up(self) -> bool:
        """Whether the interface is open and has not failed."""
        return self.link.up

    async def open(self) -> None:
        """Open the interface (TransportError if python-can cannot)."""
        await self.link.open()

    def attach(self, device: Device) -> DbcDevice:
        """The driver of one DBC device on this bus (no IO: it receives once started)."""
        return DbcDevice(device, self)

    async def close(self) -> None:
        """Release the interface."""
        await self.link.close()

    def status(self) -> dict[str, Any]:
        """The interface's counters, and frames no device receives."""
        return {**self.link.status(), "unknown_frames": self.unknown_frames}

    def join(self, device: DbcDevice) -> None:
        """A started device: told when the interface fails."""
        self._devices.add(device)

    def leave(self, device: DbcDevice) -> None:
        """A closed device."""
        self._devices.discard(device)

    def add_route(self, key: int, receiver: Receiver) -> None:
        """Hand frames of this key to `receiver` (on the loop)."""
        self._routes.setdefault(key, []).append(receiver)

    def remove_route(self, key: int, receiver: Receiver) -> None:
        """Stop handing frames of this key to `receiver`."""
        receivers = self._routes.get(key, [])
        if receiver in receivers:
            receivers.remove(receiver)
        if not receivers:
            self._routes.pop(key, None)

    def _dispatch(self, msg: can.Message) -> None:
        receivers = self._routes.get(msg.arbitration_id | EXTENDED if msg.is_extended_id else msg.arbitration_id)
        if receivers is None:
            self.unknown_frames += 1
            return
        for receive in receivers:
            receive(msg)

    def _lost(self, error: TransportError) -> None:
        for device in list(self._devices):
            device.bus_lost(str(error))


class _Outgoing:
    """One to_device segment's messages: latest values, which messages were commanded, the cyclic timer."""

    def __init__(self, segment: Segment, codecs: list[MessageCodec]) -> None:
        self.segment = segment
        self.codecs = codecs
        self.values: dict[str, Value] = {
            f.point.key: _default(f) for f in segment.fields if f.point is not None
        }
        self.armed: set[str] = set()
        self.timer: asyncio.TimerHandle | None = None
        self.due = 0.0


def _messages_of(segment: Segment) -> list[str]:
    """The DBC messages a segment's fields come from (points `Message.Signal`), in order."""
    return list(dict.fromkeys(f.point.key.split(".", 1)[0] for f in segment.fields if f.point is not None))


def _default(field: Field) -> Value:
    """What a signal carries until commanded: its safe value, else 0 brought into its range."""
    if field.safe is not None:
        return field.safe
    zero = 0.0
    if field.minimum is not None and zero < field.minimum:
        zero = field.minimum
    if field.maximum is not None and zero > field.maximum:
        zero = field.maximum
    return zero


class DbcDevice:
    """The SampleDriver of one DBC device: publishes each received message at once, sends its commands."""

    def __init__(self, device: Device, bus: DbcBus) -> None:
        self.device = device
        self._bus = bus
        settings = device.protocol.settings if device.protocol is not None else None
        if not isinstance(settings, DbcSettings):
            raise GatewayError(f"device {device.name} has no DBC file")
        self._codecs: Mapping[str, MessageCodec] = settings.messages
        self._receivers: list[tuple[int, Receiver]] = []
        self._out: dict[str, _Outgoing] = {}
        self._sink: Sink | None = None
        self._batch: BatchSink | None = None
        self._lost: str | None = None
        self.received: dict[str, int] = {}
        self.wrong_length = 0
        self.undecodable = 0
        self.sent = 0
        self.send_errors = 0
        self._log = log.bind(device=device.name)

    # -- lifecycle ------------------------------------------------------------------------------------------

    async def start(self, sink: Sink) -> None:
        """Compile the DBC's messages and start receiving; command segments send once commanded."""
        await self.close()
        self._batch = BatchSink(sink, self._bus.link)  # a burst's frames of one message: one publish
        sink = self._sink = self._batch
        self._lost = None
        self._bus.join(self)
        for name in self._incoming():
            codec = self._codec(name)
            receiver = self._receiver(codec, sink)
            key = route_key(codec.frame_id, codec.extended)
            self._bus.add_route(key, receiver)
            self._receivers.append((key, receiver))
        for segment in self.device.segments:
            if segment.direction is Direction.TO_DEVICE:
                self._out[segment.name] = _Outgoing(segment, [self._codec(n) for n in _messages_of(segment)])

    def _incoming(self) -> list[str]:
        names: dict[str, None] = {}
        for segment in self.device.segments:
            if segment.direction is Direction.TO_ROS:
                names.update(dict.fromkeys(_messages_of(segment)))
        return list(names)

    def _codec(self, name: str) -> MessageCodec:
        codec = self._codecs.get(name)
        if codec is None:
            raise GatewayError(f"device {self.device.name}: the DBC file has no message {name}")
        return codec

    def _receiver(self, codec: MessageCodec, sink: Sink) -> Receiver:
        """The per-frame hot path for one message: decode, publish; bad frames only counted."""
        decode, publish, name = codec.decode, sink.publish, codec.name
        counts = self.received
        counts[name] = 0

        def receive(msg: can.Message) -> None:
            try:
                values = decode(msg.data)
            except FrameError as exc:
                self._bad_frame(codec, msg, exc)
                return
            counts[name] += 1
            publish(values, msg.timestamp or None)

        return receive

    def _bad_frame(self, codec: MessageCodec, msg: can.Message, exc: FrameError) -> None:
        first = self.wrong_length + self.undecodable == 0
        if len(msg.data) != codec.length:
            self.wrong_length += 1
        else:
            self.undecodable += 1
        if first:
            self._log.warning("bad frame", message=codec.name, error=str(exc))

    async def cycle(self) -> None:
        """Nothing to poll (frames arrive by themselves); TransportError once the interface has failed."""
        if self._lost is not None or not self._bus.up:
            raise TransportError(self._lost or f"CAN bus {self._bus.bus.name} is down")

    def bus_lost(self, reason: str) -> None:
        """The interface failed: to_ros segments COMM_LOST now; the next cycle raises, so the runtime reopens."""
        self._lost = reason
        if self._sink is not None:
            self._sink.lost(Quality.COMM_LOST, reason)

    async def close(self) -> None:
        """Stop receiving and sending."""
        self._bus.leave(self)
        for key, receiver in self._receivers:
            self._bus.remove_route(key, receiver)
        self._receivers.clear()
        for out in self._out.values():
            if out.timer is not None:
                out.timer.cancel()
        self._out.clear()
        self._sink = None

    # -- commands -------------------------------------------------------------------------------------------

    async def command(self, segment: str, values: Mapping[str, Value]) -> Result:
        """Take the values into the segment's messages and send those now; REFUSED if one cannot be encoded."""
        out = self._out.get(segment)
        if out is None:
            raise GatewayError(f"{segment} is not a command segment of {self.device.name}")
        merged = {**out.values, **values}
        touched = {key.split(".", 1)[0] for key in values}
        frames: list[tuple[MessageCodec, bytes]] = []
        try:
            for codec in out.codecs:
                if codec.name in touched or codec.name in out.armed:
                    frames.append((codec, codec.encode(merged)))
        except EncodeError as exc:
            self._log.warning("command not encodable", segment=segment, error=str(exc))
            return Result.REFUSED
        out.values = merged
        out.armed |= touched
        for codec, data in frames:
            self._send(codec, data)
        self._arm_timer(out)
        return Result.APPLIED

    async def halt(self, reason: str) -> None:
        """Send every commanded message now, with the values the runtime has just made safe."""
        self._log.info("halt", reason=reason)
        for out in self._out.values():
            self._send_all(out)

    def _send(self, codec: MessageCodec, data: bytes) -> None:
        try:
            self._bus.link.send(codec.frame_id, data, extended=codec.extended)
        except TransportError:
            self.send_errors += 1
            raise
        self.sent += 1

    def _send_all(self, out: _Outgoing) -> None:
        for codec in out.codecs:
            if codec.name in out.armed:
                self._send(codec, codec.encode(out.values))

    def _arm_timer(self, out: _Outgoing) -> None:
        """Start the cyclic sending of a segment (once); each tick is due one cycle after the previous one."""
        period = out.segment.cycle
        if period is None or out.timer is not None:
            return
        loop = asyncio.get_running_loop()
        out.due = loop.time() + period

        def tick() -> None:
            out.timer = None
            with contextlib.suppress(TransportError):  # counted in _send; cycle() reports the failure
                self._send_all(out)
            now = loop.time()
            out.due = max(out.due + period, now)
            out.timer = loop.call_at(out.due, tick)

        out.timer = loop.call_at(out.due, tick)

    def status(self) -> dict[str, Any]:
        """Frames received per message, publishes folded into a later one of the same batch (their frames are
        delivered), bad frames, frames sent and send errors."""
        return {"received": dict(self.received), "coalesced": self._batch.coalesced if self._batch else 0,
                "wrong_length": self.wrong_length,
                "undecodable": self.undecodable, "sent": self.sent, "send_errors": self.send_errors}
