"""The client side of the daemon's control socket (JSON lines over a Unix socket)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

_T = TypeVar("_T")

RETRY = 0.05  # seconds before connecting again when the daemon's listen queue was full


class ControlBusy(ConnectionResetError):
    """The daemon's listen queue stayed full (it serves a bounded number of clients at once) until the timeout."""


async def request(path: str, cmd: str, timeout: float = 2.0, **args: Any) -> dict[str, Any]:
    """Send one command, return the reply (raises OSError, ControlBusy or TimeoutError).

    The daemon serves a bounded number of clients at once and lets a bounded queue wait; beyond it the kernel
    resets the connection before the request gets through. That is retried every RETRY s until `timeout`.
    Any reply, an error included, is returned as it came.
    """
    return await _retrying(path, json.dumps({"cmd": cmd, **args}).encode() + b"\n", timeout, _once)


async def _retrying(path: str, line: bytes, timeout: float, send: Callable[[str, bytes], Awaitable[_T]]) -> _T:
    """`send(path, line)` within `timeout`, connecting again every RETRY s while the daemon's queue is full."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        try:
            async with asyncio.timeout_at(deadline):
                return await send(path, line)
        except (ConnectionResetError, BrokenPipeError, BlockingIOError) as exc:  # uvloop: EAGAIN on a full queue
            if loop.time() + RETRY >= deadline:
                raise ControlBusy(f"{path}: the daemon's queue of clients stayed full ({exc})") from exc
        await asyncio.sleep(RETRY)


async def _once(path: str, line: bytes) -> dict[str, Any]:
    reader, writer = await asyncio.open_unix_connection(path)
    try:
        writer.write(line)
        await writer.drain()
        answer = await reader.readline()
    finally:
        writer.close()
    reply: dict[str, Any] = json.loads(answer)
    return reply


STREAM_LIMIT = 4 * 1024 * 1024  # bytes of one line of a streamed reply (a capture sends 1,024 frames a line)


class ReplyStream:
    """A streamed reply (a capture) after its first line: the next lines one by one, `stop` to end it early."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._reader = reader
        self._writer = writer

    async def next(self) -> dict[str, Any] | None:
        """The next line as an object; None when the daemon closed the connection (raises OSError, ValueError)."""
        line = await self._reader.readline()
        if not line:
            return None
        reply: dict[str, Any] = json.loads(line)
        return reply

    def stop(self) -> None:
        """Ask the daemon to end the stream (anything sent does); its last line still comes."""
        with contextlib.suppress(ConnectionError, RuntimeError):  # gone already: `next` returns None
            self._writer.write(b'{"cmd": "stop"}\n')

    def close(self) -> None:
        """Close the connection (the daemon ends the stream if it was still running)."""
        self._writer.close()


async def open_stream(path: str, cmd: str, timeout: float = 2.0, **args: Any) -> tuple[dict[str, Any], ReplyStream]:
    """Send one command answered by a stream: its first line (an acknowledgement or an error) within `timeout`,
    and the stream (close it). Raises like `request`."""
    return await _retrying(path, json.dumps({"cmd": cmd, **args}).encode() + b"\n", timeout, _open_stream)


async def _open_stream(path: str, line: bytes) -> tuple[dict[str, Any], ReplyStream]:
    reader, writer = await asyncio.open_unix_connection(path, limit=STREAM_LIMIT)
    stream = ReplyStream(reader, writer)
    try:
        writer.write(line)
        await writer.drain()
        first = await stream.next()
    except BaseException:
        writer.close()
        raise
    if first is None:
        writer.close()
        raise ConnectionResetError(f"{path}: the daemon closed the connection without an answer")
    return first, stream
