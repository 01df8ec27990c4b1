"""The client side of the daemon's control socket (JSON lines over a Unix socket)."""

from __future__ import annotations

import asyncio
import json
from typing import Any

RETRY = 0.05  # seconds before asking again when the daemon is serving its maximum of clients


class ControlBusy(OSError):
    """The daemon kept answering "busy" (it serves a bounded number of clients at once) until the timeout."""


async def request(path: str, cmd: str, timeout: float = 2.0, **args: Any) -> dict[str, Any]:
    """Send one command, return the reply (raises OSError, ControlBusy or TimeoutError).

    A "busy" answer (the daemon serves its maximum of clients) is retried until `timeout`; any other reply,
    an error included, is returned as it came.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    line = json.dumps({"cmd": cmd, **args}).encode() + b"\n"
    while True:
        async with asyncio.timeout_at(deadline):
            reply = await _once(path, line)
        if not reply.get("busy"):
            return reply
        if loop.time() + RETRY >= deadline:
            raise ControlBusy(f"{path}: {reply.get('error', 'busy')}")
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
