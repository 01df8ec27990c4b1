"""The control socket's bounds: clients, idle time, line length, nesting, log volume, descriptors, status cost."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import resource
import socket
import subprocess
import sys
import tempfile
from collections.abc import AsyncGenerator, AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import structlog
from structlog.testing import capture_logs

from gatewayd.ctl.control_client import ControlBusy, request
from gatewayd.ratelog import RateLimitedLog
from gatewayd.runtime.control import ControlServer, Handler, parse_request
from tests.rig import REPO, Rig, until
from tools.sim.server import SimServer

pytestmark = pytest.mark.timeout(60)


def _ping(request: dict[str, Any]) -> dict[str, Any]:
    return {"ok": True, "cmd": request.get("cmd")}


@pytest.fixture
def sock_path() -> AsyncIterator[str]:
    """A short socket path (AF_UNIX paths are limited to 108 bytes; pytest's tmp_path can be longer)."""
    with tempfile.TemporaryDirectory(prefix="gwctl") as d:
        yield os.path.join(d, "control.sock")


async def _server(path: str, handler: Handler = _ping, **kw: Any) -> ControlServer:
    server = ControlServer(path, handler, **kw)
    await server.start()
    return server


async def _talk(path: str, line: bytes) -> tuple[dict[str, Any], bool]:
    """Send one raw line; the reply and whether the server closed the connection after it."""
    reader, writer = await asyncio.open_unix_connection(path, limit=1 << 20)
    try:
        writer.write(line)
        await writer.drain()
        async with asyncio.timeout(5.0):
            reply = json.loads(await reader.readline())
            closed = await reader.read(1) == b""  # returns at once if closed; else the next check answers
    except TimeoutError:
        raise AssertionError("no reply within 5 s") from None
    finally:
        writer.close()
    return reply, closed


async def _talk_open(path: str, line: bytes) -> tuple[dict[str, Any], bool]:
    """Send one line, then a ping on the same connection: the first reply, and whether the ping was answered."""
    reader, writer = await asyncio.open_unix_connection(path)
    try:
        async with asyncio.timeout(5.0):
            writer.write(line + b'{"cmd": "ping"}\n')
            await writer.drain()
            first = json.loads(await reader.readline())
            second = await reader.readline()
    finally:
        writer.close()
    return first, bool(second) and json.loads(second).get("ok") is True


def _events(logs: list[dict[str, Any]], text: str) -> list[dict[str, Any]]:
    return [e for e in logs if text in e["event"]]


async def test_over_long_line_gets_json_error_and_close(sock_path: str) -> None:
    """A 64 KiB request line is answered with {"ok": false} and the connection closed; one event, no traceback."""
    server = await _server(sock_path)
    try:
        with capture_logs() as logs:
            reply, closed = await _talk(sock_path, b'{"cmd": "' + b"x" * 65536 + b'"}\n')
            assert reply["ok"] is False and "over 4096 bytes" in reply["error"]
            assert closed
            assert (await request(sock_path, "ping"))["ok"] is True  # the server itself carries on
        assert len(_events(logs, "line too long")) == 1
        assert not any("exc_info" in e or "exception" in e for e in logs)
        assert server.stats.too_long == 1
    finally:
        await server.close()


async def test_deep_nesting_is_a_bad_request_not_a_crash(sock_path: str) -> None:
    """JSON nested 2,000 deep (json.loads: RecursionError) or 20 deep is refused; the connection stays usable."""
    server = await _server(sock_path)
    try:
        with capture_logs() as logs:
            for line in (b"[" * 2000 + b"]" * 2000 + b"\n",
                         b'{"cmd": "ping", "a": ' + b"[" * 20 + b"]" * 20 + b"}\n"):
                reply, answered = await _talk_open(sock_path, line)
                assert reply["ok"] is False and "nested deeper than 16" in reply["error"], reply
                assert answered
        assert server.stats.refused == 2
        assert len(_events(logs, "bad request")) == 1  # the second within 10 s only counted
    finally:
        await server.close()
    assert parse_request(b'{"cmd": "ping", "a": {"b": [1, [2]]}}')["cmd"] == "ping"


async def test_idle_client_is_closed_after_the_timeout(sock_path: str) -> None:
    """A client that connects and sends nothing is told so and disconnected after idle_timeout."""
    server = await _server(sock_path, idle_timeout=0.3)
    try:
        reader, writer = await asyncio.open_unix_connection(sock_path)
        try:
            await until(lambda: server.stats.clients == 1, what="client served")
            async with asyncio.timeout(5.0):
                reply = json.loads(await reader.readline())
                assert await reader.read(1) == b""
        finally:
            writer.close()
        assert reply["ok"] is False and "idle" in reply["error"]
        await until(lambda: server.stats.clients == 0, what="slot released")
        assert server.stats.timed_out == 1
    finally:
        await server.close()


async def test_clients_that_never_read_their_replies_do_not_keep_descriptors(sock_path: str) -> None:
    """Clients pipelining requests and never reading the (big) replies are timed out and their descriptors
    freed: close() used to wait to flush what nobody reads, keeping the fd and the replies (16 fds a round)."""
    big = {"ok": True, "status": {f"d{i}": {"state": "GOOD", "polls": i} for i in range(400)}}
    server = await _server(sock_path, lambda _request: big, idle_timeout=0.3)
    held: list[socket.socket] = []
    try:
        before = len(os.listdir("/proc/self/fd"))
        for _ in range(16):
            client = socket.socket(socket.AF_UNIX)
            client.connect(sock_path)
            client.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                client.send(b'{"cmd":"status"}\n' * 240)
            held.append(client)
        await until(lambda: server.stats.timed_out >= 16 and server.stats.clients == 0, 10.0, "all timed out")
        # Our 16 client ends are still open; the server's ends of them must be gone.
        await until(lambda: len(os.listdir("/proc/self/fd")) - before <= 16 + 2, 5.0, "the server's fds freed")
    finally:
        for client in held:
            client.close()
        await server.close()


async def test_client_beyond_the_limit_waits_and_idle_ones_make_room(sock_path: str) -> None:
    """With max_clients held by idle clients, one more waits for a slot and idle ones get pressed_idle only."""
    server = await _server(sock_path, max_clients=2, pressed_idle=0.3)
    held = [await asyncio.open_unix_connection(sock_path) for _ in range(2)]
    try:
        await until(lambda: server.stats.clients == 2, what="two clients served")
        with capture_logs() as logs:
            reply = await request(sock_path, "ping", timeout=5.0)  # waits ~0.3 s for an idle one to be closed
        assert reply["ok"] is True
        assert server.stats.waited == 1 and server.stats.timed_out >= 1
        assert len(_events(logs, "timed out")) == 1
        for reader, _ in held:
            async with asyncio.timeout(5.0):
                assert b"idle" in await reader.readline()
    finally:
        for _, writer in held:
            writer.close()
        await server.close()


async def test_full_listen_queue_is_a_reset_the_client_retries(sock_path: str) -> None:
    """Beyond max_clients, one waiter and the listen queue, the kernel resets; request() retries, then gives up."""
    server = await _server(sock_path, max_clients=1, pressed_idle=30.0, idle_timeout=30.0)
    held = []
    try:
        held.append(await asyncio.open_unix_connection(sock_path))
        await until(lambda: server.stats.clients == 1, what="the slot taken")
        for _ in range(200):  # the waiter, then the queue: the first that is reset ends the filling
            reader, writer = await asyncio.open_unix_connection(sock_path)
            held.append((reader, writer))
            try:
                writer.write(b"\n")
                await writer.drain()
            except ConnectionError:
                break
        else:
            raise AssertionError("200 connections and no reset: the listen queue is not bounded")
        assert len(held) <= 1 + 1 + 64 + 2  # served, waiting, BACKLOG (Linux allows one more), the reset one
        with pytest.raises(ControlBusy):
            await request(sock_path, "ping", timeout=0.3)
        assert server.stats.clients == 1 and server.stats.waited == 1
    finally:
        for _, writer in held:
            writer.close()
        await server.close()
    assert server.stats.clients == 0


async def test_failing_handler_answers_an_error_and_serves_on(sock_path: str) -> None:
    """A handler that raises (a bug) costs one error reply and one event, not the connection or the server."""
    def handler(request: dict[str, Any]) -> dict[str, Any]:
        if request.get("cmd") == "boom":
            raise RuntimeError("bug")
        return _ping(request)

    server = await _server(sock_path, handler)
    try:
        with capture_logs() as logs:
            reply, answered = await _talk_open(sock_path, b'{"cmd": "boom"}\n')
        assert reply == {"ok": False, "error": "internal error: RuntimeError"}
        assert answered
        assert len(_events(logs, "control request failed")) == 1
    finally:
        await server.close()


class _Ticker:
    """A Stream (runtime/control.py) that sends a numbered line every 10 ms until stopped, then its last line."""

    def __init__(self, size: int = 16) -> None:
        self.size = size
        self.stopped: str | None = None
        self.closed = 0
        self._stop = asyncio.Event()

    async def lines(self) -> AsyncGenerator[bytes, None]:
        for n in range(100_000):
            if self._stop.is_set():
                break
            yield json.dumps({"n": n, "pad": "x" * self.size}).encode()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.01):
                    await self._stop.wait()
        yield json.dumps({"end": self.stopped}).encode()

    def stop(self, reason: str) -> None:
        self.stopped = reason
        self._stop.set()

    def close(self) -> None:
        self.closed += 1


