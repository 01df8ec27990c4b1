"""`gatewayctl --remote ROBOT dump DEVICE` / `status`: the same answers as on the robot, over zenoh.

A zenoh `get` on the robot's fleet queryables (gatewayd.zenoh.queries): `gatewayd/<robot>/@dump/<device>`
and `gatewayd/<robot>/@status`. The session is built from the local map's `zenoh:` section (or given
locators), always as a client that listens on nothing, multicast scouting off.
"""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any

from gatewayd.errors import RemoteError
from gatewayd.model import ZenohSettings
from gatewayd.zenoh import keyexpr

TIMEOUT = 3.0  # seconds to wait for the robot's answer


def query(settings: ZenohSettings, key: str, timeout: float = TIMEOUT) -> Any:
    """The JSON of the one reply to a get on `key`; RemoteError when none comes or it is an error."""
    import zenoh  # imported here: the local commands of gatewayctl never load zenoh

    from gatewayd.zenoh.session import open_session

    tool = replace(settings, mode="client", listen=())
    try:
        session = open_session(tool, listen=False)
    except zenoh.ZError as exc:
        raise RemoteError(f"no zenoh router at {', '.join(settings.connect)}: {exc}") from exc
    try:
        for reply in session.get(key, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            assert reply.err is not None
            raise RemoteError(f"{key}: {reply.err.payload.to_bytes().decode(errors='replace')}")
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() unannotated
    raise RemoteError(f"no answer on {key} within {timeout:g} s: is gatewayd running there with fleet.robot set?")


def dump(settings: ZenohSettings, robot: str, device: str, timeout: float = TIMEOUT) -> dict[str, Any]:
    """A remote device in the `dump --json` shape."""
    state: dict[str, Any] = query(settings, keyexpr.dump_key(robot, device), timeout)
    return state


def status(settings: ZenohSettings, robot: str, timeout: float = TIMEOUT) -> dict[str, Any]:
    """A remote daemon's status, as the control socket's `status` returns it."""
    state: dict[str, Any] = query(settings, keyexpr.status_key(robot), timeout)
    return state
