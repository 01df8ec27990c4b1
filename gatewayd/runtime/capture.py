"""Captures of a bus's traffic for bug reports (`gatewayctl capture BUS --seconds N -o FILE`), taken inside the
daemon where the frames already pass and streamed over the control socket: no second opener of the port.

    captures = Captures(links, config)        # the Gateway's links by bus name, and its map (both called anew)
    reply = captures.start(request)           # an error reply, or a Capture: a control-socket Stream

One tap per kind of edge, not per driver: the TCP/UDP edges (`drivers/transport.py`, under the MBAP master and
RTU over TCP), the serial edge (`drivers/serial_edge.py`, under the RTU master and the UART lines) and the CAN
link (`drivers/canio.py`). Each has a `tap` attribute, None unless a capture runs: off, the hot path pays one
attribute check per frame. A capture sets it to its own method, which stamps the frame (wall clock) and appends
it to a bounded queue; a full queue (a client that does not keep up, or a flood) drops the frame and counts it.
Nothing in the tap waits, writes or logs, so a capture can never block or slow a bus. The CAN link calls the
tap for sent frames from canopen's SDO worker thread too: a deque's append is thread-safe.

The stream (`lines`) is: an acknowledgement naming the bus, its kind and how to frame its bytes (`framing`),
then every FLUSH seconds one line with the frames queued since (`{"f": [...]}`), then an end line with the
counts and why it ended: its seconds passed (at most MAX_SECONDS), the client hung up or asked to stop, the
daemon stops, or a reload replaced the bus. The tap is removed in every case (`close`). The daemon writes no
file: gatewayctl does (`gatewayd/ctl/capture.py`), and frames the bytes there.

Limits: at most MAX_CAPTURES at once (each holds one control-socket client slot), one per bus; a request naming
an unknown bus, a bus nothing runs on, or seconds that are not a number in (0, MAX_SECONDS] gets an error reply.
"""

from __future__ import annotations

import asyncio
import collections
import json
import math
import time
from collections.abc import AsyncGenerator, Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import structlog

from gatewayd.model import Config, ModbusRtuBus, SerialBus
from gatewayd.runtime.link import BusLink

log = structlog.get_logger()

MAX_SECONDS = 3600.0  # the longest capture
MAX_CAPTURES = 4  # at once, one per bus at most (the control socket serves 16 clients)
QUEUE_LIMIT = 8192  # frames held between two flushes (16,000 a second: a saturated 1 Mbit/s CAN bus is ~8,000)
QUEUE_BYTES = 1 << 20  # bytes held between two flushes (a serial read may hold up to 8 KiB)
# Seconds between two lines of frames: each flush costs a wake-up, an encoding and a write. Measured on the demo
# map with four buses captured (tools/bench/loops.py's warm_demo, 3 x 20 s): the daemon's CPU 1.22x that without
# a capture at 0.1 s, 1.06x at 0.5 s.
FLUSH = 0.5
LINE_FRAMES = 1024  # frames per streamed line at most ...
LINE_BYTES = 256 * 1024  # ... and about this many bytes of hex (gatewayctl reads lines of up to 4 MiB)

CAN_KINDS = frozenset({"can", "canopen"})
FRAMINGS = {"modbus_tcp": "mbap", "modbus_udp": "mbap_udp", "modbus_rtu": "rtu", "modbus_rtu_over_tcp": "rtu"}
SERIAL_FRAMINGS = frozenset({"jbd", "daly"})  # UART protocols whose frames the client can check on its own


@runtime_checkable
class TapPoint(Protocol):
    """Where a bus's frames pass: an edge, a CAN link, or a driver that hands its tap to each edge it opens."""

    tap: Any  # transport.ByteTap or canio.FrameTap; None while no capture runs


def tap_point(link: BusLink) -> TapPoint | None:
    """The tap point under a bus link: a register bus's master (`RegisterBus.driver`), a CAN bus's `CanLink`
    (`link`), a UART line's serial edge (`SerialLine.edge`); None for a driver without one (an entry point)."""
    for name in ("driver", "link", "edge"):
        inner = getattr(link.driver, name, None)
        if isinstance(inner, TapPoint):
            return inner
    return None


class CaptureRefused(ValueError):
    """A capture request that cannot be served; `code` says which kind (unknown_bus, bad_request, busy)."""

    def __init__(self, code: str, message: str, **extra: Any) -> None:
        super().__init__(message)
        self.code = code
        self.extra = extra

    def reply(self) -> dict[str, Any]:
        """The error reply for the control socket."""
        return {"ok": False, "error": str(self), "code": self.code, **self.extra}


