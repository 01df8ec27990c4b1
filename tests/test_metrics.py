"""Prometheus metrics: the `metrics:` section, the endpoint in-process against bad clients, and a real daemon
scraped with a real HTTP client and parsed with prometheus_client's parser while its devices fail and recover."""

from __future__ import annotations

import asyncio
import signal
import socket
import sys
import urllib.error
import urllib.request
from collections.abc import AsyncIterator, Iterator
from typing import Any

import pytest
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.registry import CollectorRegistry

from gatewayd.config import loads
from gatewayd.config.parse import parse_map
from gatewayd.config.render import render_map
from gatewayd.model import MetricsSettings
from gatewayd.runtime.metrics import MetricsServer, registry_of
from tests.rig import REPO, Rig, until
from tests.test_daemon import MODE, SETPOINT, at
from tools.sim.server import SimServer

BASE = """
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
"""

# ---------------------------------------------------------------------------------------------------------------
# The map's `metrics:` section


def _problems(section: str) -> list[str]:
    """The problems of BASE plus `section`, as printed without the file name."""
    _, problems = parse_map(BASE + section, "m.yaml")
    return [str(p).removeprefix("m.yaml:") for p in problems]


@pytest.mark.parametrize(("section", "problem"), [
    ("metrics: 5\n", "12:10: metrics: expected a mapping, got the number 5"),
    ("metrics: {listen: 127.0.0.1:0}\n",
     "12:19: metrics.listen: port 0 is out of range 1..65535"),
    ("metrics: {listen: 127.0.0.1:70000}\n",
     "12:19: metrics.listen: port 70000 is out of range 1..65535"),
    ("metrics: {listen: 0}\n", "12:19: metrics.listen: port 0 is out of range 1..65535"),
    ('metrics: {listen: ":9102"}\n',
     "12:19: metrics.listen: ':9102' names no host (write 127.0.0.1:PORT for this machine only, or "
     "0.0.0.0:PORT for every IPv4 interface)"),
    ('metrics: {listen: "::1:9102"}\n',
     "12:19: metrics.listen: '::1:9102' is not HOST:PORT (write HOST:PORT, e.g. 127.0.0.1:9102; an IPv6 host in "
     'brackets, quoted: "[::1]:9102")'),
    ('metrics: {listen: "[127.0.0.1]:9102"}\n',
     "12:19: metrics.listen: '[127.0.0.1]:9102' is not HOST:PORT (write HOST:PORT, e.g. 127.0.0.1:9102; an IPv6 "
     'host in brackets, quoted: "[::1]:9102")'),
    ("metrics: {listen: 127.0.0.1}\n",
     "12:19: metrics.listen: '127.0.0.1' is not HOST:PORT (write HOST:PORT, e.g. 127.0.0.1:9102; an IPv6 host in "
     'brackets, quoted: "[::1]:9102")'),
    ("metrics: {listen: 300.1.2.3:9102}\n",
     "12:19: metrics.listen: '300.1.2.3' is not an IP address (write 127.0.0.1 or [::1]: gatewayd binds one "
     "address and resolves no names)"),
    ("metrics: {listen: [a, b]}\n",
     "12:19: metrics.listen: expected HOST:PORT such as 127.0.0.1:9102, got a list (write HOST:PORT, e.g. "
     '127.0.0.1:9102; an IPv6 host in brackets, quoted: "[::1]:9102")'),
    ("metrics: {listen: true}\n",
     "12:19: metrics.listen: expected HOST:PORT such as 127.0.0.1:9102, got true (a boolean) (write HOST:PORT, "
     'e.g. 127.0.0.1:9102; an IPv6 host in brackets, quoted: "[::1]:9102")'),
    ("metrics: {lisen: 127.0.0.1:9102}\n", "12:11: metrics.lisen: unknown key 'lisen' (did you mean listen?)"),
])  # fmt: skip
def test_a_bad_metrics_section_is_one_located_error(section: str, problem: str) -> None:
    """Each mistake in `metrics:` is exactly one error at its value (or key), with the map refused."""
    config, _ = parse_map(BASE + section, "m.yaml")
    assert config is None
    assert _problems(section) == [problem]


