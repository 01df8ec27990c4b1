"""Where each runtime dependency of pyproject.toml comes from in the Debian package: Debian 12 or PyPI.

    python3 tools/deb/pydeps.py requirements   # the PyPI ones, as pip requirements (/usr/share/gatewayd/)
    python3 tools/deb/pydeps.py substvars      # gatewayd:Depends= and gatewayd:Recommends= for dh_gencontrol

Every dependency must be in exactly one table below, so a new one in pyproject.toml fails the build until
someone decides (docs/install.md, "Debian package", says why each is where it is).
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"

# Debian 12's version of each, checked against the code: the daemon-level tests (metrics, reload, Modbus TCP/RTU,
# serial BMS, CANopen, DBC, zenoh) pass in a Debian 12 root with these versions. pyproject's floors are higher
# for some (structlog >= 25.1, prometheus-client >= 0.20, uvloop >= 0.19): those are what PyPI installs resolve.
DEBIAN = {
    "pyyaml": "python3-yaml",  # 6.0
    "pyserial": "python3-serial",  # 3.5
    "structlog": "python3-structlog",  # 22.3
    "numpy": "python3-numpy",  # 1.24
    "xxhash": "python3-xxhash",  # 3.2
    "prometheus-client": "python3-prometheus-client",  # 0.16 (imported only by maps with metrics:)
}
# Installed by apt by default, not required: `gatewayd --loop auto` runs on asyncio's loop without it.
RECOMMENDS = {"uvloop": "python3-uvloop"}  # 0.17
# Not in Debian 12, or (python-can) needed newer than Debian's 4.1 by cantools from PyPI: pip installs these into
# /opt/gatewayd/venv. posix-ipc and eclipse-zenoh are compiled, so no architecture-independent package can carry them.
PYPI = {"posix-ipc", "python-can", "canopen", "cantools", "rosbags", "eclipse-zenoh"}
# Runtime dependencies the installed package does not need (none now: pymodbus, which only the simulators and the
# tests import, is in pyproject's `sim` and `test` extras).
NOT_INSTALLED: set[str] = set()


def normalize(name: str) -> str:
    """A distribution name as PEP 503 compares them."""
    return re.sub(r"[-_.]+", "-", name).lower()


def dependencies(pyproject: Path = PYPROJECT) -> dict[str, str]:
    """pyproject.toml's runtime requirements, by normalized name."""
    specs: list[str] = tomllib.loads(pyproject.read_text())["project"]["dependencies"]
    found: dict[str, str] = {}
    for spec in specs:
        match = re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", spec)
        if match is None:
            raise ValueError(f"{pyproject}: cannot read the requirement {spec!r}")
        found[normalize(match.group())] = spec
    return found


def unplaced(deps: dict[str, str]) -> list[str]:
    """Dependencies in no table, or in more than one."""
    tables = [set(DEBIAN), set(RECOMMENDS), PYPI, NOT_INSTALLED]
    return sorted(name for name in deps if sum(name in t for t in tables) != 1)


def requirements(deps: dict[str, str]) -> str:
    """The PyPI-only requirements with pyproject's version ranges, one a line."""
    return "".join(f"{deps[name]}\n" for name in sorted(PYPI & set(deps)))


def substvars(deps: dict[str, str]) -> str:
    """Depends and Recommends on the Debian packages, for debian/gatewayd.substvars."""
    depends = ", ".join(sorted(pkg for name, pkg in DEBIAN.items() if name in deps))
    recommends = ", ".join(sorted(pkg for name, pkg in RECOMMENDS.items() if name in deps))
    return f"gatewayd:Depends={depends}\ngatewayd:Recommends={recommends}\n"


def main(argv: list[str]) -> int:
    """Print the requirements or the substvars; exit 1 if a dependency has no place."""
    if len(argv) != 1 or argv[0] not in ("requirements", "substvars"):
        print(__doc__, file=sys.stderr)
        return 64
    deps = dependencies()
    missing = unplaced(deps)
    if missing:
        print(f"tools/deb/pydeps.py: place {', '.join(missing)} in exactly one table (Debian or PyPI)",
              file=sys.stderr)
        return 1
    print(requirements(deps) if argv[0] == "requirements" else substvars(deps), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
