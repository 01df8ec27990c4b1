"""The control socket: JSON lines over a Unix socket, one request and one reply per line, with bounded cost.

Anyone in the socket's group can connect, so nothing a client does may cost the daemon more than a bounded
amount of file descriptors, memory, CPU or log:

- at most `max_clients` connections are served at once; one more is accepted, answered with one JSON error
  line (`"busy": true`) and closed in the same loop iteration, so it holds its descriptor for microseconds and
  the client learns why (a connection left in the listen queue would hang the client instead, and a flood of
  them would still hold the queue). The descriptors the socket can hold are thus `max_clients` plus at most
  `BACKLOG` accepted in one burst before they are turned away;
- a connection that has not sent a complete request for `idle_timeout` seconds, or does not read its reply
  within it, is closed;
- a request line is at most `line_limit` bytes (the StreamReader limit) and nests at most `max_depth` deep;
  a longer or deeper one gets `{"ok": false, "error": ...}` and, for the over-long line, the connection closes;
- each kind of refusal is one structured log event at most every `log_interval` seconds (RateLimitedLog).
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import structlog

from gatewayd.ratelog import RateLimitedLog

log = structlog.get_logger()

Reply = dict[str, Any] | bytes
"""A reply object, or one already encoded as a JSON object (no newline): a cached status costs no re-encoding."""

Handler = Callable[[dict[str, Any]], Reply]

MAX_CLIENTS = 16
IDLE_TIMEOUT = 10.0  # seconds without a complete request (or without reading a reply)
LINE_LIMIT = 4096  # bytes of one request line; requests are a command and a few arguments
MAX_DEPTH = 16  # nesting of a request's JSON; json.loads itself fails only near 1,000 (RecursionError)
BACKLOG = 64  # listen queue, and how many connections asyncio accepts in one go
LOG_INTERVAL = 10.0  # seconds between two log events of one kind of refusal


@dataclass(slots=True)
class ControlStats:
    """Counters of the control socket, shown by `gatewayctl status` under "control"."""

    clients: int = 0  # being served now
    max_clients: int = MAX_CLIENTS
    served: int = 0  # connections served since start
    refused: int = 0  # turned away because max_clients were being served
    timed_out: int = 0  # closed after idle_timeout without a request or without reading the reply
    too_long: int = 0  # request lines over line_limit
    bad_requests: int = 0  # not JSON, not an object, too deep
    errors: int = 0  # handler failures (a bug: answered as an error, logged)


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
                 max_clients: int = MAX_CLIENTS, idle_timeout: float = IDLE_TIMEOUT, line_limit: int = LINE_LIMIT,
                 max_depth: int = MAX_DEPTH, log_interval: float = LOG_INTERVAL) -> None:
        self.path = path
        self._handler = handler
        self._mode = mode
        self._group = group
        self._idle_timeout = idle_timeout
        self._line_limit = line_limit
        self._max_depth = max_depth
        self._server: asyncio.AbstractServer | None = None
        self._clients: dict[asyncio.StreamWriter, asyncio.Task[Any] | None] = {}
        self.stats = ControlStats(max_clients=max_clients)
        self._log = RateLimitedLog(log, log_interval)
        self._busy = _error_line(f"busy: {max_clients} clients connected; retry", busy=True)

    async def start(self) -> None:
        """Bind the socket (replacing a stale one) and apply mode and group; raises OSError if it cannot."""
        path = Path(self.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        self._server = await asyncio.start_unix_server(self._serve, path=self.path, limit=self._line_limit,
                                                       backlog=BACKLOG)
        os.chmod(self.path, self._mode & 0o666)
        if self._group is not None:
            os.chown(self.path, -1, grp.getgrnam(self._group).gr_gid)

    def status(self) -> dict[str, Any]:
        """The counters, for the daemon's status."""
        return asdict(self.stats)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        stats = self.stats
        if stats.clients >= stats.max_clients:
            stats.refused += 1
            self._log.warning("control client refused: too many clients", key="busy", clients=stats.clients,
                              refused=stats.refused)
            writer.write(self._busy)  # a fresh socket's buffer takes it at once: close() does not wait
            writer.close()
            return
        stats.clients += 1
        stats.served += 1
        self._clients[writer] = asyncio.current_task()
        try:
            await self._converse(reader, writer)
        except (ConnectionError, TimeoutError):
            pass  # the client went away, or stopped reading its replies (counted where it timed out)
        finally:
            stats.clients -= 1
            self._clients.pop(writer, None)
            writer.close()

    async def _converse(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while True:
            try:
                async with asyncio.timeout(self._idle_timeout):
                    line = await reader.readline()
            except TimeoutError:
                self.stats.timed_out += 1
                self._log.info("control client timed out", key="idle", after_s=self._idle_timeout,
                               timed_out=self.stats.timed_out)
                writer.write(_error_line(f"idle for {self._idle_timeout} s; closing"))
                return
            except ValueError:  # StreamReader: the line is over its limit (it discarded what it read)
                self.stats.too_long += 1
                self._log.warning("control request refused: line too long", key="too long",
                                  limit=self._line_limit, too_long=self.stats.too_long)
                writer.write(_error_line(f"request line over {self._line_limit} bytes; closing"))
                return
            if not line:
                return
            writer.write(self._reply(line))
            try:
                async with asyncio.timeout(self._idle_timeout):
                    await writer.drain()
            except TimeoutError:
                self.stats.timed_out += 1
                self._log.info("control client timed out", key="unread", after_s=self._idle_timeout,
                               timed_out=self.stats.timed_out, reading=False)
                raise

    def _reply(self, line: bytes) -> bytes:
        try:
            request = parse_request(line, self._max_depth)
        except ValueError as exc:
            self.stats.bad_requests += 1
            self._log.warning("control request refused: bad request", key="bad", error=str(exc),
                              bad_requests=self.stats.bad_requests)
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
        return (reply if isinstance(reply, bytes) else json.dumps(reply).encode()) + b"\n"

    async def close(self) -> None:
        """Stop serving and remove the socket file (at exit; the next start binds anew)."""
        if self._server is not None:
            self._server.close()
            clients = dict(self._clients)
            for writer in clients:  # idle clients: their readline() ends at once, their tasks return
                writer.close()
            tasks = [t for t in clients.values() if t is not None]
            if tasks:
                await asyncio.wait(tasks, timeout=1.0)
            await self._server.wait_closed()
            self._server = None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
