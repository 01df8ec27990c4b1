"""The peer side of a segment (gatewayctl dump/write/clean, tests): attach to what exists, never create.

Objects are opened without O_CREAT, so nothing is ever created here and fs.protected_regular never refuses
an open. Reading and writing hold the segment's semaphore with a bounded blocking wait: a command-line
program may block, the daemon may not (it uses gatewayd.shm.segment). Reading needs read permission on the
data and sidecar and read-write permission on the semaphore; writing needs write permission on all three.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import TracebackType

import posix_ipc

from gatewayd.errors import PermissionProblem, SegmentError
from gatewayd.model import Value
from gatewayd.shm import meta as sidecar
from gatewayd.shm.layout import Layout, check_abi
from gatewayd.shm.meta import Meta
from gatewayd.shm.sem import Held, open_semaphore, shm_path, take_blocking

LOCK_TIMEOUT = 1.0  # seconds a peer waits for the semaphore (gatewayd recovers a dead holder in lock_timeout)

# What `Reading.meta` is when a segment has no (valid) sidecar: a plain ROBIN segment, or no daemon yet.
NO_META = Meta(layout_hash=0, struct_size=0, direction=None, magic=0, version=0)


@dataclass(frozen=True, slots=True)
class Reading:
    """A segment's data and sidecar, read together.

    `meta.valid` is False when there is no gatewayd sidecar. `locked` is False when the semaphore stayed
    taken for the whole wait and the bytes were read without it (they may then be torn): `dump` still shows
    them, since a stuck lock is exactly when one wants to look.
    """

    data: bytes
    meta: Meta
    locked: bool = True


SEQ_MASK = 2**64 - 1


class SegmentClient:
    """An open peer handle on an existing segment; `SegmentClient.open(name)`, then read/write, then close."""

    def __init__(
        self,
        name: str,
        data: posix_ipc.SharedMemory,
        meta: posix_ipc.SharedMemory | None,
        sem: posix_ipc.Semaphore | None,
    ) -> None:
        self._name = name
        self._data = data
        self._meta = meta
        self._sem = sem
        self._closed = False

    @classmethod
    def open(cls, name: str, *, write: bool = False) -> SegmentClient:
        """Attach to segment `name`. SegmentError if it does not exist, PermissionProblem if we may not.

        A missing sidecar is allowed (a plain ROBIN segment); so is a semaphore we may not open when only
        reading (then reads are unlocked).
        """
        check_abi()
        try:
            data = _open_shm(name, write=write)
        except posix_ipc.ExistentialError:
            raise SegmentError(f"segment {name} does not exist ({shm_path(name)}): is gatewayd running?") from None
        try:
            meta: posix_ipc.SharedMemory | None = _open_shm(sidecar.name_of(name), write=write)
        except posix_ipc.ExistentialError:
            meta = None
        except BaseException:
            _close(data, None)
            raise
        try:
            sem, _ = open_semaphore(name, 0, create=False)
        except posix_ipc.ExistentialError:
            sem = None
        except posix_ipc.PermissionsError as e:
            if write:
                _close(data, meta)
                raise PermissionProblem(f"segment {name}: may not use its semaphore: {e}") from e
            sem = None
        if write and sem is None:
            _close(data, meta)
            raise SegmentError(f"segment {name} has no semaphore: is it a ROBIN segment?")
        return cls(name, data, meta, sem)

    @property
    def name(self) -> str:
        return self._name

    def read(self, size: int | None = None, timeout: float = LOCK_TIMEOUT) -> Reading:
        """Data (`size` bytes, default the object's size) and sidecar, under the semaphore if it comes free."""
        held = take_blocking(self._sem, timeout) if self._sem is not None else None
        try:
            want = os.fstat(self._data.fd).st_size if size is None else size
            data = os.pread(self._data.fd, want, 0)
            raw = os.pread(self._meta.fd, sidecar.SIZE, 0) if self._meta is not None else b""
        except OSError as e:
            raise SegmentError(f"segment {self._name}: cannot read it: {e}") from e
        finally:
            if held is not None:
                held.release()
        if len(data) != want:
            raise SegmentError(f"segment {self._name} holds {len(data)} bytes, expected {want}")
        meta = sidecar.unpack(raw) if len(raw) == sidecar.SIZE else NO_META
        return Reading(data, meta, locked=held is not None)

    def write(self, layout: Layout, values: Mapping[str, Value], timeout: float = LOCK_TIMEOUT) -> int:
        """Set the named top-level fields (others keep their bytes), advance the writer sequence; the new one.

        Refuses a segment whose size or sidecar layout hash differs from `layout` (the map and the running
        daemon disagree), and a segment without a gatewayd sidecar (no daemon would act on the command).
        ValueError for a field the layout has not, or a value its type cannot hold.
        """
        if self._meta is None or self._sem is None:
            raise SegmentError(f"segment {self._name} has no gatewayd sidecar: is gatewayd running this map?")
        unknown = [n for n in values if n not in {s.name for s in layout.slots}]
        if unknown:
            raise ValueError(f"{layout.name} has no field {unknown[0]!r}")
        patch = layout.pack(values)  # validates every value before anything is written
        slots = [layout.slot(name) for name in values]
        held = self._take(timeout)
        try:
            current = sidecar.unpack(os.pread(self._meta.fd, sidecar.SIZE, 0).ljust(sidecar.SIZE, b"\0"))
            _check_layout(self._name, layout, current, os.fstat(self._data.fd).st_size)
            data = bytearray(os.pread(self._data.fd, layout.size, 0))
            for s in slots:
                data[s.offset : s.offset + s.size] = patch[s.offset : s.offset + s.size]
            seq = (current.writer_seq + 1) & SEQ_MASK  # a uint64: wraps to 0 after 2**64 - 1, as C's does
            os.pwrite(self._data.fd, bytes(data), 0)
            os.pwrite(self._meta.fd, sidecar.pack_writer(os.getpid(), seq, time.time_ns()), sidecar.WRITER_OFFSET)
        except OSError as e:
            raise SegmentError(f"segment {self._name}: cannot write it: {e}") from e
        finally:
            held.release()
        return seq

    def _take(self, timeout: float) -> Held:
        held = take_blocking(self._sem, timeout) if self._sem is not None else None
        if held is None:
            raise SegmentError(
                f"segment {self._name}: its semaphore stayed taken for {timeout:g} s; a peer may have died "
                "holding it (a running gatewayd repairs that within lock_timeout)"
            )
        return held

    def replaced(self) -> bool:
        """True when the name now holds another data object or sidecar than the ones open (or none, or a new sidecar).

        gatewayd re-creates a segment a peer unlinked (and a restarted robin_bridge creates a fresh one): a
        long-running reader must then re-attach, or it keeps reading an object nobody writes any more.
        """
        meta_path = str(shm_path(sidecar.name_of(self._name)))
        pairs = [(self._data, str(shm_path(self._name)))]
        if self._meta is not None:
            pairs.append((self._meta, meta_path))
        elif os.path.exists(meta_path):
            return True  # opened before gatewayd made its sidecar
        try:
            for shm, path in pairs:
                if os.stat(path).st_ino != os.fstat(shm.fd).st_ino:
                    return True
        except OSError:
            return True
        return False

    def close(self) -> None:
        """Release the descriptors and the semaphore handle; unlinks nothing. Idempotent."""
        if self._closed:
            return
        self._closed = True
        _close(self._data, self._meta)
        if self._sem is not None:
            self._sem.close()

    def __enter__(self) -> SegmentClient:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def read(name: str, layout: Layout | None = None, timeout: float = LOCK_TIMEOUT) -> Reading:
    """One locked read of segment `name` (`layout.size` bytes if given); SegmentError if it does not exist."""
    with SegmentClient.open(name) as c:
        return c.read(layout.size if layout is not None else None, timeout)


def read_meta(name: str, timeout: float = LOCK_TIMEOUT) -> Meta:
    """Just the sidecar of segment `name` (NO_META if it has none)."""
    return read(name, None, timeout).meta


def write(name: str, layout: Layout, values: Mapping[str, Value], timeout: float = LOCK_TIMEOUT) -> int:
    """Write fields into segment `name` and advance its writer sequence; returns the new writer sequence."""
    with SegmentClient.open(name, write=True) as c:
        return c.write(layout, values, timeout)


def unlink(name: str) -> int:
    """Remove segment `name`'s data, sidecar and semaphore (`gatewayctl clean`); how many existed.

    Peers that have them open keep their (now nameless) objects; gatewayd notices and re-creates its own.
    """
    removed = 0
    for shm in (name, sidecar.name_of(name)):
        try:
            posix_ipc.unlink_shared_memory("/" + shm)
            removed += 1
        except posix_ipc.ExistentialError:
            pass
    try:
        posix_ipc.unlink_semaphore("/" + name)
        removed += 1
    except posix_ipc.ExistentialError:
        pass
    return removed


def _check_layout(name: str, layout: Layout, meta: Meta, size: int) -> None:
    if not meta.valid:
        raise SegmentError(f"segment {name} has no valid gatewayd sidecar: is gatewayd running this map?")
    if meta.layout_hash != layout.hash or meta.struct_size != layout.size or size != layout.size:
        raise SegmentError(
            f"segment {name}: the map's struct (hash {layout.hash:016x}, {layout.size} bytes) differs from "
            f"the running daemon's (hash {meta.layout_hash:016x}, {meta.struct_size} bytes, object {size} "
            "bytes): reload gatewayd with this map, or use the map it runs"
        )


def _open_shm(name: str, *, write: bool) -> posix_ipc.SharedMemory:
    """Open an existing shm object (posix_ipc.ExistentialError if there is none)."""
    try:
        return posix_ipc.SharedMemory("/" + name, 0, read_only=not write)
    except posix_ipc.PermissionsError as e:
        raise PermissionProblem(
            f"segment {name}: may not {'write' if write else 'read'} {shm_path(name)}: {e}; "
            "join the map's shm group (gateway.shm.group) or run as the daemon's user"
        ) from e


def _close(data: posix_ipc.SharedMemory, meta: posix_ipc.SharedMemory | None) -> None:
    for shm in (data, meta):
        if shm is not None:
            with contextlib.suppress(posix_ipc.Error):
                shm.close_fd()
