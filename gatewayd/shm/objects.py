"""Open or create a segment's POSIX objects with the map's mode and group; say what to do when we may not.

An object that exists is opened without O_CREAT (fs.protected_regular refuses O_CREAT opens of another
user's files in /dev/shm, not plain ones); a missing one is created with O_EXCL. Mode and group are then set
on the object itself (fchmod/fchown, chmod/chown for the semaphore's file), so the umask cannot narrow them.
"""

from __future__ import annotations

import grp
import os
import pwd
import stat
from dataclasses import dataclass
from typing import Any, Protocol

import posix_ipc

from gatewayd.errors import PermissionProblem, SegmentError
from gatewayd.model import ShmSettings
from gatewayd.shm.sem import open_semaphore, sem_path, shm_path


class Warn(Protocol):
    """The one logging call this module makes (a structlog bound logger has it)."""

    def warning(self, event: str, **kw: Any) -> Any: ...


@dataclass(frozen=True, slots=True)
class Access:
    """The mode and group (None: leave it) every object of a segment gets."""

    mode: int
    gid: int | None

    @classmethod
    def of(cls, settings: ShmSettings) -> Access:
        """From the map's `gateway.shm`; SegmentError for a group the system does not know."""
        return cls(settings.mode & 0o7777, _group_id(settings.group))


def open_sem(segment: str, access: Access, log: Warn) -> tuple[posix_ipc.Semaphore, bool]:
    """The segment's semaphore (created with value 1 if missing) with our mode/group; (semaphore, created).

    glibc maps a semaphore's file and trusts it: an empty file kills the process with SIGBUS at the first
    sem_* call, and so would one its owner truncates later. Since any local user can create names in
    /dev/shm, an existing semaphore file is used only if it is a regular, non-empty file whose owner is one of
    us (`_trusted`)."""
    path = sem_path(segment)
    vet_semaphore(segment, str(path), access)
    try:
        sem, created = open_semaphore(segment, access.mode)
    except posix_ipc.PermissionsError as e:
        raise PermissionProblem(permission_message(segment, str(path))) from e
    except (posix_ipc.Error, OSError, ValueError) as e:
        raise SegmentError(f"segment {segment}: cannot open semaphore {path}: {_what(str(path), e)}") from e
    if not created:
        try:
            vet_semaphore(segment, str(path), access)  # replaced between the look and the open
            _check_mapped(segment, str(path))
        except SegmentError:
            sem.close()
            raise
    apply_access(access, str(path), None, log)
    return sem, created


def vet_semaphore(segment: str, path: str, access: Access) -> None:
    """SegmentError unless what is at `path` (if anything) is safe for glibc to map as a semaphore."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise SegmentError(f"segment {segment}: cannot look at {path}: {e}") from e
    if not stat.S_ISREG(st.st_mode):
        raise SegmentError(f"segment {segment}: {path} is {_kind(st.st_mode)}, not a semaphore: someone created it "
                           f"there (owner {owner(st.st_uid)}); remove it, then gatewayd opens the segment by itself")
    if st.st_size == 0:
        raise SegmentError(f"segment {segment}: {path} is an empty file (owner {owner(st.st_uid)}), not a "
                           "semaphore; remove it (gatewayctl clean)")
    if not os.access(path, os.R_OK | os.W_OK):
        raise PermissionProblem(permission_message(segment, path))
    if not _trusted(st, access):
        raise SegmentError(f"segment {segment}: {path} belongs to {owner(st.st_uid)}, who is neither this user nor "
                           "root nor a member of the segments' group; refused, since its owner could truncate it "
                           "and crash gatewayd. Remove it (gatewayctl clean), or set gateway.shm.group to a group "
                           "both sides share")


def _check_mapped(segment: str, path: str) -> None:
    """SegmentError unless every mapping of `path` in this process is of the file now at `path` (vetted just
    before): a file swapped in between the vetting and glibc's open would otherwise stay mapped unvetted."""
    try:
        now = os.stat(path).st_ino
        with open("/proc/self/maps") as maps:
            mapped = {int(line.split()[4]) for line in maps if line.rstrip("\n").endswith(" " + path)}
    except (OSError, ValueError, IndexError):
        return  # no /proc (not Linux as deployed): the path checks are all there is
    foreign = mapped - {now}
    if foreign and now not in mapped:
        raise SegmentError(f"segment {segment}: {path} was replaced while it was being opened; refused")


def _trusted(st: os.stat_result, access: Access) -> bool:
    """Whether the owner of a semaphore file is one of us: this user, root, or a member of the segments' group
    (gateway.shm.group, else our own group); a file carrying that group counts too, since only members (or
    root) can give a file a group."""
    if st.st_uid in (os.geteuid(), 0):
        return True
    gid = access.gid if access.gid is not None else os.getegid()
    if st.st_gid == gid:
        return True
    try:
        user = pwd.getpwuid(st.st_uid)
        return user.pw_gid == gid or user.pw_name in grp.getgrgid(gid).gr_mem
    except KeyError:
        return False


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def _what(path: str, error: BaseException) -> str:
    """The error, with what is at `path` when that explains it (a directory, a FIFO, ...)."""
    try:
        st = os.lstat(path)
    except OSError:
        return str(error)
    if stat.S_ISREG(st.st_mode):
        return str(error)
    return f"{error}: it is {_kind(st.st_mode)} (owner {owner(st.st_uid)}), not a shared memory object; remove it"