def framing(config: Config, bus_name: str) -> str:
    """How the client frames a bus's bytes: mbap, mbap_udp, rtu, can, the UART protocol of its devices (jbd,
    daly) or raw (frames devices, or devices of several protocols on one line)."""
    bus = config.bus(bus_name)
    if bus.kind in CAN_KINDS:
        return "can"
    if bus.kind in FRAMINGS:
        return FRAMINGS[bus.kind]
    kinds = {d.protocol.kind for d in config.devices if d.bus == bus_name and d.protocol is not None}
    return kinds.pop() if len(kinds) == 1 and kinds <= SERIAL_FRAMINGS else "raw"


def _seconds(value: object) -> float:
    """A request's seconds, in (0, MAX_SECONDS]; CaptureRefused for anything else (NaN, a 400-digit integer)."""
    seconds = math.nan
    if isinstance(value, int | float) and not isinstance(value, bool):
        try:
            seconds = float(value)
        except OverflowError:  # an integer beyond any float
            seconds = math.inf
    if not 0 < seconds <= MAX_SECONDS:
        raise CaptureRefused("bad_request", f"seconds must be a number in (0, {MAX_SECONDS:g}], not {repr(value)[:40]}")
    return seconds


class Captures:
    """The captures running in one daemon, bounded in number; `start` answers a control-socket request."""

    def __init__(self, links: Callable[[], Mapping[str, BusLink]], config: Callable[[], Config],
                 limit: int = MAX_CAPTURES) -> None:
        self._links = links
        self._config = config
        self._limit = limit
        self.running: dict[str, Capture] = {}
        self.served = 0
        self.refused = 0

    def start(self, request: Mapping[str, Any]) -> dict[str, Any] | Capture:
        """A Capture (a control-socket Stream) for `{"cmd": "capture", "bus": NAME, "seconds": N}`, or an error
        reply saying what is wrong."""
        try:
            capture = self._start(request)
        except CaptureRefused as exc:
            self.refused += 1
            return exc.reply()
        self.served += 1
        return capture

    def _start(self, request: Mapping[str, Any]) -> Capture:
        config, links = self._config(), self._links()
        name = request.get("bus")
        buses = sorted(b.name for b in config.buses)
        if not isinstance(name, str) or name not in buses:
            shown = repr(name)[:80]
            raise CaptureRefused("unknown_bus", f"no bus {shown} in {config.path} (buses: {', '.join(buses)})",
                                 buses=buses)
        link = links.get(name)
        point = tap_point(link) if link is not None else None
        if link is None or point is None:
            why = "no device runs on it" if link is None else "its driver has no capture tap"
            raise CaptureRefused("bad_request", f"bus {name!r} cannot be captured: {why}", buses=buses)
        seconds = _seconds(request.get("seconds"))
        if name in self.running:
            raise CaptureRefused("busy", f"bus {name!r} is being captured already (one capture per bus)")
        if len(self.running) >= self._limit:
            raise CaptureRefused("busy", f"{len(self.running)} captures run already (at most {self._limit} at once)")
        capture = Capture(self, link, point, framing(config, name), seconds)
        self.running[name] = capture
        log.info("capture started", bus=name, seconds=seconds, framing=capture.framing)
        return capture

    def attached(self, capture: Capture) -> bool:
        """Whether the capture's link is still the Gateway's link of its bus (a reload may replace it)."""
        return self._links().get(capture.bus) is capture.link

    def ended(self, capture: Capture) -> None:
        """The capture has removed its tap."""
        if self.running.get(capture.bus) is capture:
            del self.running[capture.bus]

    def status(self) -> dict[str, Any]:
        """For the daemon's status: captures running (bus -> frames, dropped), served and refused."""
        return {"running": {b: {"frames": c.frames, "dropped": c.dropped} for b, c in self.running.items()},
                "served": self.served, "refused": self.refused}