async def test_a_stream_runs_until_the_client_asks_and_is_closed(sock_path: str) -> None:
    """A streamed reply: lines as they come, stopped by anything the client sends (its last line still comes),
    then closed once; the connection ends with it and the slot is free again."""
    ticker = _Ticker()
    server = await _server(sock_path, lambda request: ticker if request.get("cmd") == "stream" else _ping(request))
    try:
        reader, writer = await asyncio.open_unix_connection(sock_path)
        async with asyncio.timeout(5.0):
            writer.write(b'{"cmd": "stream"}\n')
            numbers = [json.loads(await reader.readline())["n"] for _ in range(3)]
            assert numbers == [0, 1, 2] and server.stats.streams == 1
            writer.write(b'{"cmd": "stop"}\n')
            rest = [json.loads(line) for line in (await reader.read()).splitlines()]
        writer.close()
        assert rest[-1] == {"end": "the client asked to stop"}
        await until(lambda: server.stats.clients == 0, what="slot released")
        assert ticker.closed == 1 and server.stats.streams == 0 and server.stats.streamed == 1
        assert (await request(sock_path, "ping"))["ok"] is True
    finally:
        await server.close()


async def test_a_stream_whose_client_stops_reading_is_closed_not_waited_for(sock_path: str) -> None:
    """A client that asks for a stream and never reads it: once the socket's buffers are full, the next line
    is not taken within idle_timeout and the connection is closed (and the stream with it)."""
    ticker = _Ticker(size=64 * 1024)
    server = await _server(sock_path, lambda request: ticker, idle_timeout=0.3)
    try:
        _, writer = await asyncio.open_unix_connection(sock_path)
        writer.write(b'{"cmd": "stream"}\n')
        await until(lambda: ticker.closed == 1, 10.0, "the unread stream closed")
        assert server.stats.timed_out == 1 and server.stats.streams == 0
        writer.close()
    finally:
        await server.close()


