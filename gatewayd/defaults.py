"""Where things are by default and what exit codes mean, shared by `gatewayd` and `gatewayctl`."""

from __future__ import annotations

import os

EX_CONFIG = 78  # sysexits.h EX_CONFIG: the map is invalid
DEFAULT_CONFIG = "/etc/gatewayd/gatewayd.yaml"


def config_path(explicit: str | None) -> str:
    """--config, else $GATEWAYD_CONFIG, else the installed default."""
    return explicit or os.environ.get("GATEWAYD_CONFIG") or DEFAULT_CONFIG
