"""The control socket: JSON lines over a Unix socket, one request and one reply per line."""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import structlog

log = structlog.get_logger()

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class ControlServer:
    """Serves `{"cmd": ...}` requests; the handler runs on the loop and must not block."""

    def __init__(self, path: str, handler: Handler, *, mode: int = 0o660, group: str | None = None) -> None:
        self.path = path
        self._handler = handler
        self._mode = mode
        self._group = group
        self._server: asyncio.AbstractServer | None = None

    async def start(self) -> None:
        """Bind the socket (replacing a stale one) and apply mode and group; raises OSError if it cannot."""
        path = Path(self.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        self._server = await asyncio.start_unix_server(self._serve, path=self.path)
        os.chmod(self.path, self._mode & 0o666)
        if self._group is not None:
            os.chown(self.path, -1, grp.getgrnam(self._group).gr_gid)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                try:
                    request = json.loads(line)
                    if not isinstance(request, dict):
                        raise ValueError("a request is a JSON object")
                    reply = self._handler(request)
                except ValueError as exc:
                    reply = {"ok": False, "error": f"bad request: {exc}"}
                writer.write(json.dumps(reply).encode() + b"\n")
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    async def close(self) -> None:
        """Stop serving and remove the socket file (at exit; the next start binds anew)."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

