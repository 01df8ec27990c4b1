"""The device map: YAML with marks in, every problem at once out, or one frozen `gatewayd.model.Config`.

    load(path)            Config, or ConfigError listing every error (warnings are dropped)
    validate(path)        (Config or None, errors and warnings in file order)
    loads(text, filename) Config from text, for tests; raises ConfigError

Problems carry the file as the caller gave it, a 1-based line and column of the offending value (the key, for
unknown keys and names; the parent mapping, for missing keys) and the dotted key path. docs/config.md lists
every key. Devices that say `profile:` are expanded here, from `profiles.d/` next to the map or the shipped
`gatewayd/profiles/` (docs/profiles.md); a problem inside a profile is located in the profile's file and names
the device (`Problem.via`).
"""

from __future__ import annotations

import logging
import os

from gatewayd.config.parse import parse_map
from gatewayd.config.source import read_text
from gatewayd.errors import ConfigError, Problem
from gatewayd.model import Config

__all__ = ["load", "loads", "validate"]

_log = logging.getLogger(__name__)


def validate(path: str | os.PathLike[str]) -> tuple[Config | None, list[Problem]]:
    """Parse a map file and return all its problems, warnings included; Config is None if any is an error.

    For `gatewayctl validate` and for the daemon, which logs the warnings of a map it accepts. It never raises:
    as a last line of defence, an unexpected exception while reading the map (a bug: every known bad input
    has its own located problem) becomes one problem at the file, and is logged with its traceback.
    """
    file = os.fspath(path)
    try:
        text = read_text(file, "map")
        if isinstance(text, Problem):
            return None, [text]
        return parse_map(text, file)
    except Exception as exc:  # the one broad except here: the daemon's reload relies on validate() never raising
        _log.error("internal error while reading the map %s", file, exc_info=True)
        return None, [Problem(file, 1, 1, "", f"internal error while reading the map: {type(exc).__name__}: {exc}")]


def load(path: str | os.PathLike[str]) -> Config:
    """The map's Config; raises ConfigError with every error if there is any."""
    config, problems = validate(path)
    return _checked(config, problems)


def loads(text: str, filename: str = "<string>") -> Config:
    """The Config of a map given as text (tests, and maps that do not live in a file)."""
    config, problems = parse_map(text, filename)
    return _checked(config, problems)


def _checked(config: Config | None, problems: list[Problem]) -> Config:
    if config is None:
        raise ConfigError([p for p in problems if not p.warning])
    return config