async def test_a_client_hanging_up_stops_its_stream(sock_path: str) -> None:
    ticker = _Ticker()
    server = await _server(sock_path, lambda request: ticker)
    try:
        reader, writer = await asyncio.open_unix_connection(sock_path)
        writer.write(b'{"cmd": "stream"}\n')
        async with asyncio.timeout(5.0):
            await reader.readline()
        writer.close()
        await until(lambda: ticker.closed == 1, 5.0, "the stream closed")
        assert ticker.stopped == "the client hung up"
    finally:
        await server.close()


def test_rate_limited_log_counts_repeats_and_reports_them() -> None:
    """Once per key per interval; the next emission carries repeated=N; keys are independent and bounded."""
    now = [0.0]
    with capture_logs() as logs:
        limited = RateLimitedLog(structlog.get_logger(), 10.0, max_keys=2, clock=lambda: now[0])
        assert limited.warning("refused", key="a", n=1)
        for _ in range(5):
            assert not limited.warning("refused", key="a", n=2)
        assert limited.error("other")  # its own key (the event)
        assert limited.pending() == {"a": 5}
        now[0] = 10.0
        assert limited.warning("refused", key="a", n=3)
        assert not limited.warning("refused", key="a", n=4)
        limited.info("third")  # more keys than max_keys: the oldest ("other") is forgotten
        assert set(limited.pending()) == {"a"}
    assert [(e["event"], e.get("n"), e.get("repeated"), e["log_level"]) for e in logs] == [
        ("refused", 1, None, "warning"), ("other", None, None, "error"), ("refused", 3, 5, "warning"),
        ("third", None, None, "info")]
    assert (limited.emitted, limited.suppressed) == (4, 6)
    assert RateLimitedLog(structlog.get_logger(), 0.0).log(logging.INFO, "x") is True


# --- the daemon: a real gatewayd process, a simulated PLC polled every 50 ms ---------------------------------

MAP = """
gateway:
  shm: {{mode: "0660", group: null}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms}}
devices:
  d:
    bus: plc
    poll: 50ms
    segments:
      n_{sfx}:
        direction: to_ros
        fields:
          v: {{type: UINT, from: {{holding: 0}}}}
"""
NOMINAL = 20.0  # polls per second of a 50 ms device
FD_LIMIT = 256  # the daemon's RLIMIT_NOFILE in the flood test (soft and hard: it cannot raise it)


class LimitedRig(Rig):
    """A Rig whose daemon runs under a low descriptor limit it cannot raise (systemd's 1,024, scaled down)."""

    async def start(self) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(self.map_path),
             "--control-socket", self.socket, "--log", "json"],
            stdout=self._log, stderr=subprocess.STDOUT, env=env, cwd=REPO,
            preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (FD_LIMIT, FD_LIMIT)),
        )
        await until(self._ready, 15.0, "gatewayd to answer on its control socket")


