"""The client side of the daemon's control socket (JSON lines over a Unix socket)."""

from __future__ import annotations

import asyncio
import json
from typing import Any

RETRY = 0.05  # seconds before connecting again when the daemon's listen queue was full


class ControlBusy(ConnectionResetError):
    """The daemon's listen queue stayed full (it serves a bounded number of clients at once) until the timeout."""


async def request(path: str, cmd: str, timeout: float = 2.0, **args: Any) -> dict[str, Any]:
    """Send one command, return the reply (raises OSError, ControlBusy or TimeoutError).

    The daemon serves a bounded number of clients at once and lets a bounded queue wait; beyond it the kernel
    resets the connection before the request gets through. That is retried every RETRY s until `timeout`.
    Any reply, an error included, is returned as it came.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    line = json.dumps({"cmd": cmd, **args}).encode() + b"\n"
    while True:
        try:
            async with asyncio.timeout_at(deadline):
                return await _once(path, line)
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
