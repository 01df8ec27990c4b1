"""The client side of the daemon's control socket (JSON lines over a Unix socket)."""

from __future__ import annotations

import asyncio
import json
from typing import Any


async def request(path: str, cmd: str, timeout: float = 2.0, **args: Any) -> dict[str, Any]:
    """The client side: send one command, return the reply (raises OSError or TimeoutError)."""
    async with asyncio.timeout(timeout):
        reader, writer = await asyncio.open_unix_connection(path)
        try:
            writer.write(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
            await writer.drain()
            line = await reader.readline()
        finally:
            writer.close()
    reply: dict[str, Any] = json.loads(line)
    return reply
