"""Open or create a segment's POSIX objects with the map's mode and group; say what to do when we may not.

An object that exists is opened without O_CREAT (fs.protected_regular refuses O_CREAT opens of another
user's files in /dev/shm, not plain ones); a missing one is created with O_EXCL. Mode and group are then set
on the object itself (fchmod/fchown, chmod/chown for the semaphore's file), so the umask cannot narrow them.
"""

from __future__ import annotations

import grp
import os
import pwd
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
    """The segment's semaphore (created with value 1 if missing) with our mode/group; (semaphore, created)."""
    path = sem_path(segment)
    try:
        sem, created = open_semaphore(segment, access.mode)
    except posix_ipc.PermissionsError as e:
        raise PermissionProblem(permission_message(segment, str(path))) from e
    except posix_ipc.Error as e:
        raise SegmentError(f"segment {segment}: cannot open semaphore {path}: {e}") from e
    apply_access(access, str(path), None, log)
    return sem, created


def open_shm(segment: str, name: str, size: int, access: Access, log: Warn) -> tuple[posix_ipc.SharedMemory, bool]:
    """Shm object `name` of `segment`, sized to `size` bytes, with our mode/group; (object, created)."""
    path = shm_path(name)
    try:
        shm, created = _open_or_create(name, access.mode)
    except posix_ipc.PermissionsError as e:
        raise PermissionProblem(permission_message(segment, str(path))) from e
    except posix_ipc.Error as e:
        raise SegmentError(f"segment {segment}: cannot open {path}: {e}") from e
    try:
        have = os.fstat(shm.fd).st_size
        if have != size:
            if have and not created:
                log.warning("segment_size_mismatch", path=str(path), size=have, expected=size)
            os.ftruncate(shm.fd, size)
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
