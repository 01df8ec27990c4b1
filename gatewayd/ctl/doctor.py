"""`gatewayctl doctor`: are the map's segments usable by the daemon and the ROS side, and if not, what to change."""

from __future__ import annotations

import grp
import os
import pwd
import stat
from dataclasses import dataclass
from pathlib import Path

from gatewayd import health
from gatewayd.model import Config

SHM = Path("/dev/shm")
SYSCTL = Path("/proc/sys/fs/protected_regular")
DEBIAN_PROTECTED_REGULAR = 2  # what Debian 12 ships, assumed when the sysctl cannot be read


@dataclass(frozen=True, slots=True)
class Finding:
    """One line of the report; `fix` says what to change."""

    level: str  # "ok", "warn", "FAIL"
    text: str
    fix: str | None = None


@dataclass(frozen=True, slots=True)
class RosUser:
    """The user robin_bridge runs as: `--ros-user`, else the user running doctor (`given` False)."""

    uid: int
    name: str
    given: bool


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


def read_sysctl(path: Path = SYSCTL) -> int | None:
    """The current fs.protected_regular, or None if it cannot be read."""
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def sysctl_findings(path: Path = SYSCTL) -> list[Finding]:
    """fs.protected_regular decides whether robin_bridge's O_CREAT opens work on another user's segments.

    The sysctl alone is no problem; `segment_findings` reports each data object it makes unusable.
    """
    value = read_sysctl(path)
    if value is None:
        return [Finding("warn", f"cannot read {path}; assuming Debian's default fs.protected_regular = "
                        f"{DEBIAN_PROTECTED_REGULAR}")]
    if value == 0:
        return [Finding("ok", "fs.protected_regular = 0: O_CREAT opens of other users' segments are allowed")]
    return [Finding("ok", f"fs.protected_regular = {value}: robin_bridge's shm_open(O_CREAT | O_RDWR) of a segment "
                    "is refused unless root or robin_bridge's own user owns it (each segment is checked below; "
                    "its sem_open is not refused)")]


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


def ros_user(name: str | None) -> RosUser | Finding:
    """Resolve `--ros-user` (a name or a uid); without it, the user running doctor. A FAIL if it is unknown."""
    if name is None:
        me = os.geteuid()
        return RosUser(me, _user(me), given=False)
    try:
        entry = pwd.getpwuid(int(name)) if name.isdigit() else pwd.getpwnam(name)
    except KeyError:
        return Finding("FAIL", f"--ros-user {name}: no such user on this machine",
                       "name the user your ROS nodes (robin_bridge) run as")
    return RosUser(entry.pw_uid, entry.pw_name, given=True)


def _daemon_uid(config: Config, out: list[Finding]) -> int | None:
    """The uid of the gatewayd whose pid the sidecars name, if it is alive; a dead one is reported in `out`."""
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
            owner = _owner(SHM / segment.name)
            out.append(Finding("warn", f"{SHM / segment.name}.meta names gatewayd pid {pid}, which is not running: "
                               f"the segments were left by a dead daemon{owner}",
                               "start gatewayd; if it will run as another user than the segments' owner, stop "
                               "the ROS nodes and `sudo gatewayctl clean` the map first"))
            return None
    return None


def _owner(path: Path) -> str:
    try:
        return f" (owner {_user(path.stat().st_uid)})"
    except OSError:
        return ""


@dataclass(frozen=True, slots=True)
class _Checks:
    """What every object of the map is checked against."""

    mode: int
    group: str | None
    want_gid: int | None
    daemon_uid: int | None
    ros: RosUser | None
    protected: int
    shm_dir: os.stat_result


def _sticky_refuses(checks: _Checks, st: os.stat_result) -> bool:
    """The kernel's may_create_in_sticky(): would robin_bridge's O_CREAT open of this existing file be refused?

    In a sticky directory, fs.protected_regular >= 1 refuses it if the directory is world-writable (/dev/shm is
    1777) and >= 2 also if it is group-writable, unless the file's owner is the directory's owner or the opener.
    """
    d = checks.shm_dir.st_mode
    if checks.ros is None or checks.protected < 1 or not d & stat.S_ISVTX or not stat.S_ISREG(st.st_mode):
        return False
    if st.st_uid in (checks.shm_dir.st_uid, checks.ros.uid):
        return False
    return bool(d & stat.S_IWOTH) or (bool(d & stat.S_IWGRP) and checks.protected >= 2)


def protected_regular_fix(ros: str) -> str:
    """The three ways out when robin_bridge, running as `ros`, cannot open a segment (docs/install.md)."""
    return (f"either run gatewayd as {ros}: stop the ROS nodes and gatewayd, `sudo gatewayctl clean` the map, "
            f"`sudo GATEWAYD_USER={ros} tools/install.sh` (docs/install.md), start gatewayd, then the ROS nodes; "
            "or set the sysctl to 0: `echo fs.protected_regular=0 | sudo tee /etc/sysctl.d/99-zz-gatewayd.conf "
            "&& sudo sysctl --system` (this turns off, for the whole machine, the protection against a user "
            "planting a file in /tmp or /dev/shm that another user's program, root's too, then opens with O_CREAT "
            "and trusts); or use the ROS nodes `gatewayctl codegen ros1|ros2` generates, which open existing "
            "segments without O_CREAT")


