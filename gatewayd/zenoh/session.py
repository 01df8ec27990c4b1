"""The zenoh configuration gatewayd opens its session with, built from the map's ZenohSettings.

Multicast scouting is always off (whatever a site's JSON5 file says): gatewayd finds its router or peers only
through configured locators. Gossip stays on in peer mode only, where rmw_zenoh's peers need it to form the
direct links rmw_zenohd will not broker; a client talks to its router alone. Timestamping is on because a
zenoh-ext AdvancedPublisher (TRANSIENT_LOCAL topics) requires it. A client that cannot reach its router fails
to open after `OPEN_TIMEOUT_MS`; the publisher retries with a backoff, off the event loop.

With a site file (`config:`: TLS, access control), the file is the base and the map's keys override it;
`connect`/`listen` left at their defaults in the map keep the file's endpoints.
"""

from __future__ import annotations

import json

import zenoh

from gatewayd.model import ZenohSettings

OPEN_TIMEOUT_MS = 1000


def zenoh_config(settings: ZenohSettings, *, listen: bool = True) -> zenoh.Config:
    """The session config for `settings`; `listen=False` for a command-line tool (it never accepts links)."""
    defaults = ZenohSettings()
    cfg = zenoh.Config.from_file(settings.config) if settings.config else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.mode))
    if settings.config is None or settings.connect != defaults.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if not listen:
        cfg.insert_json5("listen/endpoints", "[]")
    elif settings.config is None or settings.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", json.dumps(settings.mode == "peer"))
    cfg.insert_json5("timestamping/enabled", "true")
    cfg.insert_json5("connect/timeout_ms", str(OPEN_TIMEOUT_MS))
    return cfg


def open_session(settings: ZenohSettings, *, listen: bool = True) -> zenoh.Session:
    """Open a session (blocks up to OPEN_TIMEOUT_MS in client mode; zenoh.ZError when nothing answers)."""
    return zenoh.open(zenoh_config(settings, listen=listen))