def open_shm(segment: str, name: str, size: int, access: Access, log: Warn) -> tuple[posix_ipc.SharedMemory, bool]:
    """Shm object `name` of `segment`, sized to `size` bytes, with our mode/group; (object, created)."""
    path = shm_path(name)
    try:
        shm, created = _open_or_create(name, access.mode)
    except posix_ipc.PermissionsError as e:
        raise PermissionProblem(permission_message(segment, str(path))) from e
    except (posix_ipc.Error, OSError, ValueError) as e:  # posix_ipc says ValueError for EINVAL (a directory)
        raise SegmentError(f"segment {segment}: cannot open {path}: {_what(str(path), e)}") from e
    try:
        st = os.fstat(shm.fd)
        if not stat.S_ISREG(st.st_mode):
            raise SegmentError(f"segment {segment}: {path} is {_kind(st.st_mode)} (owner {owner(st.st_uid)}), not a "
                               "shared memory object; remove it")
        have = st.st_size
        if have != size:
            if have and not created:
                log.warning("segment_size_mismatch", path=str(path), size=have, expected=size)
            os.ftruncate(shm.fd, size)
    except SegmentError:
        shm.close_fd()
        raise
    except OSError as e:
        shm.close_fd()
        raise SegmentError(f"segment {segment}: cannot size {path} to {size} bytes: {e}") from e
    apply_access(access, str(path), shm.fd, log)
    return shm, created


def apply_access(access: Access, path: str, fd: int | None, log: Warn) -> None:
    """fchmod/fchown the object (chmod/chown `path` when there is no fd); log, and carry on, if we may not."""
    target: int | str = path if fd is None else fd
    try:
        st = os.stat(target)
    except OSError:
        return  # unlinked right after we opened it: Segment.check() will notice
    try:
        if st.st_mode & 0o7777 != access.mode:
            os.chmod(target, access.mode)
        if access.gid is not None and st.st_gid != access.gid:
            os.chown(target, -1, access.gid)
    except OSError as e:
        # We could open it read-write, so we can use it, but we do not own it: keep what is there.
        log.warning(
            "segment_permissions_kept",
            path=path,
            owner=owner(st.st_uid),
            mode=f"{st.st_mode & 0o7777:04o}",
            wanted=f"{access.mode:04o}",
            error=str(e),
        )


def stat_of(path: str) -> os.stat_result | None:
    """What is at `path` now, None if nothing is."""
    try:
        return os.stat(path)
    except FileNotFoundError:
        return None


def inode(path: object) -> int | None:
    """The inode now at `path`, None if nothing is there."""
    try:
        return os.stat(str(path)).st_ino
    except FileNotFoundError:
        return None


def owner(uid: int) -> str:
    """A user's name, or the number when it has none."""
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


def permission_message(segment: str, path: str) -> str:
    """What PermissionProblem says: who owns the object, and what to do about it."""
    try:
        st = os.stat(path)
        found = f"it exists, owned by {owner(st.st_uid)} with mode {st.st_mode & 0o7777:04o}"
    except OSError:
        found = "it exists"
    return (
        f"segment {segment}: cannot open {path}: {found}, and user {owner(os.geteuid())} may not use it. "
        "A ROS node (robin_bridge creates segments with mode 0700) probably started before gatewayd. "
        "Start gatewayd before the ROS nodes (its systemd unit orders itself so), or run gatewayd and the "
        "ROS nodes as one user; then remove the stale objects with `gatewayctl clean`. Note that with "
        "fs.protected_regular >= 1 (Debian 12 sets 2) an unmodified robin_bridge, which opens with O_CREAT, "
        "cannot open segments owned by another non-root user either: with robin_bridge, run gatewayd as the "
        "ROS user (docs/install.md)."
    )


def _open_or_create(name: str, mode: int) -> tuple[posix_ipc.SharedMemory, bool]:
    """Create `name` exclusively, else open the existing one without O_CREAT."""
    for _ in range(8):  # a peer may unlink between our two attempts; try again
        try:
            return posix_ipc.SharedMemory("/" + name, posix_ipc.O_CREX, mode, 0), True
        except posix_ipc.ExistentialError:
            pass
        try:
            return posix_ipc.SharedMemory("/" + name, 0), False
        except posix_ipc.ExistentialError:
            pass
    raise SegmentError(f"{shm_path(name)} keeps appearing and vanishing")


def _group_id(group: str | None) -> int | None:
    if group is None:
        return None
    if group.isdigit():
        return int(group)
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise SegmentError(
            f"group {group!r} (gateway.shm.group) does not exist: create it (groupadd {group}) or change the map"
        ) from None