def _refused(path: Path, who: str, checks: _Checks, fix: str) -> Finding:
    assert checks.ros is not None  # _sticky_refuses said so
    ros = checks.ros
    text = (f"{who}: robin_bridge running as {ros.name} gets EACCES from shm_open(O_CREAT | O_RDWR) on it, "
            f"whatever the mode: fs.protected_regular = {checks.protected} refuses an O_CREAT open in sticky "
            f"{path.parent} of a file owned by neither the opener nor {_user(checks.shm_dir.st_uid)} (its "
            "sem_open is not refused: glibc opens an existing semaphore without O_CREAT)")
    if not ros.given:
        text += f"; checked for you ({ros.name}): `--ros-user USER` checks for the user your ROS nodes run as"
    return Finding("FAIL", text, fix)


def _permission_finding(path: Path, st: os.stat_result, who: str, checks: _Checks) -> Finding | None:
    """Mode, group, the daemon's user, and whether the user running doctor may read and write it."""
    mode = stat.S_IMODE(st.st_mode)
    if mode != checks.mode:
        fix = ("a ROS node created it first (robin_bridge uses 0700): stop the ROS nodes, "
               "`gatewayctl clean`, start gatewayd first" if mode == 0o700 else
               f"gatewayd applies {checks.mode:04o} when it (re)creates the segment")
        return Finding("FAIL" if mode & 0o060 == 0 and checks.mode & 0o060 else "warn",
                       f"{who}, map says {checks.mode:04o}", fix)
    if checks.want_gid is not None and st.st_gid != checks.want_gid:
        return Finding("warn", f"{who}, map says group {checks.group}",
                       f"restart gatewayd or `chgrp {checks.group} {path}`")
    if checks.daemon_uid is not None and st.st_uid != checks.daemon_uid and checks.daemon_uid != 0:
        return Finding("FAIL", f"{who}, but gatewayd runs as {_user(checks.daemon_uid)}",
                       "run gatewayd and the ROS nodes as one user (docs/install.md)")
    if not os.access(path, os.R_OK | os.W_OK):
        return Finding("warn", f"{who}: you ({_user(os.geteuid())}) cannot read and write it",
                       f"add yourself to group {_group(st.st_gid)} (`usermod -aG` then log in again)")
    return None


def segment_findings(config: Config, ros: str | None = None, sysctl: Path = SYSCTL) -> list[Finding]:
    """Owner, group, mode and access of every data object, sidecar and semaphore of the map.

    With fs.protected_regular >= 1, a data object owned by neither root nor the ROS user (`ros`, else the user
    running doctor) is a FAIL, whoever created it and whether or not its daemon still runs: robin_bridge's
    shm_open(O_CREAT) of it is refused. Sidecars and semaphores are never opened with O_CREAT once they exist.
    """
    out: list[Finding] = []
    shm = config.gateway.shm
    want_gid: int | None = None
    if shm.group:
        try:
            want_gid = grp.getgrnam(shm.group).gr_gid
        except KeyError:
            out.append(Finding("FAIL", f"gateway.shm.group {shm.group!r} does not exist on this machine",
                               f"sudo groupadd {shm.group} and add the gatewayd and ROS users to it"))
    user = ros_user(ros)
    if isinstance(user, Finding):
        out.append(user)
    value = read_sysctl(sysctl)
    try:
        shm_dir = SHM.stat()
    except OSError as e:
        return [*out, Finding("FAIL", f"{SHM}: {e.strerror}", "POSIX shared memory needs a tmpfs on /dev/shm")]
    checks = _Checks(shm.mode, shm.group, want_gid, _daemon_uid(config, out),
                     user if isinstance(user, RosUser) else None,
                     DEBIAN_PROTECTED_REGULAR if value is None else value, shm_dir)
    first_refused: Path | None = None
    # The health segment is only ever opened read-only by the generated nodes (never with robin_bridge's
    # O_CREAT | O_RDWR), so only its owner and mode are checked, not the sticky-directory refusal.
    read_only = set(health.segment_names(config))
    for name in (*(segment.name for _, segment in config.segments()), *read_only):
        data = SHM / name
        for path in (data, SHM / f"{name}.meta", SHM / f"sem.{name}"):
            try:
                st = path.stat()
            except FileNotFoundError:
                out.append(Finding("warn", f"{path} does not exist", "start gatewayd (it creates its segments)"))
                continue
            who = f"{path}: owner {_user(st.st_uid)}:{_group(st.st_gid)} mode {stat.S_IMODE(st.st_mode):04o}"
            found = [f for f in [_permission_finding(path, st, who, checks)] if f is not None]
            if path == data and name not in read_only and _sticky_refuses(checks, st):
                assert checks.ros is not None
                fix = (protected_regular_fix(checks.ros.name) if first_refused is None
                       else f"as for {first_refused} above")
                first_refused = first_refused or path
                found.append(_refused(path, who, checks, fix))
            out.extend(found or [Finding("ok", who)])
    out.extend(_membership(shm.group, want_gid))
    return out


def _membership(group: str | None, gid: int | None) -> list[Finding]:
    me = os.geteuid()
    if group is None or gid is None or me == 0 or os.getegid() == gid or _user(me) in grp.getgrgid(gid).gr_mem:
        return []
    return [Finding("warn", f"you ({_user(me)}) are not in group {group}", f"sudo usermod -aG {group} {_user(me)}")]


def run(config: Config, ros: str | None = None) -> int:
    """Print every finding; exit 1 if any FAIL. `ros`: the user robin_bridge runs as (default: who runs this)."""
    findings = sysctl_findings() + logind_findings() + segment_findings(config, ros)
    for f in findings:
        print(f"{f.level:>4}: {f.text}" + (f"\n      fix: {f.fix}" if f.fix else ""))
    failed = sum(1 for f in findings if f.level == "FAIL")
    print(f"doctor: {failed} problem(s), {sum(1 for f in findings if f.level == 'warn')} warning(s)")
    return 1 if failed else 0