async def _polls(rig: Rig) -> tuple[float, int]:
    """The device's poll counter and the daemon's uptime of the same snapshot (so staleness cancels out)."""
    status = (await request(rig.socket, "status", timeout=15.0))["status"]
    return float(status["uptime_s"]), int(status["devices"]["d"]["polls"])


async def _rate_during(rig: Rig, load: Callable[[], Any], seconds: float) -> float:
    """Polls per second of device d over about `seconds` while `load()` (a coroutine) runs, then is cancelled."""
    t0, p0 = await _polls(rig)
    task = asyncio.create_task(load())
    try:
        await asyncio.sleep(seconds)  # the measurement window itself: polls counted over a fixed time
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    t1, p1 = await _polls(rig)
    return (p1 - p0) / (t1 - t0)


def _fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def _all_json(text: str) -> list[str]:
    """The log lines that are not JSON objects (there should be none)."""
    bad = []
    for line in text.splitlines():
        try:
            if not isinstance(json.loads(line), dict):
                bad.append(line)
        except ValueError:
            bad.append(line)
    return bad


async def _idle() -> None:
    await asyncio.Event().wait()


@pytest.mark.timeout(90)
async def test_flood_of_idle_connections_keeps_descriptors_log_and_polling_bounded(tmp_path: Path) -> None:
    """300 idle connections under a 256-descriptor limit: fds stay bounded, log small, polling on, status after."""
    async with SimServer() as plc, LimitedRig(tmp_path, MAP, plc=plc.port) as rig:
        assert rig.proc is not None
        await until(lambda: rig.segment("d", "n")["quality"] == "GOOD", what="polling")
        base_fds = _fds(rig.proc.pid)
        baseline = await _rate_during(rig, _idle, 3.0)
        log_before = rig.log_path.stat().st_size
        conns: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []
        fds_seen: list[int] = []

        async def flood() -> None:
            try:
                for _ in range(300):
                    conns.append(await asyncio.open_unix_connection(rig.socket))
                    fds_seen.append(_fds(rig.proc.pid) if rig.proc else 0)
                await asyncio.Event().wait()
            finally:  # the idle clients go away at the end of the window (else they time out after 10 s)
                for _, writer in conns:
                    writer.close()

        flooded = await _rate_during(rig, flood, 4.0)
        assert len(conns) == 300
        status = (await request(rig.socket, "status", timeout=15.0))["status"]
        control = status["control"]
        log_growth = rig.log_path.stat().st_size - log_before
        print(f"\nbaseline {baseline:.1f} polls/s, with 300 idle connections {flooded:.1f} polls/s; daemon fds "
              f"{base_fds} before, at most {max(fds_seen)} during (limit {FD_LIMIT}); log grew {log_growth} B; "
              f"control {control}")
        assert control["waited"] >= 1 and control["timed_out"] >= control["max_clients"]
        assert max(fds_seen) <= base_fds + control["max_clients"] + 4, (base_fds, max(fds_seen))
        assert log_growth < 8192, log_growth  # one event per kind per 10 s, not one per connection
        assert flooded >= 0.8 * min(baseline, NOMINAL), (flooded, baseline)
        await until(lambda: _status_answers(rig), 15.0, "status for a fresh client after the flood")
        assert not _all_json(rig.log())


async def _status_answers(rig: Rig) -> bool:
    return (await request(rig.socket, "status", timeout=2.0)).get("ok") is True


@pytest.mark.timeout(90)
async def test_200_clients_polling_status_do_not_slow_a_50ms_device(tmp_path: Path) -> None:
    """200 clients asking for status as fast as they can: the device still polls at >= 80 % of its rate."""
    async with SimServer() as plc, Rig(tmp_path, MAP, plc=plc.port) as rig:
        await until(lambda: rig.segment("d", "n")["quality"] == "GOOD", what="polling")
        baseline = await _rate_during(rig, _idle, 3.0)
        answered = [0]

        async def poller() -> None:
            for _ in range(100_000):  # bounded; cancelled at the end of the window long before
                try:
                    reply = await request(rig.socket, "status", timeout=5.0)
                    answered[0] += reply.get("ok") is True
                except (ConnectionError, TimeoutError):
                    pass  # the queue stayed full for 5 s: try again

        async def pollers() -> None:
            await asyncio.gather(*(poller() for _ in range(200)))

        loaded = await _rate_during(rig, pollers, 4.0)
        control = (await rig.status())["control"]
        print(f"\nbaseline {baseline:.1f} polls/s, with 200 status pollers {loaded:.1f} polls/s; "
              f"{answered[0] / 4.0:.0f} status replies/s; control {control}")
        assert answered[0] > 200  # the pollers were answered, not only refused
        assert loaded >= 0.8 * min(baseline, NOMINAL), (loaded, baseline)
        assert not _all_json(rig.log())
