"""`gatewayctl doctor`: are the map's segments usable by the daemon and the ROS side, and if not, what to change."""

from __future__ import annotations

import grp
import os
import pwd
import stat
from dataclasses import dataclass
from pathlib import Path

from gatewayd.model import Config

SHM = Path("/dev/shm")
SYSCTL = Path("/proc/sys/fs/protected_regular")


@dataclass(frozen=True, slots=True)
class Finding:
    """One line of the report; `fix` says what to change."""

    level: str  # "ok", "warn", "FAIL"
    text: str
    fix: str | None = None


def _user(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


def _group(gid: int) -> str:
    try:
        return grp.getgrgid(gid).gr_name
    except KeyError:
        return str(gid)


def sysctl_findings(path: Path = SYSCTL) -> list[Finding]:
    """fs.protected_regular decides whether robin_bridge's O_CREAT opens work on another user's segments."""
    try:
        value = int(path.read_text().strip())
    except (OSError, ValueError):
        return [Finding("warn", f"cannot read {path}; assuming Debian's default fs.protected_regular = 2")]
    if value == 0:
        return [Finding("ok", "fs.protected_regular = 0: O_CREAT opens of other users' segments are allowed")]
    return [Finding("ok", f"fs.protected_regular = {value}: an unmodified robin_bridge (O_CREAT) can open only "
                    "segments owned by its own user, so gatewayd must run as the ROS user with robin_bridge "
                    "(docs/install.md)")]


LOGIND = (Path("/etc/systemd/logind.conf"), Path("/etc/systemd/logind.conf.d"))


def logind_findings(paths: tuple[Path, Path] = LOGIND) -> list[Finding]:
    """logind's RemoveIPC=yes (Debian's default) deletes a user's /dev/shm objects at its last logout."""
    conf, dropins = paths
    files = [conf, *sorted(dropins.glob("*.conf"))] if dropins.is_dir() else [conf]
    value = "yes"
    for f in files:
        try:
            for line in f.read_text().splitlines():
                key, sep, val = line.strip().partition("=")
                if sep and key.strip() == "RemoveIPC":
                    value = val.strip().lower()
        except OSError:
            continue
    if value in ("no", "false", "0", "off"):
        return [Finding("ok", "logind RemoveIPC=no: segments survive the ROS user's logout")]
    return [Finding("warn", "logind RemoveIPC is yes (the default): when the user gatewayd and the ROS nodes run "
                    "as logs out of its last session, logind deletes its segments",
                    "tools/install.sh writes /etc/systemd/logind.conf.d/gatewayd.conf with RemoveIPC=no; "
                    "or add it by hand and `systemctl restart systemd-logind`")]


def _daemon_uid(config: Config) -> int | None:
    from gatewayd.errors import SegmentError
    from gatewayd.shm import client

    for _, segment in config.segments():
        try:
            pid = client.read_meta(segment.name).daemon_pid
        except (SegmentError, OSError, ValueError):  # no readable sidecar: the daemon is unknown here
            continue
        try:
            return Path(f"/proc/{pid}").stat().st_uid
        except OSError:
            continue
    return None


def segment_findings(config: Config) -> list[Finding]:
    """Owner, group, mode and access of every data object, sidecar and semaphore of the map."""
    out: list[Finding] = []
    shm = config.gateway.shm
    want_gid: int | None = None
    if shm.group:
        try:
            want_gid = grp.getgrnam(shm.group).gr_gid
        except KeyError:
            out.append(Finding("FAIL", f"gateway.shm.group {shm.group!r} does not exist on this machine",
                               f"sudo groupadd {shm.group} and add the gatewayd and ROS users to it"))
    daemon_uid = _daemon_uid(config)
    me = os.geteuid()
    for _, segment in config.segments():
        for path in (SHM / segment.name, SHM / f"{segment.name}.meta", SHM / f"sem.{segment.name}"):
            try:
                st = path.stat()
            except FileNotFoundError:
                out.append(Finding("warn", f"{path} does not exist", "start gatewayd (it creates its segments)"))
                continue
            mode = stat.S_IMODE(st.st_mode)
            who = f"{path}: owner {_user(st.st_uid)}:{_group(st.st_gid)} mode {mode:04o}"
            if mode != shm.mode:
                fix = ("a ROS node created it first (robin_bridge uses 0700): stop the ROS nodes, "
                       "`gatewayctl clean`, start gatewayd first" if mode == 0o700 else
                       f"gatewayd applies {shm.mode:04o} when it (re)creates the segment")
                out.append(Finding("FAIL" if mode & 0o060 == 0 and shm.mode & 0o060 else "warn",
                                   f"{who}, map says {shm.mode:04o}", fix))
            elif want_gid is not None and st.st_gid != want_gid:
                out.append(Finding("warn", f"{who}, map says group {shm.group}",
                                   f"restart gatewayd or `chgrp {shm.group} {path}`"))
            elif daemon_uid is not None and st.st_uid != daemon_uid and daemon_uid != 0:
                out.append(Finding("FAIL", f"{who}, but gatewayd runs as {_user(daemon_uid)}",
                                   "run gatewayd and the ROS nodes as one user (docs/install.md)"))
            elif not os.access(path, os.R_OK | os.W_OK):
                out.append(Finding("warn", f"{who}: you ({_user(me)}) cannot read and write it",
                                   f"add yourself to group {_group(st.st_gid)} (`usermod -aG` then log in again)"))
            else:
                out.append(Finding("ok", who))
    if shm.group and want_gid is not None:
        members = set(grp.getgrnam(shm.group).gr_mem)
        if _user(me) not in members and os.getegid() != want_gid and me != 0:
            out.append(Finding("warn", f"you ({_user(me)}) are not in group {shm.group}",
                               f"sudo usermod -aG {shm.group} {_user(me)}"))
    return out


def run(config: Config) -> int:
    """Print every finding; exit 1 if any FAIL."""
    findings = sysctl_findings() + logind_findings() + segment_findings(config)
    for f in findings:
        print(f"{f.level:>4}: {f.text}" + (f"\n      fix: {f.fix}" if f.fix else ""))
    failed = sum(1 for f in findings if f.level == "FAIL")
    print(f"doctor: {failed} problem(s), {sum(1 for f in findings if f.level == 'warn')} warning(s)")
    return 1 if failed else 0
