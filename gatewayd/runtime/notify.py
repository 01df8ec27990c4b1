"""The systemd notify protocol (READY, STATUS, WATCHDOG, STOPPING) over $NOTIFY_SOCKET; silent without it."""

from __future__ import annotations

import contextlib
import os
import socket


class Notifier:
    """Sends sd_notify datagrams; every method is a no-op when not started by systemd."""

    def __init__(self, address: str | None = None) -> None:
        self._address = address if address is not None else os.environ.get("NOTIFY_SOCKET")
        self._sock: socket.socket | None = None
        if self._address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            if self._address.startswith("@"):  # abstract namespace
                self._address = "\0" + self._address[1:]

    @property
    def enabled(self) -> bool:
        """Whether systemd gave us a notify socket (Type=notify)."""
        return self._sock is not None

    def send(self, **fields: str) -> None:
        """One datagram of KEY=value lines, e.g. send(READY="1", STATUS="ok")."""
        if self._sock is None or self._address is None:
            return
        payload = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        with contextlib.suppress(OSError):  # systemd gone (shutdown): nothing to tell anyone
            self._sock.sendto(payload, self._address)

    def watchdog_interval(self) -> float | None:
        """Half of $WATCHDOG_USEC in seconds when systemd asks for pings for this very process."""
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if not usec or (pid and pid != str(os.getpid())):
            return None
        return int(usec) / 2e6

    def close(self) -> None:
        """Release the socket at exit."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
