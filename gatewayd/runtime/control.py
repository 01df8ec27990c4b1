"""The control socket: JSON lines over a Unix socket, one request and one reply per line, with bounded cost.

Anyone in the socket's group can connect, so nothing a client does may cost the daemon more than a bounded
amount of file descriptors, loop time, memory or log:

- at most `max_clients` connections are served at once. When they are all taken, the daemon accepts one more
  (it waits for a slot, and shows that someone is waiting) and stops accepting: further connections wait in
  the kernel's listen queue (`BACKLOG`), holding no descriptor of the daemon, and beyond it the kernel turns
  them away (the client sees a reset and may retry, as `control_client.request` does) at no cost to the
  loop. So the socket holds at most `max_clients` + 2 descriptors. Accepting everything and answering the
  surplus "busy" was tried first: 200 clients retrying cost ~4,000 accepts a second and cut a 50 ms device's
  polling by 40 %;
- a connection that has not sent a complete request for `idle_timeout` seconds, or does not read its reply
  within it, is closed; while a connection waits for a slot, idle ones get `pressed_idle` seconds instead, so
  idle clients cannot keep active ones out for long;
- at most `ACCEPT_BURST` connections are accepted per loop iteration and at most `ACCEPT_RATE` a second (a
  token bucket), so clients asking as fast as they can take a bounded share of the loop from the device
  tasks (the rest wait in the listen queue);
- a request line is at most `line_limit` bytes (the StreamReader limit) and nests at most `max_depth` deep;
  a longer or deeper one gets `{"ok": false, "error": ...}` and, for the over-long line, the connection closes;
- an accept that fails (EMFILE, ENFILE, ENOBUFS) pauses accepting for `ACCEPT_RETRY` seconds;
- each kind of refusal or failure is one structured log event at most every `log_interval` seconds.

Streams: a handler may answer with a `Stream` instead of one reply (a capture, `runtime/capture.py`): its lines
are written as it yields them, each within `idle_timeout` (a client that stops reading is closed, as above:
the stream's producer never waits for it), until it ends; then the connection closes. Anything the client sends
meanwhile, or its hanging up, stops the stream (`Stream.stop`), and whatever ends the connection closes it
(`Stream.close`). A stream holds its client slot while it runs; how many may run at once is its handler's bound.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
import socket
from collections.abc import AsyncGenerator, Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import structlog

from gatewayd.ratelog import RateLimitedLog

log = structlog.get_logger()

Reply = dict[str, Any] | bytes
"""A reply object, or one already encoded as a JSON object (no newline): a cached status costs no re-encoding."""



class Stream(Protocol):
    """A long-lived reply: lines (JSON objects, no newline) until it ends; the connection closes after it."""

    def lines(self) -> AsyncGenerator[bytes, None]:
        """The lines, as they come; the last one says why it ended."""
        ...

    def stop(self, reason: str) -> None:
        """End soon (the client hung up or asked, the server closes): `lines` finishes with its last line."""
        ...

    def close(self) -> None:
        """Release what it holds (idempotent): called whenever the connection ends, served to the end or not."""
        ...


Handler = Callable[[dict[str, Any]], Reply | Stream]

MAX_CLIENTS = 16
IDLE_TIMEOUT = 10.0  # seconds without a complete request (or without reading a reply)
PRESSED_IDLE = 1.0  # the same while another connection waits for a slot
LINE_LIMIT = 4096  # bytes of one request line; requests are a command and a few arguments
MAX_DEPTH = 16  # nesting of a request's JSON; json.loads itself fails only near 1,000 (RecursionError)
BACKLOG = 64  # the kernel's listen queue: connections waiting there hold no descriptor of ours
ACCEPT_BURST = 4  # connections accepted per loop iteration
ACCEPT_RATE = 500.0  # connections accepted per second at most, averaged (a token bucket) ...
ACCEPT_TOKENS = 50.0  # ... over bursts of this many
ACCEPT_RETRY = 1.0  # seconds without accepting after accept() failed (out of descriptors or memory)
LOG_INTERVAL = 10.0  # seconds between two log events of one kind


@dataclass(slots=True)
class ControlStats:
    """Counters of the control socket, shown by `gatewayctl status` under "control"."""

    clients: int = 0  # being served now
    max_clients: int = MAX_CLIENTS
    served: int = 0  # connections served since start
    waited: int = 0  # connections that found every slot taken and waited for one
    refused: int = 0  # requests refused: too long, not JSON, not an object, too deep
    too_long: int = 0  # of which request lines over line_limit (the connection is closed)
    timed_out: int = 0  # closed while idle (no request, or the reply not read)
    errors: int = 0  # handler failures (a bug: answered as an error, logged)
    streams: int = 0  # streamed replies (captures) being served now
    streamed: int = 0  # streamed replies served since start
    accept_errors: int = 0  # accept() failures (descriptor or memory exhaustion)


def _error_line(error: str, **extra: Any) -> bytes:
    return json.dumps({"ok": False, "error": error, **extra}).encode() + b"\n"


def depth(value: object, limit: int) -> int:
    """How deep `value` nests lists and dicts, counting no further than `limit` + 1 (iterative: no recursion)."""
    deepest = 0
    stack: list[tuple[object, int]] = [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, dict | list):
            deepest = max(deepest, level)
            if level > limit:
                return level
            stack.extend((child, level + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def parse_request(line: bytes, max_depth: int = MAX_DEPTH) -> dict[str, Any]:
    """One request line as a JSON object; ValueError saying why not (RecursionError becomes ValueError)."""
    try:
        request = json.loads(line)
    except RecursionError:
        raise ValueError(f"nested deeper than {max_depth}") from None
    if not isinstance(request, dict):
        raise ValueError("a request is a JSON object")
    if depth(request, max_depth) > max_depth:
        raise ValueError(f"nested deeper than {max_depth}")
    return request


class ControlServer:
    """Serves `{"cmd": ...}` requests; the handler runs on the loop and must not block."""

    def __init__(self, path: str, handler: Handler, *, mode: int = 0o660, group: str | None = None,
                 max_clients: int = MAX_CLIENTS, idle_timeout: float = IDLE_TIMEOUT,
                 pressed_idle: float = PRESSED_IDLE, line_limit: int = LINE_LIMIT, max_depth: int = MAX_DEPTH,
                 log_interval: float = LOG_INTERVAL) -> None:
        self.path = path
        self._handler = handler
        self._mode = mode
        self._group = group
        self._idle_timeout = idle_timeout
        self._pressed_idle = pressed_idle
        self._line_limit = line_limit
        self._max_depth = max_depth
        self.stats = ControlStats(max_clients=max(1, max_clients))
        self._log = RateLimitedLog(log, log_interval)
        self._sock: socket.socket | None = None
        self._accepting = False
        self._tokens = ACCEPT_TOKENS
        self._refilled = 0.0  # loop time the bucket was last refilled
        self._held_until = 0.0  # loop time before which nothing is accepted (throttled, or accept failed)
        self._timer: asyncio.TimerHandle | None = None
        self._waiting: socket.socket | None = None  # accepted while every slot was taken
        self._tasks: dict[asyncio.Task[None], asyncio.StreamWriter | None] = {}
        self._idle: dict[asyncio.Task[None], tuple[asyncio.Timeout, float]] = {}  # clients awaiting a request
        self._streams: dict[asyncio.Task[None], Stream] = {}  # clients being streamed to

    async def start(self) -> None:
        """Bind the socket (replacing a stale one) and apply mode and group; raises OSError if it cannot."""
        path = Path(self.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        try:
            sock.bind(self.path)
            os.chmod(self.path, self._mode & 0o666)
            if self._group is not None:
                os.chown(self.path, -1, grp.getgrnam(self._group).gr_gid)
            sock.listen(BACKLOG)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self._resume()

    def status(self) -> dict[str, Any]:
        """The counters, for the daemon's status."""
        return asdict(self.stats)

    def _resume(self) -> None:
        if self._sock is None or self._accepting or self._waiting is not None:
            return
        loop = asyncio.get_running_loop()
        delay = self._held_until - loop.time()
        if delay > 0:
            if self._timer is None:
                self._timer = loop.call_later(delay, self._held_over)
            return
        loop.add_reader(self._sock.fileno(), self._accept_ready)
        self._accepting = True

    def _held_over(self) -> None:
        self._timer = None
        self._resume()

    def _hold(self, seconds: float) -> None:
        """Accept nothing for `seconds` (the listen queue holds what comes meanwhile)."""
        self._held_until = max(self._held_until, asyncio.get_running_loop().time() + seconds)
        self._pause()
        self._resume()

    def _token(self) -> bool:
        now = asyncio.get_running_loop().time()
        self._tokens = min(ACCEPT_TOKENS, self._tokens + (now - self._refilled) * ACCEPT_RATE)
        self._refilled = now
        if self._tokens < 1.0:
            self._hold((1.0 - self._tokens) / ACCEPT_RATE)
            return False
        self._tokens -= 1.0
        return True

    def _pause(self) -> None:
        if self._sock is not None and self._accepting:
            asyncio.get_running_loop().remove_reader(self._sock.fileno())
            self._accepting = False

    def _accept_ready(self) -> None:
        assert self._sock is not None
        for _ in range(ACCEPT_BURST):
            if not self._token():
                return
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE, ENFILE, ENOBUFS, ENOMEM: retry later instead of spinning
                self.stats.accept_errors += 1
                self._log.error("control socket cannot accept; pausing", key=("accept", exc.errno),
                                error=str(exc), retry_s=ACCEPT_RETRY, accept_errors=self.stats.accept_errors)
                self._hold(ACCEPT_RETRY)
                return
            conn.setblocking(False)
            if self.stats.clients < self.stats.max_clients:
                self._spawn(conn)
                continue
            self.stats.waited += 1
            self._waiting = conn
            self._pause()
            self._press()
            return

    def _spawn(self, conn: socket.socket) -> None:
        self.stats.clients += 1
        self.stats.served += 1
        task = asyncio.get_running_loop().create_task(self._client(conn), name="control client")
        self._tasks[task] = None
        task.add_done_callback(self._done)

    def _done(self, task: asyncio.Task[None]) -> None:
        self.stats.clients -= 1
        self._tasks.pop(task, None)
        self._idle.pop(task, None)
        if not task.cancelled() and (exc := task.exception()) is not None:
            self.stats.errors += 1
            self._log.error("control client failed", key=("client", type(exc).__name__), error=repr(exc)[:500])
        if self._waiting is not None and self._sock is not None:
            conn, self._waiting = self._waiting, None
            self._spawn(conn)
        self._resume()

    def _press(self) -> None:
        """Someone waits for a slot: clients idle for pressed_idle already are closed now, the others sooner."""
        for timeout, since in self._idle.values():
            when = timeout.when()
            due = since + self._pressed_idle
            if when is None or due < when:
                timeout.reschedule(due)

    async def _client(self, conn: socket.socket) -> None:
        try:
            reader, writer = await asyncio.open_unix_connection(sock=conn, limit=self._line_limit)
        except OSError:
            conn.close()
            return
        task = asyncio.current_task()
        assert task is not None
        self._tasks[task] = writer
        try:
            await self._converse(task, reader, writer)
        except (ConnectionError, TimeoutError):
            pass  # the client went away, or stopped reading its replies (counted where it timed out)
        finally:
            # abort, not close: close() waits to flush what the client never reads, keeping the fd and the
            # unsent replies for as long as the client holds its end open.
            writer.transport.abort()

    async def _next_line(self, task: asyncio.Task[None], reader: asyncio.StreamReader) -> bytes:
        loop = asyncio.get_running_loop()
        now = loop.time()
        idle = self._pressed_idle if self._waiting is not None else self._idle_timeout
        try:
            async with asyncio.timeout(idle) as timeout:
                self._idle[task] = (timeout, now)
                return await reader.readline()
        finally:
            self._idle.pop(task, None)

    async def _converse(self, task: asyncio.Task[None], reader: asyncio.StreamReader,
                        writer: asyncio.StreamWriter) -> None:
        while True:
            try:
                line = await self._next_line(task, reader)
            except TimeoutError:
                self.stats.timed_out += 1
                self._log.info("control client timed out", key="idle", timed_out=self.stats.timed_out,
                               waiting=self._waiting is not None)
                writer.write(_error_line("idle; closing"))
                return
            except ValueError:  # StreamReader: the line is over its limit (it discarded what it read)
                self.stats.refused += 1
                self.stats.too_long += 1
                self._log.warning("control request refused: line too long", key="too long",
                                  limit=self._line_limit, too_long=self.stats.too_long)
                writer.write(_error_line(f"request line over {self._line_limit} bytes; closing"))
                return
            if not line:
                return
            reply = self._reply(line)
            if not isinstance(reply, bytes):
                await self._stream(task, reply, reader, writer)
                return
            writer.write(reply)
            try:
                async with asyncio.timeout(self._idle_timeout):
                    await writer.drain()
            except TimeoutError:
                self.stats.timed_out += 1
                self._log.info("control client timed out", key="unread", timed_out=self.stats.timed_out,
                               reading=False)
                raise

    async def _stream(self, task: asyncio.Task[None], stream: Stream, reader: asyncio.StreamReader,
                      writer: asyncio.StreamWriter) -> None:
        """Write a stream's lines as they come, each read by the client within idle_timeout; stop it when the
        client sends anything or hangs up."""
        self.stats.streams += 1
        self.stats.streamed += 1
        self._streams[task] = stream
        hangup = asyncio.get_running_loop().create_task(self._hangup(reader, stream), name="control stream hangup")
        try:
            async with contextlib.aclosing(stream.lines()) as lines:
                async for line in lines:
                    writer.write(line + b"\n")
                    try:
                        async with asyncio.timeout(self._idle_timeout):
                            await writer.drain()
                    except TimeoutError:
                        self.stats.timed_out += 1
                        self._log.info("control client timed out", key="unread stream",
                                       timed_out=self.stats.timed_out, reading=False)
                        raise
        finally:
            self.stats.streams -= 1
            self._streams.pop(task, None)
            hangup.cancel()
            stream.close()

    @staticmethod
    async def _hangup(reader: asyncio.StreamReader, stream: Stream) -> None:
        """Stop the stream once the client sends anything or closes its end (a stream takes no requests)."""
        try:
            data = await reader.read(1)
        except (ConnectionError, ValueError):
            data = b""
        stream.stop("the client asked to stop" if data else "the client hung up")

    def _reply(self, line: bytes) -> bytes | Stream:
        try:
            request = parse_request(line, self._max_depth)
        except ValueError as exc:
            self.stats.refused += 1
            self._log.warning("control request refused: bad request", key="bad", error=str(exc),
                              refused=self.stats.refused)
            return _error_line(f"bad request: {exc}")
        try:
            reply = self._handler(request)
        # A connection is a task boundary like a device task's: a failing handler (a bug) must cost one
        # error reply and one rate-limited event, never the connection with a traceback on stderr.
        except Exception as exc:
            self.stats.errors += 1
            self._log.error("control request failed", key=("failed", type(exc).__name__),
                            cmd=str(request.get("cmd"))[:64], error=repr(exc)[:500], errors=self.stats.errors)
            return _error_line(f"internal error: {type(exc).__name__}")
        if isinstance(reply, bytes):
            return reply + b"\n"
        if isinstance(reply, dict):
            return json.dumps(reply).encode() + b"\n"
        return reply

    async def close(self) -> None:
        """Stop serving, close every client, remove the socket file (at exit; the next start binds anew)."""
        if self._sock is None:
            return
        self._pause()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._sock.close()
        self._sock = None
        if self._waiting is not None:
            self._waiting.close()
            self._waiting = None
        streams = list(self._streams)
        for stream in self._streams.values():
            stream.stop("the daemon stops")  # their last line says so, if the client reads it within a second
        if streams:
            await asyncio.wait(streams, timeout=1.0)
        tasks = list(self._tasks.items())
        for task, writer in tasks:
            if writer is not None:
                writer.transport.abort()  # an idle client's readline() ends at once and its task returns
            else:
                task.cancel()
        if tasks:
            await asyncio.wait([t for t, _ in tasks], timeout=1.0)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