@pytest.mark.parametrize(("section", "settings"), [
    ("", None),
    ("metrics:\n", None),
    ("metrics: {}\n", MetricsSettings("127.0.0.1", 9102)),
    ("metrics: {listen: 9200}\n", MetricsSettings("127.0.0.1", 9200)),
    ("metrics: {listen: 127.0.0.1:9102}\n", MetricsSettings("127.0.0.1", 9102)),
    ("metrics: {listen: 127.8.9.10:9102}\n", MetricsSettings("127.8.9.10", 9102)),
    ('metrics: {listen: "[::1]:9102"}\n', MetricsSettings("::1", 9102)),
    ('metrics: {listen: "[0:0:0:0:0:0:0:1]:9102"}\n', MetricsSettings("::1", 9102)),
])  # fmt: skip
def test_a_loopback_metrics_section_loads_without_warning(section: str, settings: MetricsSettings | None) -> None:
    """Absent or null: off; `{}`: the default address; a bare port: loopback; IPv6 in its normal form."""
    config, problems = parse_map(BASE + section, "m.yaml")
    assert problems == []
    assert config is not None and config.metrics == settings


@pytest.mark.parametrize(("listen", "shown"), [
    ("0.0.0.0:9102", "0.0.0.0:9102"),
    ("192.0.2.7:9102", "192.0.2.7:9102"),
    ('"[::]:9102"', "[::]:9102"),
    ('"[2001:db8::7]:9102"', "[2001:db8::7]:9102"),
])  # fmt: skip
def test_a_non_loopback_address_is_a_warning(listen: str, shown: str) -> None:
    """An address other hosts can reach loads, with one warning at the value saying what it opens."""
    config, problems = parse_map(BASE + f"metrics: {{listen: {listen}}}\n", "m.yaml")
    assert config is not None and config.metrics is not None and config.metrics.listen == shown
    assert [(p.warning, p.line, p.column, p.path) for p in problems] == [(True, 12, 19, "metrics.listen")]
    assert problems[0].message == f"gatewayd will serve its metrics to the network on {shown}"


@pytest.mark.parametrize("listen", ["127.0.0.1:9102", '"[::1]:9300"', '"[2001:db8::7]:9102"', "9102"])
def test_validate_expand_writes_metrics_back_to_an_equal_config(listen: str) -> None:
    """The rendered map (IPv6 hosts quoted in brackets) parses back to the same MetricsSettings."""
    config = loads(BASE + f"metrics: {{listen: {listen}}}\n", "m.yaml")
    again = loads(render_map(config), "m.yaml")
    assert again.metrics == config.metrics is not None


# ---------------------------------------------------------------------------------------------------------------
# The endpoint in-process: what clients may do to it


class Fixed:
    """A collector of one gauge, or one that fails (a bug in a family)."""

    def __init__(self) -> None:
        self.fail = False
        self.calls = 0

    def collect(self) -> Iterator[Metric]:
        self.calls += 1
        if self.fail:
            raise RuntimeError("a bug in a family")
        yield GaugeMetricFamily("gatewayd_test", "A test gauge.", value=1.0)


@pytest.fixture
async def endpoint() -> AsyncIterator[tuple[MetricsServer, Fixed]]:
    registry = CollectorRegistry(auto_describe=False)
    collector = Fixed()
    registry.register(collector)
    server = MetricsServer(MetricsSettings("127.0.0.1", 0), registry, max_clients=2, read_timeout=0.3,
                           request_limit=1024, max_age=0.0)
    await server.start()
    try:
        yield server, collector
    finally:
        await server.close()


