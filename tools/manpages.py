"""Man pages gatewayd(8) and gatewayctl(1) from the commands' own argparse definitions, with argparse-manpage.

    PYTHONPATH=. python3 tools/manpages.py OUTDIR VERSION    # debian/rules runs it with Debian's python3

Run where the modules Debian 12 lacks are absent (a package build): the parsers need none of them, but the
command modules import `posix_ipc` at the top, so a module named in BUILD_ABSENT that cannot be imported is
replaced by an empty one while the parsers are built (a use of it at import time would fail loudly).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import os
import sys
import types
from pathlib import Path

# Debian's python3-argparse-manpage (PyPI: argparse-manpage), a build dependency: not in the venv, no stubs.
from build_manpages.manpage import Manpage  # type: ignore[import-not-found]

BUILD_ABSENT = ("posix_ipc",)

FILES = r"""
.SH FILES
.TP
.I /etc/gatewayd/gatewayd.yaml
the device map (a conffile: the demo map until edited)
.TP
.I /etc/gatewayd/profiles.d/
device profiles of your own, shadowing the shipped ones of the same name
.TP
.I /run/gatewayd/control.sock
the daemon's control socket (gatewayctl status, capture)
.TP
.I /dev/shm/NAME, /dev/shm/NAME.meta, /dev/shm/sem.NAME
a segment, its sidecar and its semaphore
.TP
.I /opt/gatewayd/venv
the venv that adds the modules Debian 12 lacks (pip install \-r /usr/share/gatewayd/requirements\-pypi.txt)
"""
WHATIS = {  # NAME's one-line description (whatis, apropos)
    "gatewayd": "fieldbus gateway daemon: robot devices to ROBIN shared-memory segments",
    "gatewayctl": "validate device maps, read and write segments, ask gatewayd for its status",
}
SEE_ALSO = {
    "gatewayd": "gatewayctl(1), systemd.service(5); /usr/share/doc/gatewayd/install.md",
    "gatewayctl": "gatewayd(8); /usr/share/doc/gatewayd/config.md, /usr/share/doc/gatewayd/segments.md",
}
EXIT_STATUS = {
    "gatewayd": "0 after SIGTERM or SIGINT, 78 for an invalid map, 64 for a \\-\\-loop that is not installed.",
    "gatewayctl": "0 on success, 78 for an invalid map, 64 for a usage error, 69 when the daemon cannot be reached.",
}


def placeholders(names: tuple[str, ...]) -> None:
    """Empty modules for the named ones that cannot be imported here."""
    for name in names:
        if name not in sys.modules and importlib.util.find_spec(name) is None:
            sys.modules[name] = types.ModuleType(name, "placeholder for building the man pages (tools/manpages.py)")


def daemon_parser() -> argparse.ArgumentParser:
    """gatewayd's parser."""
    from gatewayd.runtime import daemon

    return daemon.parser()


def page(parser: argparse.ArgumentParser, section: int, version: str, date: str) -> str:
    """One man page: argparse-manpage's body under a full title line, plus exit status, files, see also."""
    name = parser.prog
    parser.man_short_description = WHATIS[name]  # type: ignore[attr-defined]  # read by argparse-manpage
    body = str(Manpage(parser)).split("\n", 1)[1]  # its own .TH line names no section, date or source
    title = "System Administration" if section == 8 else "User Commands"
    return (f'.TH {name.upper()} {section} "{date}" "gatewayd {version}" "{title}"\n{body.rstrip()}\n'
            f".SH EXIT STATUS\n{EXIT_STATUS[name]}\n{FILES.lstrip()}.SH SEE ALSO\n{SEE_ALSO[name]}\n")


def main(argv: list[str]) -> int:
    """Write gatewayd.8 and gatewayctl.1 into OUTDIR."""
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 64
    out, version = Path(argv[0]), argv[1]
    epoch = int(os.environ.get("SOURCE_DATE_EPOCH", "0")) or None  # reproducible: dpkg sets it from the changelog
    when = datetime.datetime.fromtimestamp(epoch, datetime.UTC) if epoch else datetime.datetime.now(datetime.UTC)
    date = when.strftime("%Y-%m-%d")
    placeholders(BUILD_ABSENT)
    from gatewayd.ctl.main import parser as ctl_parser

    out.mkdir(parents=True, exist_ok=True)
    (out / "gatewayd.8").write_text(page(daemon_parser(), 8, version, date))
    (out / "gatewayctl.1").write_text(page(ctl_parser(), 1, version, date))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
