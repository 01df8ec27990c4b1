"""The fleet queryables: what `gatewayctl dump`/`status` show, answered over zenoh for `--remote`.

    gatewayd/<robot>/<device>/<segment>   one segment in the `dump --json` shape (read from shared memory)
    gatewayd/<robot>/@dump/<device>       a device in the `dump --json` shape
    gatewayd/<robot>/@status              the daemon's status (what the control socket's `status` returns)

Wildcards are answered: `gatewayd/robot1/bms/*` gets one reply per segment of bms. Handlers run on zenoh's
threads and read segments as any peer does; the status comes from the event loop through `status`, which the
publisher makes thread-safe.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import structlog
import zenoh

from gatewayd.model import Config
from gatewayd.snapshot import device_state, segment_state
from gatewayd.zenoh import keyexpr

log = structlog.get_logger()

Status = Callable[[], dict[str, Any]]


class FleetQueries:
    """The three queryables of one robot (see the module docstring)."""

    def __init__(self, config: Config, robot: str, status: Status | None) -> None:
        self._config = config
        self._robot = robot
        self._status = status
        self._handles: list[Any] = []

    def declare(self, session: zenoh.Session) -> None:
        """Declare the queryables (called once the session is open)."""
        r = self._robot
        self._handles = [
            session.declare_queryable(keyexpr.values_pattern(r), self._on_values),
            session.declare_queryable(keyexpr.dump_pattern(r), self._on_dump),
            session.declare_queryable(keyexpr.status_key(r), self._on_status),
        ]

    def undeclare(self) -> None:
        """Stop answering."""
        for handle in self._handles:
            handle.undeclare()
        self._handles.clear()

    def _on_values(self, query: zenoh.Query) -> None:
        for device, segment in self._config.segments():
            key = keyexpr.fleet_key(self._robot, device.name, segment.name)
            if query.key_expr.intersects(zenoh.KeyExpr(key)):
                query.reply(key, _payload(segment_state(segment)))

    def _on_dump(self, query: zenoh.Query) -> None:
        for device in self._config.devices:
            key = keyexpr.dump_key(self._robot, device.name)
            if query.key_expr.intersects(zenoh.KeyExpr(key)):
                query.reply(key, _payload(device_state(device)))

    def _on_status(self, query: zenoh.Query) -> None:
        if self._status is None:
            query.reply_err(b"this gatewayd was started without a status source")
            return
        try:
            status = self._status()
        except Exception as exc:  # the loop may be stopping or busy: answer with why instead of hanging
            log.warning("zenoh status query failed", error=str(exc))
            query.reply_err(f"status unavailable: {exc}".encode())
            return
        query.reply(keyexpr.status_key(self._robot), _payload(status))


def _payload(state: dict[str, Any]) -> bytes:
    return json.dumps(state).encode()