async def _raw(port: int, data: bytes, *, close: bool = True) -> bytes:
    """What the server answers to `data` on one connection (it closes the connection after its reply)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(data)
        await writer.drain()
        if close:
            writer.write_eof()
        async with asyncio.timeout(5.0):
            return await reader.read()
    finally:
        writer.close()


async def _turned_away(port: int) -> bool:
    """Whether a connection is closed (or reset) without a reply to its request."""
    try:
        return await _raw(port, b"GET /metrics HTTP/1.1\r\n\r\n") == b""
    except ConnectionResetError:
        return True


def _status_line(reply: bytes) -> str:
    return reply.split(b"\r\n", 1)[0].decode()


@pytest.mark.timeout(30)
async def test_get_metrics_is_the_text_format_and_everything_else_an_error(endpoint) -> None:
    """GET /metrics: 200 with the exposition content type; HEAD: headers only; other paths 404, methods 405,
    garbage 400, a head over the limit 431; each counted."""
    server, _ = endpoint
    port = server.port
    assert port
    reply = await _raw(port, b"GET /metrics?x=1 HTTP/1.1\r\nHost: x\r\nAccept: */*\r\n\r\n")
    head, _, body = reply.partition(b"\r\n\r\n")
    assert _status_line(reply) == "HTTP/1.1 200 OK"
    assert f"Content-Type: {CONTENT_TYPE_LATEST}".encode() in head
    assert f"Content-Length: {len(body)}".encode() in head
    assert [f.name for f in text_string_to_metric_families(body.decode())] == ["gatewayd_test"]
    head_only = await _raw(port, b"HEAD /metrics HTTP/1.0\r\n\r\n")
    assert _status_line(head_only) == "HTTP/1.1 200 OK" and head_only.endswith(b"\r\n\r\n")
    assert _status_line(await _raw(port, b"GET / HTTP/1.1\r\n\r\n")) == "HTTP/1.1 404 Not Found"
    assert _status_line(await _raw(port, b"GET /metricsx HTTP/1.1\r\n\r\n")) == "HTTP/1.1 404 Not Found"
    post = await _raw(port, b"POST /metrics HTTP/1.1\r\nContent-Length: 0\r\n\r\n")
    assert _status_line(post) == "HTTP/1.1 405 Method Not Allowed" and b"Allow: GET, HEAD\r\n" in post
    assert _status_line(await _raw(port, b"\x00\xff\xfe garbage\r\n\r\n")) == "HTTP/1.1 400 Bad Request"
    assert _status_line(await _raw(port, b"GET /metrics\r\n\r\n")) == "HTTP/1.1 400 Bad Request"  # HTTP/0.9
    assert _status_line(await _raw(port, b"GET /metrics HTTP/1.1\r\nHost: x")) == "HTTP/1.1 400 Bad Request"
    long_line = await _raw(port, b"GET /" + b"a" * 5000 + b" HTTP/1.1\r\n\r\n")
    assert _status_line(long_line) == "HTTP/1.1 431 Request Header Fields Too Large"
    many_headers = await _raw(port, b"GET /metrics HTTP/1.1\r\n" + b"X-A: b\r\n" * 200 + b"\r\n")
    assert _status_line(many_headers) == "HTTP/1.1 431 Request Header Fields Too Large"
    assert await _raw(port, b"") == b""  # connected and closed: no reply, no count
    stats = server.status()
    assert stats["scrapes"] == 2 and stats["not_found"] == 3 and stats["bad_requests"] == 5
    assert stats["clients"] == 0 and stats["errors"] == 0


@pytest.mark.timeout(30)
async def test_a_silent_client_times_out_and_extra_clients_are_turned_away(endpoint) -> None:
    """A client that sends nothing gets 408 after the read timeout; beyond max_clients a connection is closed
    unanswered at once; once the slots free up, scrapes are served again."""
    server, _ = endpoint
    port = server.port
    assert port
    silent = [await asyncio.open_connection("127.0.0.1", port) for _ in range(2)]
    await until(lambda: server.stats.clients == 2, what="two silent clients being served")
    assert await _turned_away(port)
    assert server.stats.turned_away == 1
    for reader, writer in silent:
        async with asyncio.timeout(5.0):
            assert _status_line(await reader.read()) == "HTTP/1.1 408 Request Timeout"
        writer.close()
    await until(lambda: server.stats.clients == 0, what="the slots freed")
    assert _status_line(await _raw(port, b"GET /metrics HTTP/1.1\r\n\r\n")) == "HTTP/1.1 200 OK"


@pytest.mark.timeout(30)
async def test_a_failing_collector_is_a_500_and_the_endpoint_serves_on(endpoint) -> None:
    """A family that raises costs that scrape a 500 (counted, logged), not the endpoint."""
    server, collector = endpoint
    port = server.port
    assert port
    collector.fail = True
    assert _status_line(await _raw(port, b"GET /metrics HTTP/1.1\r\n\r\n")) == "HTTP/1.1 500 Internal Server Error"
    collector.fail = False
    assert _status_line(await _raw(port, b"GET /metrics HTTP/1.1\r\n\r\n")) == "HTTP/1.1 200 OK"
    assert server.stats.errors == 1 and server.stats.scrapes == 1


@pytest.mark.timeout(30)
async def test_many_scrapers_cost_one_build_per_max_age() -> None:
    """Within max_age the body is reused: ten scrapes cost one collection."""
    registry = CollectorRegistry(auto_describe=False)
    collector = Fixed()
    registry.register(collector)
    server = MetricsServer(MetricsSettings("127.0.0.1", 0), registry, max_age=60.0)
    await server.start()
    try:
        assert server.port
        for _ in range(10):
            assert _status_line(await _raw(server.port, b"GET /metrics HTTP/1.1\r\n\r\n")) == "HTTP/1.1 200 OK"
        assert collector.calls == 1
    finally:
        await server.close()
    assert server.port is None


def test_histogram_buckets_are_cumulative_seconds() -> None:
    """The status's per-bucket latency counts (one per bound, one above) become cumulative buckets in seconds
    whose +Inf is _count, with _sum in seconds."""
    device = {"bus": "plc", "state": "GOOD", "poll_ms": 100.0, "period_ms": 99.5, "segments": {},
              "latency_histogram": {"le_ms": [1.0, 2.5, 5.0], "counts": [3, 0, 2, 1], "sum_s": 0.0215},
              **{key: 0 for key in ("polls", "errors", "timeouts", "device_errors", "overruns", "commands",
                                    "clamped", "refused", "deadman_firings")}}
    registry = registry_of(lambda: {"devices": {"conveyor": device}, "buses": {}})
    from prometheus_client.exposition import generate_latest

    families = {f.name: f for f in text_string_to_metric_families(generate_latest(registry).decode())}
    samples = families["gatewayd_device_poll_duration_seconds"].samples
    buckets = [(s.labels["le"], s.value) for s in samples if s.name.endswith("_bucket")]
    assert buckets == [("0.001", 3), ("0.0025", 3), ("0.005", 5), ("+Inf", 6)]
    assert next(s.value for s in samples if s.name.endswith("_count")) == 6
    assert next(s.value for s in samples if s.name.endswith("_sum")) == 0.0215
    assert families["gatewayd_device_achieved_period_seconds"].samples[0].value == 0.0995


# ---------------------------------------------------------------------------------------------------------------
# A real daemon, scraped

MAP = """
gateway:
  shm: {{mode: "0660", group: null, lock_timeout: 50ms}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 200ms, backoff: {{min: 50ms, max: 200ms}}}}
  other: {{kind: modbus_tcp, host: 127.0.0.1, port: {other}, timeout: 200ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    poll: 50ms
    segments:
      state_{sfx}:
        direction: to_ros
        fields:
          speed: {{type: REAL, from: {{holding: 10, encoding: float32}}}}
      cmd_{sfx}:
        direction: to_device
        fields:
          speed_setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5, on_range: clamp}}
          mode:           {{type: UINT, to: {{holding: 50}}, min: 0, max: 3, on_range: refuse}}
  meter:
    bus: other
    poll: 50ms
    segments:
      meter_{sfx}:
        direction: to_ros
        fields:
          energy: {{type: UDINT, from: {{input: 0, encoding: uint32}}}}
{metrics}
"""


def free_port() -> int:
    """A TCP port nobody listens on now (the system's pick)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _get(port: int, path: str) -> tuple[int, str, str]:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # never a proxy from the environment
    try:
        with opener.open(f"http://127.0.0.1:{port}{path}", timeout=5.0) as reply:
            return reply.status, reply.headers["Content-Type"], reply.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers["Content-Type"], exc.read().decode()


async def get(port: int, path: str = "/metrics") -> tuple[int, str, str]:
    """(status, content type, body) of one GET with urllib, off the loop that serves the simulators."""
    return await asyncio.to_thread(_get, port, path)


class Scrape:
    """One scrape, parsed by prometheus_client: sample values by name and labels."""

    def __init__(self, text: str) -> None:
        self.families = {f.name: f for f in text_string_to_metric_families(text)}
        self.samples = [s for f in self.families.values() for s in f.samples]

    def value(self, name: str, **labels: str) -> float:
        found = [s.value for s in self.samples if s.name == name and labels.items() <= s.labels.items()]
        if len(found) != 1:
            raise KeyError(f"{name}{labels}: {len(found)} samples")
        return found[0]


async def scrape(port: int) -> Scrape:
    status, content_type, body = await get(port)
    assert status == 200, body
    assert content_type == CONTENT_TYPE_LATEST
    return Scrape(body)


@pytest.fixture
async def servers() -> AsyncIterator[tuple[SimServer, SimServer]]:
    async with SimServer() as plc, SimServer() as other:
        yield plc, other


def _rig(tmp_path, servers, port: int | None) -> Rig:
    plc, other = servers
    metrics = f"metrics: {{listen: 127.0.0.1:{port}}}" if port else ""
    return Rig(tmp_path, MAP, plc=plc.port, other=other.port, metrics=metrics)


def _state(s: Scrape, device: str) -> str | None:
    return next((q.labels["state"] for q in s.samples
                 if q.name == "gatewayd_device_state" and q.labels["device"] == device and q.value == 1), None)


@pytest.mark.timeout(90)
async def test_scrapes_follow_a_device_that_fails_and_recovers(tmp_path, servers) -> None:
    """Polls rise; a stopped PLC shows COMM_LOST, its bus down and its bus failures rising, the other device
    unaffected; after the restart it is GOOD with a reconnect counted; the latency histogram is cumulative."""
    plc, _ = servers
    port = free_port()
    async with _rig(tmp_path, servers, port) as rig:
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "GOOD"), 10.0, "conveyor GOOD")
        s = await scrape(port)
        polls = s.value("gatewayd_device_polls_total", device="conveyor", bus="plc")
        await until(lambda: _scraped(port, lambda s: s.value("gatewayd_device_polls_total", device="conveyor")
                                     > polls), 10.0, "polls rising")
        state = rig.name("state")
        assert s.value("gatewayd_segment_publishes_total", device="conveyor", segment=state) > 0
        assert s.value("gatewayd_device_poll_period_seconds", device="conveyor") == 0.05
        assert s.value("gatewayd_bus_up", bus="plc") == 1
        assert s.value("gatewayd_bus_info", bus="plc", kind="modbus_tcp") == 1
        assert s.value("gatewayd_info", loop=(await rig.status())["loop"]) == 1
        failures = s.value("gatewayd_bus_failures_total", bus="plc")
        meter_polls = s.value("gatewayd_device_polls_total", device="meter")

        await plc.stop()
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "COMM_LOST"), 10.0, "COMM_LOST")
        await until(lambda: _scraped(port, lambda s: s.value("gatewayd_bus_failures_total", bus="plc")
                                     > failures + 1), 10.0, "bus failures rising")
        down = await scrape(port)
        assert down.value("gatewayd_bus_up", bus="plc") == 0
        assert down.value("gatewayd_segment_quality", segment=state, quality="COMM_LOST") == 1
        assert _state(down, "meter") == "GOOD"
        assert down.value("gatewayd_device_polls_total", device="meter") > meter_polls

        await plc.start()
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "GOOD"
                                     and s.value("gatewayd_bus_reconnects_total", bus="plc") >= 1),
                    10.0, "GOOD again, a reconnect counted")
        up = await scrape(port)
        assert up.value("gatewayd_bus_up", bus="plc") == 1
        assert up.value("gatewayd_segment_quality", segment=state, quality="GOOD") == 1
        _check_histogram(up, "conveyor")
        assert (await rig.status())["metrics"]["scrapes"] >= 5


