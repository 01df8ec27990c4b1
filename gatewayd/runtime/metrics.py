"""Prometheus metrics: the status picture as metric families at scrape time, served by a small HTTP/1.x GET
endpoint on the event loop (docs/metrics.md).

Nothing is counted on the devices' path for the metrics: every value is one `gatewayctl status` already shows,
read when a scraper asks (`StatusCollector`), so a daemon that is not scraped pays nothing and one that is pays
one status walk per scrape (at most one a second: the body is kept for MAX_AGE). The endpoint runs on the loop,
with no thread:

- `GET /metrics` (and HEAD) answers 200 with the text format; any other path 404, any other method 405; a
  request line that is not HTTP/1.x 400, a head over REQUEST_LIMIT bytes 431, one not complete within
  READ_TIMEOUT 408. Every connection carries one request (`Connection: close`);
- at most MAX_CLIENTS connections are served at once; a connection beyond them is closed unanswered;
- a reply the client does not read within READ_TIMEOUT is dropped with the connection; after a reply, what the
  client still sends is read and dropped (LINGER) so that closing does not reset the reply away;
- whatever a client sends or fails to do costs that connection only, logged at most once per kind every
  LOG_INTERVAL seconds.

One module for the families and the endpoint that serves them, over the 400-line budget by its tables: each
family is a line of help text, and docs/metrics.md lists the same families for operators.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import resource
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import structlog
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.registry import Collector, CollectorRegistry

from gatewayd import __version__
from gatewayd.model import MetricsSettings, Quality, Result
from gatewayd.ratelog import RateLimitedLog

log = structlog.get_logger()

Status = Callable[[], Mapping[str, Any]]
"""The daemon's status picture (Gateway.status() plus the loop's name and lag, `loop_lag_s`)."""

MAX_CLIENTS = 4  # connections served at once; a scraper needs one
REQUEST_LIMIT = 8192  # bytes of a request's line and headers; Prometheus sends about 300
READ_TIMEOUT = 5.0  # seconds for the whole request to arrive, and again for the reply to be read
MAX_AGE = 1.0  # seconds a built body is served for: many scrapers cost one status walk a second
LINGER = 1.0  # seconds, and bytes, of a client's input read and dropped after its reply (see _linger)
LINGER_BYTES = 1 << 20
LOG_INTERVAL = 10.0

DEVICE = ("device", "bus")
SEGMENT = ("device", "bus", "segment")

# (status key, metric name without _total, help): counters every device keeps (runtime/slots.py DeviceStats).
DEVICE_COUNTERS = (
    ("polls", "gatewayd_device_polls", "Poll cycles the device task ran, whatever their outcome."),
    ("errors", "gatewayd_device_errors",
     "Failed exchanges of every kind: timeouts, transport errors, exception replies, failed starts."),
    ("timeouts", "gatewayd_device_timeouts",
     "Exchanges without a usable reply (timed out, or corrupt); also counted in gatewayd_device_errors."),
    ("device_errors", "gatewayd_device_device_errors",
     "DEVICE_ERROR outcomes: exception replies to polls, values that do not fit their segment, command "
     "writes that failed."),
    ("overruns", "gatewayd_device_overruns", "Poll slots skipped because the cycle before them ran late."),
    ("commands", "gatewayd_device_command_writes",
     "Writes the device acknowledged: commands, safe values and restored outputs."),
    ("clamped", "gatewayd_device_commands_clamped",
     "Command fields clamped to their range, plus writes the driver reported clamped."),
    ("refused", "gatewayd_device_commands_refused",
     "Commands refused by a field's range check (nothing of them sent), plus writes the device refused."),
    ("deadman_firings", "gatewayd_device_deadman_firings",
     "Times a command segment's deadman expired and its safe values were due."),
)

# (traffic key, metric name, help, counter?): what the bus drivers keep (drivers/stats.py, mbap.py, canio.py,
# serial_line.py); a bus whose driver does not keep one has no series of it.
BUS_TRAFFIC = (
    ("transactions", "gatewayd_bus_transactions", "Modbus requests sent (each request and its reply).", True),
    ("responses", "gatewayd_bus_responses", "Modbus TCP/UDP replies matched to their request.", True),
    ("busy", "gatewayd_bus_busy_seconds",
     "Seconds the Modbus line was taken by a transaction; its rate is the line's utilisation.", True),
    ("utilisation", "gatewayd_bus_utilisation_ratio",
     "Busy time over wall time since the bus driver started (0..1).", False),
    ("crc_errors", "gatewayd_bus_crc_errors", "Modbus RTU replies with a bad CRC.", True),
    ("frame_errors", "gatewayd_bus_frame_errors",
     "Modbus replies refused: bad CRC, or well framed but not answering the request.", True),
    ("late_replies", "gatewayd_bus_late_replies", "Modbus TCP/UDP replies that came after their timeout.", True),
    ("bytes_in", "gatewayd_bus_received_bytes", "Bytes received on the bus.", True),
    ("rx_bytes", "gatewayd_bus_received_bytes", "Bytes received on the bus.", True),
    ("bytes_out", "gatewayd_bus_sent_bytes", "Bytes sent on the bus.", True),
    ("tx_bytes", "gatewayd_bus_sent_bytes", "Bytes sent on the bus.", True),
    ("frames_in", "gatewayd_can_frames_received", "CAN frames received on the interface.", True),
    ("frames_out", "gatewayd_can_frames_sent", "CAN frames sent on the interface.", True),
    ("error_frames", "gatewayd_can_error_frames", "CAN error frames received on the interface.", True),
    ("send_errors", "gatewayd_can_send_errors", "CAN frames the interface refused to send.", True),
    ("read_errors", "gatewayd_can_read_errors", "Times the CAN interface failed while receiving.", True),
)

# (key in a Modbus master's traffic, metric name, help): counters per unit id.
BUS_PER_UNIT = (
    ("timeouts", "gatewayd_bus_unit_timeouts", "Modbus requests to the unit that timed out."),
    ("exceptions", "gatewayd_bus_unit_exceptions", "Modbus exception replies from the unit."),
)

# (key in a serial device driver's status, metric name, help): BMSs and UART devices (drivers/serial_line.py).
SERIAL_DEVICE = (
    ("requests", "gatewayd_serial_requests", "Requests the UART device driver sent."),
    ("corrupt_replies", "gatewayd_serial_corrupt_replies", "UART replies refused for their content."),
    ("bad_frames", "gatewayd_serial_bad_frames", "UART frames refused by the deframer (checksum, length)."),
)

# (key in a CiA 402 drive's status, metric name, help): per drive of a drive pair (drivers/cia402_node.py).
DRIVE = (
    ("emcy", "gatewayd_drive_emcy", "EMCY messages the drive sent."),
    ("boots", "gatewayd_drive_boots", "Boot-up messages the drive sent (it started, or restarted)."),
    ("bad_frames", "gatewayd_drive_bad_frames", "Frames from the drive that could not be read."),
)


class StatusCollector(Collector):
    """Every gatewayd_* family from one status picture, built when the registry is collected (at a scrape)."""

    def __init__(self, status: Status) -> None:
        self._status = status

    def collect(self) -> Iterator[Metric]:
        """The families of the status picture now."""
        status = self._status()
        devices: Mapping[str, Mapping[str, Any]] = status.get("devices", {})
        yield from _daemon(status)
        yield from _devices(devices)
        yield from _drivers(devices)
        yield from _segments(devices)
        yield from _buses(status.get("buses", {}))
        yield from _process()


def _counter(name: str, doc: str, labels: tuple[str, ...]) -> CounterMetricFamily:
    return CounterMetricFamily(name, doc, labels=list(labels))


def _gauge(name: str, doc: str, labels: tuple[str, ...]) -> GaugeMetricFamily:
    return GaugeMetricFamily(name, doc, labels=list(labels))


def _daemon(status: Mapping[str, Any]) -> Iterator[Metric]:
    info = _gauge("gatewayd_info", "The running gatewayd: its version and event loop (always 1).",
                  ("version", "loop", "loop_version"))
    info.add_metric([__version__, str(status.get("loop", "")), str(status.get("loop_version", ""))], 1)
    yield info
    yield GaugeMetricFamily("gatewayd_uptime_seconds", "Seconds since the gateway started.",
                            value=float(status.get("uptime_s", 0.0)))
    yield GaugeMetricFamily("gatewayd_loop_lag_seconds", "How late the event loop's last one-second tick ran.",
                            value=float(status.get("loop_lag_s", 0.0)))
    yield CounterMetricFamily("gatewayd_timer_wakeups", "Wake-ups of the timer that drives every poll slot.",
                              value=float(status.get("timer_wakeups", 0)))


def _devices(devices: Mapping[str, Mapping[str, Any]]) -> Iterator[Metric]:
    for key, name, doc in DEVICE_COUNTERS:
        family = _counter(name, doc, DEVICE)
        for device, d in devices.items():
            family.add_metric([device, d["bus"]], d[key])
        yield family
    state = _gauge("gatewayd_device_state", "1 for the device's quality now (NOT_YET, GOOD, STALE, COMM_LOST, "
                   "DEVICE_ERROR), 0 for the others.", (*DEVICE, "state"))
    poll = _gauge("gatewayd_device_poll_period_seconds", "The poll period the map asks for.", DEVICE)
    period = _gauge("gatewayd_device_achieved_period_seconds",
                    "The period the device is really polled at (a moving average; 0 before two polls).", DEVICE)
    latency = HistogramMetricFamily("gatewayd_device_poll_duration_seconds",
                                    "How long each poll cycle took, from its start to its segments written.",
                                    labels=list(DEVICE))
    for device, d in devices.items():
        labels = [device, d["bus"]]
        for quality in Quality:
            state.add_metric([*labels, quality.name], 1.0 if d["state"] == quality.name else 0.0)
        poll.add_metric(labels, d["poll_ms"] / 1000)
        period.add_metric(labels, d["period_ms"] / 1000)
        hist = d["latency_histogram"]
        latency.add_metric(labels, _buckets(hist["le_ms"], hist["counts"]), hist["sum_s"])
    yield from (state, poll, period, latency)


def _buckets(le_ms: list[float], counts: list[int]) -> list[tuple[str, float]]:
    """Cumulative buckets in seconds from per-bucket counts (one per bound and one above the last)."""
    out: list[tuple[str, float]] = []
    total = 0
    for bound, count in zip([*le_ms, None], counts, strict=True):
        total += count
        out.append(("+Inf" if bound is None else f"{bound / 1000:g}", float(total)))
    return out


def _drivers(devices: Mapping[str, Mapping[str, Any]]) -> Iterator[Metric]:
    """What some device drivers count on their own: UART devices' requests, CiA 402 drives' EMCYs."""
    for key, name, doc in SERIAL_DEVICE:
        family = _counter(name, doc, DEVICE)
        for device, d in devices.items():
            value = d.get("driver", {}).get(key)
            if isinstance(value, int):
                family.add_metric([device, d["bus"]], value)
        yield family
    for key, name, doc in DRIVE:
        family = _counter(name, doc, (*DEVICE, "drive"))
        for device, d in devices.items():
            drives = d.get("driver", {}).get("drives", {})
            for role, drive in drives.items() if isinstance(drives, dict) else ():
                family.add_metric([device, d["bus"], role], drive[key])
        yield family


def _segments(devices: Mapping[str, Mapping[str, Any]]) -> Iterator[Metric]:
    publishes = _counter("gatewayd_segment_publishes", "Samples written to the to_ros segment.", SEGMENT)
    failures = _counter("gatewayd_segment_failures", "Times the segment could not be opened or was lost.", SEGMENT)
    quality = _gauge("gatewayd_segment_quality", "1 for the segment's quality now, 0 for the others.",
                     (*SEGMENT, "quality"))
    result = _gauge("gatewayd_segment_last_result", "1 for the result of the command segment's last command "
                    "(NONE, APPLIED, CLAMPED, REFUSED, DEVICE_ERROR), 0 for the others.", (*SEGMENT, "result"))
    for device, d in devices.items():
        for segment, s in d["segments"].items():
            labels = [device, d["bus"], segment]
            publishes.add_metric(labels, s["publishes"])
            failures.add_metric(labels, s["failures"])
            for q in Quality:
                quality.add_metric([*labels, q.name], 1.0 if s["quality"] == q.name else 0.0)
            if "last_result" in s:
                for r in Result:
                    result.add_metric([*labels, r.name], 1.0 if s["last_result"] == r.name else 0.0)
    yield from (publishes, failures, quality, result)


def _buses(buses: Mapping[str, Mapping[str, Any]]) -> Iterator[Metric]:
    info = _gauge("gatewayd_bus_info", "The bus's kind (always 1).", ("bus", "kind"))
    up = _gauge("gatewayd_bus_up", "1 while the bus is open (connected), else 0.", ("bus",))
    links = [(_counter(f"gatewayd_bus_{key}", doc, ("bus",)), key) for key, doc in (
        ("connects", "Times the bus was opened (connected)."),
        ("reconnects", "Times the bus was opened again after it had been up."),
        ("failures", "Times opening the bus failed or a request found it dead."))]
    for bus, b in buses.items():
        info.add_metric([bus, b["kind"]], 1)
        up.add_metric([bus], 1.0 if b["up"] else 0.0)
        for family, key in links:
            family.add_metric([bus], b[key])
    yield from (info, up, *(family for family, _ in links))
    yield from _traffic(buses)


def _traffic(buses: Mapping[str, Mapping[str, Any]]) -> Iterator[Metric]:
    """What the bus drivers count, each family with the buses whose driver keeps it."""
    families: dict[str, CounterMetricFamily | GaugeMetricFamily] = {}
    for key, name, doc, counter in BUS_TRAFFIC:
        family = families.get(name)
        if family is None:
            family = families[name] = _counter(name, doc, ("bus",)) if counter else _gauge(name, doc, ("bus",))
        for bus, b in buses.items():
            value = b["traffic"].get(key)
            if isinstance(value, int | float) and not isinstance(value, bool):
                family.add_metric([bus], value)
    yield from families.values()
    for key, name, doc in BUS_PER_UNIT:
        unit_family = _counter(name, doc, ("bus", "unit"))
        for bus, b in buses.items():
            per_unit = b["traffic"].get(key)
            for unit, count in per_unit.items() if isinstance(per_unit, dict) else ():
                unit_family.add_metric([bus, unit], count)
        yield unit_family


def _process() -> Iterator[Metric]:
    """The usual process_* families, from this process's own clocks and /proc/self (prometheus_client's
    ProcessCollector needs /proc/stat, which the unit's ProcSubset=pid hides)."""
    yield CounterMetricFamily("process_cpu_seconds", "User and system CPU time of every thread, in seconds.",
                              value=time.process_time())
    with contextlib.suppress(OSError, ValueError, IndexError):
        with open("/proc/self/statm", "rb") as statm:
            pages = int(statm.read().split()[1])
        yield GaugeMetricFamily("process_resident_memory_bytes", "Resident memory size in bytes.",
                                value=pages * resource.getpagesize())
    with contextlib.suppress(OSError):
        yield GaugeMetricFamily("process_open_fds", "Number of open file descriptors.",
                                value=len(os.listdir("/proc/self/fd")))