class Capture:
    """One capture of one bus: its tap, its bounded queue, its stream of lines (a control-socket `Stream`)."""

    def __init__(self, owner: Captures, link: BusLink, point: TapPoint, framing: str, seconds: float) -> None:
        self.bus = link.bus.name
        self.link = link
        self.framing = framing
        self.seconds = seconds
        self.frames = 0  # frames streamed
        self.dropped = 0  # frames the full queue did not take
        self._owner = owner
        self._point = point
        self._queue: collections.deque[tuple[float, bool, Any]] = collections.deque()
        self._queued = 0  # bytes in the queue (byte taps only: CAN frames are bounded by their count)
        self._stopped = asyncio.Event()
        self._reason = "seconds"
        self._closed = False
        self.started = time.time()
        point.tap = self._tap_bytes if framing != "can" else self._tap_frame

    # -- the taps (the hot path while a capture runs) -------------------------------------------------------

    def _tap_bytes(self, sent: bool, data: bytes) -> None:
        queue = self._queue
        if len(queue) >= QUEUE_LIMIT or self._queued + len(data) > QUEUE_BYTES:
            self.dropped += 1
            return
        self._queued += len(data)
        queue.append((time.time(), sent, bytes(data)))

    def _tap_frame(self, sent: bool, msg: Any) -> None:
        queue = self._queue
        if len(queue) >= QUEUE_LIMIT:
            self.dropped += 1
            return
        queue.append((time.time(), sent, msg))

    # -- the stream ------------------------------------------------------------------------------------------

    def ack(self) -> dict[str, Any]:
        """The first line: what is captured and how the client frames it."""
        bus = self.link.bus
        timing: dict[str, float] = {}
        if isinstance(bus, ModbusRtuBus | SerialBus):
            timing = {"char_time": bus.char_time}
            if isinstance(bus, ModbusRtuBus):
                timing["gap"] = bus.frame_gap
        return {"ok": True, "capture": {"bus": self.bus, "kind": bus.kind, "framing": self.framing,
                                        "seconds": self.seconds, "started": self.started,
                                        "queue_limit": QUEUE_LIMIT, **timing}}

    async def lines(self) -> AsyncGenerator[bytes, None]:
        """The acknowledgement, a line of frames every FLUSH seconds, the end line; the tap is removed before
        the last frames are sent."""
        yield json.dumps(self.ack()).encode()
        loop = asyncio.get_running_loop()
        end = loop.time() + self.seconds
        while not self._stopped.is_set():
            remaining = end - loop.time()
            if remaining <= 0:
                break
            try:
                async with asyncio.timeout(min(FLUSH, remaining)):
                    await self._stopped.wait()
            except TimeoutError:
                pass
            if not self._owner.attached(self):
                self._reason = "the bus was replaced by a reload"
                break
            for line in self._flush():
                yield line
        self.close()
        for line in self._flush():
            yield line
        log.info("capture ended", bus=self.bus, reason=self._reason, frames=self.frames, dropped=self.dropped)
        yield json.dumps({"end": self._reason, "frames": self.frames, "dropped": self.dropped,
                          "ended": time.time()}).encode()

    def _flush(self) -> list[bytes]:
        """The queued frames as lines of at most LINE_FRAMES frames and about LINE_BYTES of hex."""
        queue = self._queue
        taken = len(queue)  # what is there now; frames the tap adds meanwhile wait for the next flush
        can = self.framing == "can"
        lines: list[bytes] = []
        batch: list[list[Any]] = []
        size = 0
        for _ in range(taken):
            stamp, sent, item = queue.popleft()
            if can:
                batch.append(_encode_frame(stamp, sent, item))
                size += 48
            else:
                self._queued -= len(item)
                batch.append(_encode_bytes(stamp, sent, item))
                size += 2 * len(item) + 24
            if len(batch) >= LINE_FRAMES or size >= LINE_BYTES:
                lines.append(json.dumps({"f": batch}).encode())
                batch, size = [], 0
        if batch:
            lines.append(json.dumps({"f": batch}).encode())
        self.frames += taken
        return lines

    def stop(self, reason: str) -> None:
        """End the capture at the next flush (the client hung up or asked, the daemon stops)."""
        if not self._stopped.is_set():
            self._reason = reason
            self._stopped.set()

    def close(self) -> None:
        """Remove the tap (idempotent): the stream ended, or its connection went away."""
        if self._closed:
            return
        self._closed = True
        self._stopped.set()
        self._point.tap = None
        self._owner.ended(self)


def _encode_bytes(stamp: float, sent: bool, data: bytes) -> list[Any]:
    return [round(stamp, 6), "tx" if sent else "rx", data.hex()]


def _encode_frame(stamp: float, sent: bool, msg: Any) -> list[Any]:
    flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0) | (4 if msg.is_error_frame else 0)
    return [round(stamp, 6), "tx" if sent else "rx", msg.arbitration_id, flags, msg.dlc, bytes(msg.data).hex()]