@pytest.mark.timeout(90)
async def test_scrapes_count_errors_by_kind(tmp_path, servers) -> None:
    """A unit that stops answering: timeouts (and errors) rise, counted per unit on the bus too, COMM_LOST; one
    answering with an exception: device errors (and errors) rise, DEVICE_ERROR; each recovers to GOOD."""
    plc, _ = servers
    port = free_port()
    async with _rig(tmp_path, servers, port):
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "GOOD"), 10.0, "conveyor GOOD")
        s = await scrape(port)
        assert s.value("gatewayd_device_timeouts_total", device="conveyor") == 0
        plc.mute_units = {1}
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "COMM_LOST"), 10.0, "COMM_LOST")
        s = await scrape(port)
        timeouts = s.value("gatewayd_device_timeouts_total", device="conveyor")
        assert timeouts >= 3 and s.value("gatewayd_device_errors_total", device="conveyor") >= timeouts
        assert s.value("gatewayd_bus_unit_timeouts_total", bus="plc", unit="1") >= timeouts
        assert s.value("gatewayd_device_device_errors_total", device="conveyor") == 0
        plc.mute_units = set()
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "GOOD"), 10.0, "GOOD after mute")

        plc.exception_code = 2
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "DEVICE_ERROR"), 10.0, "DEVICE_ERROR")
        s = await scrape(port)
        assert s.value("gatewayd_device_device_errors_total", device="conveyor") >= 1
        assert s.value("gatewayd_bus_unit_exceptions_total", bus="plc", unit="1") >= 1
        assert s.value("gatewayd_device_errors_total", device="conveyor") > timeouts
        plc.exception_code = None
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "GOOD"), 10.0, "GOOD after exceptions")
        assert _state(await scrape(port), "meter") == "GOOD"