# -- the endpoint -----------------------------------------------------------------------------------------------


@dataclass(slots=True)
class MetricsStats:
    """Counters of the endpoint, shown by `gatewayctl status` under "metrics"."""

    clients: int = 0  # being served now
    scrapes: int = 0  # 200 replies
    not_found: int = 0  # 404 (a path other than /metrics) and 405 (a method other than GET and HEAD)
    bad_requests: int = 0  # 400, 431 (over REQUEST_LIMIT) and 408 (not complete in READ_TIMEOUT)
    turned_away: int = 0  # connections closed unanswered: MAX_CLIENTS were being served
    errors: int = 0  # 500: building the body failed (a bug; logged)


class _Refused(Exception):
    """A request that gets an error reply, with its status line: a bad request, or one for what is not here."""

    def __init__(self, status: str, *, missing: bool = False) -> None:
        super().__init__(status)
        self.status = status
        self.missing = missing


class MetricsServer:
    """Serves `GET /metrics` from `registry` at `settings.listen`, on the loop (see the module docstring)."""

    def __init__(self, settings: MetricsSettings, registry: CollectorRegistry, *, max_clients: int = MAX_CLIENTS,
                 read_timeout: float = READ_TIMEOUT, request_limit: int = REQUEST_LIMIT,
                 max_age: float = MAX_AGE) -> None:
        self.settings = settings
        self._registry = registry
        self._max_clients = max_clients
        self._read_timeout = read_timeout
        self._limit = request_limit
        self._max_age = max_age
        self.stats = MetricsStats()
        self._log = RateLimitedLog(log, LOG_INTERVAL)
        self._server: asyncio.Server | None = None
        self._tasks: dict[asyncio.Task[Any], asyncio.StreamWriter] = {}
        self._body: tuple[float, bytes] | None = None  # (monotonic time built, the text format)

    async def start(self) -> None:
        """Listen; raises OSError when the address cannot be bound (in use, not on this machine, privileged)."""
        self._server = await asyncio.start_server(self._client, self.settings.host, self.settings.port,
                                                  limit=self._limit, backlog=16)

    @property
    def port(self) -> int | None:
        """The port listened on (the one the system picked, for port 0 in tests); None when not listening."""
        if self._server is None or not self._server.sockets:
            return None
        return int(self._server.sockets[0].getsockname()[1])

    def status(self) -> dict[str, Any]:
        """The address and the counters, for the daemon's status."""
        return {"listen": self.settings.listen, **asdict(self.stats)}

    async def close(self) -> None:
        """Stop listening and drop every connection (at exit, or to listen elsewhere after a reload)."""
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        tasks = list(self._tasks.items())
        for _, writer in tasks:
            # abort, not cancel: the read in progress ends at once and the task returns (asyncio 3.11's stream
            # callback calls exception() on its task, which raises for a cancelled one)
            writer.transport.abort()
        if tasks:
            await asyncio.wait([task for task, _ in tasks], timeout=1.0)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(server.wait_closed(), 1.0)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.stats.clients >= self._max_clients:
            self.stats.turned_away += 1
            self._log.warning("metrics client turned away: too many at once", key="busy",
                              max_clients=self._max_clients, turned_away=self.stats.turned_away)
            writer.transport.abort()
            return
        task = asyncio.current_task()
        assert task is not None
        self.stats.clients += 1
        self._tasks[task] = writer
        try:
            await self._serve(reader, writer)
        except (ConnectionError, TimeoutError, asyncio.IncompleteReadError):
            pass  # the client went away, or did not read its reply: nothing more to say to it
        except Exception as exc:  # a connection is a boundary: a bug costs it, never the daemon
            self.stats.errors += 1
            self._log.error("metrics client failed", key=("client", type(exc).__name__), error=repr(exc)[:500])
        finally:
            self.stats.clients -= 1
            self._tasks.pop(task, None)
            writer.transport.abort()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            async with asyncio.timeout(self._read_timeout):
                request_line = await self._head(reader)
            if not request_line:
                return  # connected and closed without a request
            status, head, body = self._answer(request_line)
        except _Refused as refused:
            if refused.missing:
                self.stats.not_found += 1
            else:
                self.stats.bad_requests += 1
            status, head, body = refused.status, False, f"{refused.status}\n".encode()
        except TimeoutError:
            self.stats.bad_requests += 1
            status, head, body = "408 Request Timeout", False, b"request not complete in time\n"
        content_type = CONTENT_TYPE_LATEST if status.startswith("200") else "text/plain; charset=utf-8"
        allow = "Allow: GET, HEAD\r\n" if status.startswith("405") else ""
        writer.write(f"HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {len(body)}\r\n"
                     f"{allow}Connection: close\r\n\r\n".encode() + (b"" if head else body))
        async with asyncio.timeout(self._read_timeout):
            await writer.drain()
        if writer.can_write_eof():
            writer.write_eof()
        await self._linger(reader)

    async def _linger(self, reader: asyncio.StreamReader) -> None:
        """Read and drop what the client still sends until it closes (LINGER_BYTES, LINGER at most): closing a
        socket with unread input sends a reset, and a reset can destroy the reply before the client reads it."""
        with contextlib.suppress(TimeoutError, ConnectionError):
            async with asyncio.timeout(min(self._read_timeout, LINGER)):
                left = LINGER_BYTES
                while left > 0 and (chunk := await reader.read(min(left, 65536))):
                    left -= len(chunk)

    async def _head(self, reader: asyncio.StreamReader) -> bytes:
        """The request line, once the headers after it have been read (and ignored); b"" for no request."""
        try:
            request_line = await reader.readline()
            size = len(request_line)
            line = request_line
            while line not in (b"\r\n", b"\n", b""):
                line = await reader.readline()
                size += len(line)
                if size > self._limit:
                    raise ValueError("over the limit")
        except ValueError:  # StreamReader: a line over its limit (or the whole head over ours)
            raise _Refused("431 Request Header Fields Too Large") from None
        if request_line and not line:
            raise _Refused("400 Bad Request")  # the client closed before the head ended
        return request_line

    def _answer(self, request_line: bytes) -> tuple[str, bool, bytes]:
        """(status, HEAD?, body) for a request line."""
        parts = request_line.decode("latin-1").split()
        if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
            raise _Refused("400 Bad Request")
        method, target, _ = parts
        if method not in ("GET", "HEAD"):
            raise _Refused("405 Method Not Allowed", missing=True)
        if target.split("?", 1)[0] != "/metrics":
            raise _Refused("404 Not Found", missing=True)
        try:
            body = self._metrics()
        except Exception as exc:  # a bug in a family costs this scrape, logged with where it happened
            self.stats.errors += 1
            self._log.error("metrics could not be built", key=("build", type(exc).__name__), error=repr(exc),
                            exc_info=exc)
            return "500 Internal Server Error", False, b"metrics could not be built; see the daemon's log\n"
        self.stats.scrapes += 1
        return "200 OK", method == "HEAD", body

    def _metrics(self) -> bytes:
        now = time.monotonic()
        if self._body is None or now - self._body[0] >= self._max_age:
            self._body = (now, generate_latest(self._registry))
        return self._body[1]


def registry_of(status: Status) -> CollectorRegistry:
    """A registry of its own (not prometheus_client's global one) holding the status collector."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(StatusCollector(status))
    return registry