def _check_histogram(s: Scrape, device: str) -> None:
    name = "gatewayd_device_poll_duration_seconds"
    buckets = [(float(q.labels["le"]), q.value) for q in s.samples
               if q.name == f"{name}_bucket" and q.labels["device"] == device]
    assert [b for b, _ in buckets] == sorted(b for b, _ in buckets) and buckets[-1][0] == float("inf")
    counts = [c for _, c in buckets]
    assert counts == sorted(counts) and counts[-1] > 0  # cumulative
    assert s.value(f"{name}_count", device=device) == counts[-1]
    assert s.value(f"{name}_sum", device=device) > 0


async def _scraped(port: int, cond: Any) -> bool:
    """Whether a scrape now meets `cond` (False while nothing listens on the port)."""
    try:
        s = await scrape(port)
    except OSError:  # urllib's URLError: refused, the endpoint is not (yet, or any more) there
        return False
    return bool(cond(s))


@pytest.mark.timeout(90)
async def test_command_results_show_by_code(tmp_path, servers) -> None:
    """A clamped and then a refused command: the clamped and refused counters and the segment's last result."""
    plc, _ = servers
    port = free_port()
    async with _rig(tmp_path, servers, port) as rig:
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", 10.0, "conveyor GOOD")
        cmd = rig.name("cmd")
        assert await _ctl(rig, "write", cmd, "speed_setpoint=9.0") == 0
        await until(lambda: at(plc, SETPOINT, 2.5), what="the setpoint clamped at the PLC")
        await until(lambda: _scraped(port, lambda s: s.value("gatewayd_segment_last_result", segment=cmd,
                                                             result="CLAMPED") == 1), 10.0, "CLAMPED")
        s = await scrape(port)
        assert s.value("gatewayd_device_commands_clamped_total", device="conveyor") >= 1
        assert s.value("gatewayd_device_command_writes_total", device="conveyor") >= 1
        assert await _ctl(rig, "write", cmd, "mode=7") != 0  # REFUSED: gatewayctl exits non-zero
        await until(lambda: _scraped(port, lambda s: s.value("gatewayd_segment_last_result", segment=cmd,
                                                             result="REFUSED") == 1), 10.0, "REFUSED")
        s = await scrape(port)
        assert s.value("gatewayd_device_commands_refused_total", device="conveyor") >= 1
        assert s.value("gatewayd_segment_last_result", segment=cmd, result="CLAMPED") == 0
        assert await plc.get(MODE) == 0


async def _ctl(rig: Rig, *args: str) -> int:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "gatewayd.ctl.main", "--config", str(rig.map_path), *args, cwd=REPO,
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL)
    return await asyncio.wait_for(proc.wait(), 20.0)


@pytest.mark.timeout(60)
async def test_bad_clients_do_not_hurt_the_daemon(tmp_path, servers) -> None:
    """Other paths are 404; garbage, an oversized head and a burst of connections cost their connections only:
    the daemon still answers status and scrapes afterwards."""
    port = free_port()
    async with _rig(tmp_path, servers, port) as rig:
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", 10.0, "conveyor GOOD")
        assert (await get(port, "/"))[0] == 404
        assert (await get(port, "/metrics/extra"))[0] == 404
        assert _status_line(await _raw(port, b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03" * 10 + b"\r\n\r\n")) \
            == "HTTP/1.1 400 Bad Request"  # a TLS client hello
        assert _status_line(await _raw(port, b"GET /metrics HTTP/1.1\r\nX: " + b"y" * 100_000 + b"\r\n\r\n")) \
            == "HTTP/1.1 431 Request Header Fields Too Large"
        burst = [asyncio.open_connection("127.0.0.1", port) for _ in range(20)]
        for _, writer in await asyncio.gather(*burst):
            writer.close()
        assert (await rig.status())["devices"]["conveyor"]["state"] == "GOOD"
        await until(lambda: _scraped(port, lambda s: True), 10.0, "a scrape served after the burst")
        metrics = (await rig.status())["metrics"]
        assert metrics["not_found"] == 2 and metrics["bad_requests"] == 2 and metrics["errors"] == 0
        assert rig.proc is not None and rig.proc.poll() is None
        assert [e for e in rig.events() if e.get("level") == "error"] == []  # no loop error, no traceback


async def _refused(port: int) -> bool:
    try:
        _, writer = await asyncio.open_connection("127.0.0.1", port)
    except ConnectionRefusedError:
        return True
    writer.close()
    return False


def _reloads(rig: Rig) -> int:
    return sum(1 for e in rig.events() if e.get("event") == "map reloaded")


@pytest.mark.timeout(90)
async def test_a_busy_port_is_logged_and_a_reload_moves_or_stops_the_endpoint(tmp_path, servers) -> None:
    """A port already taken: an error event, the daemon runs on without metrics; SIGHUP with the port free
    binds it; a reload to another port moves the endpoint; a map without `metrics:` stops it."""
    plc, other = servers
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = int(taken.getsockname()[1])
    rig = _rig(tmp_path, servers, port)
    async with rig:
        await until(lambda: any(e.get("event") == "metrics endpoint unavailable; running without metrics"
                                for e in rig.events()), 10.0, "the bind failure logged")
        event = next(e for e in rig.events() if e.get("event", "").startswith("metrics endpoint unavailable"))
        assert event["level"] == "error" and event["listen"] == f"127.0.0.1:{port}"
        assert "metrics" not in await rig.status()
        taken.close()
        rig.signal(signal.SIGHUP)
        await until(lambda: _reloads(rig) == 1, 10.0, "reload 1")
        await until(lambda: _scraped(port, lambda s: True), 10.0, "the endpoint on the freed port")

        moved = free_port()
        rig.write_map(MAP, plc=plc.port, other=other.port, metrics=f"metrics: {{listen: 127.0.0.1:{moved}}}")
        rig.signal(signal.SIGHUP)
        await until(lambda: _reloads(rig) == 2, 10.0, "reload 2")
        await until(lambda: _scraped(moved, lambda s: True), 10.0, "the endpoint on its new port")
        assert await _refused(port)

        rig.write_map(MAP, plc=plc.port, other=other.port, metrics="")
        rig.signal(signal.SIGHUP)
        await until(lambda: _reloads(rig) == 3, 10.0, "reload 3")
        await until(lambda: _refused(moved), 10.0, "the endpoint gone")
        assert "metrics" not in await rig.status()


@pytest.mark.timeout(120)
async def test_the_units_syscall_filter_lets_the_endpoint_serve(tmp_path, servers) -> None:
    """Under strace with every call outside the unit's SystemCallFilter= failing (as tests/test_systemd.py runs
    it), the daemon listens, serves scrapes and a 404, and calls nothing the filter refuses."""
    from tests.test_systemd import REFUSED_OK, TracedRig, _strace_works, _unit_allows

    if not _strace_works(tmp_path):
        pytest.skip("needs strace able to trace (tools/deps.sh; root or ptrace permission) and systemd-analyze")
    plc, other = servers
    port = free_port()
    allowed = _unit_allows()
    rig = TracedRig(tmp_path, MAP, allowed, plc=plc.port, other=other.port,
                    metrics=f"metrics: {{listen: 127.0.0.1:{port}}}")
    try:
        await rig.start()
        await until(lambda: _scraped(port, lambda s: _state(s, "conveyor") == "GOOD"), 30.0, "a scrape, GOOD")
        assert (await get(port, "/nothing"))[0] == 404
        assert await rig.stop(30.0) == 0
        await until(lambda: "total" in rig.summary.read_text(), 30, "strace's summary")
        called = rig.syscalls()
    finally:
        if rig.proc is not None and rig.proc.poll() is None:
            rig.proc.kill()
        rig.clean()
    assert {"bind", "listen"} <= called and called & {"accept", "accept4"}, called
    assert called - allowed <= set(REFUSED_OK), f"called but filtered out: {sorted(called - allowed - set(REFUSED_OK))}"
