"""One ROBIN segment as the daemon owns it: shm object + named semaphore of the same name, plus the sidecar.

The data object `/dev/shm/<name>` holds exactly the struct's bytes and nothing else, so an unmodified
robin_bridge reads and writes it. The sidecar `/dev/shm/<name>.meta` (gatewayd.shm.meta) is guarded by the
same semaphore. All IO is pread/pwrite on the descriptors: a peer may truncate or unlink the objects at any
time, and a mapping could then kill the daemon with SIGBUS. `check()` notices unlinked, replaced and
truncated objects and re-creates them. The daemon never unlinks anything; `gatewayctl clean` does.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import posix_ipc
import structlog

from gatewayd.errors import SegmentError
from gatewayd.model import Direction, Quality, Result, ShmSettings
from gatewayd.shm import meta as sidecar
from gatewayd.shm import objects
from gatewayd.shm.layout import Layout, check_abi
from gatewayd.shm.sem import Held, sem_path, shm_path, take, take_back_overposts, try_take

_T = TypeVar("_T")


@dataclass(frozen=True, slots=True)
class Snapshot:
    """A to_device segment's content as read under the lock, with the ROS writer's part of the sidecar."""

    data: bytes
    writer_seq: int
    writer_wall_ns: int = 0
    writer_pid: int = 0


@dataclass(slots=True)
class SegmentStats:
    """Counters shown by `gatewayctl status`."""

    lock_recoveries: int = 0
    overposts_fixed: int = 0
    recreations: int = 0
    lock_waits: int = 0
    modes_restored: int = 0
    publishes: int = 0  # to_ros samples written


@dataclass(slots=True)
class _Handles:
    """The open objects of a segment, with the inode each had when opened."""

    sem: posix_ipc.Semaphore
    sem_ino: int | None
    data: posix_ipc.SharedMemory
    meta: posix_ipc.SharedMemory
    data_fd: int = -1
    meta_fd: int = -1

    def __post_init__(self) -> None:
        self.data_fd, self.meta_fd = self.data.fd, self.meta.fd


class Segment:
    """The daemon's handle on one segment. Never unlinks; re-creates what a peer unlinked or truncated."""

    def __init__(self, layout: Layout, direction: Direction, settings: ShmSettings,
                 stats: SegmentStats | None = None) -> None:
        self._layout = layout
        self._direction = direction
        self._settings = settings
        self._stats = stats if stats is not None else SegmentStats()  # the caller's, to outlive a reopen
        self._log = structlog.get_logger().bind(segment=layout.name)
        self._h: _Handles | None = None
        self._access_cache: objects.Access | None = None
        self._pid = os.getpid()
        # Bytes 0..23 of the sidecar, by quality code: only the quality changes among them.
        self._heads = {q: sidecar.pack_head(direction, q, layout.hash, layout.size, self._pid) for q in Quality}
        # What the daemon last wrote (to_ros) or read (to_device): restored into a re-created data object.
        self._data = bytes(layout.size)
        self.created = False  # whether open() created the data object (then seed() may fill it)
        self._sem_file = str(sem_path(layout.name))
        # The daemon's part of the sidecar (see gatewayd.shm.meta).
        self._seq = 0
        self._quality = Quality.NOT_YET
        self._update_mono = 0
        self._update_wall = 0
        self._applied_seq = 0
        self._result = Result.NONE
        self._flags = 0
        # The ROS writer's part as last seen: restored into a re-created sidecar.
        self._writer = (0, 0, 0)
        # Content still to be written at the next locked access (after open or a re-creation).
        self._restore_data = False
        self._restore_writer = False
        self._restore_daemon = False
        # Called (on the loop, after the semaphore is posted) whenever a to_ros sample or the quality changes:
        # how a publisher beyond shm (zenoh) learns of updates. It must only note the segment and return.
        self.observer: Callable[[Segment], None] | None = None

    @property
    def name(self) -> str:
        return self._layout.name

    @property
    def layout(self) -> Layout:
        return self._layout

    @property
    def direction(self) -> Direction:
        return self._direction

    @property
    def stats(self) -> SegmentStats:
        return self._stats

    @property
    def seq(self) -> int:
        """The daemon's sequence number as last written to the sidecar."""
        return self._seq

    @property
    def data(self) -> bytes:
        """The struct's bytes as the daemon last wrote (to_ros) or read (to_device) them."""
        return self._data

    @property
    def quality(self) -> Quality:
        """The quality as last written to the sidecar."""
        return self._quality

    @property
    def stamp_ns(self) -> int:
        """The wall-clock time (ns) of the current sample: its source time where the device gave one."""
        return self._update_wall

    # -----------------------------------------------------------------------------------------------------------
    # opening

    def open(self) -> None:
        """Create or attach data, sidecar and semaphore; apply mode/group.

        Raises SegmentError, or PermissionProblem when an existing object's owner or mode locks us out.
        """
        if self._h is not None:
            return
        check_abi()
        sem, _ = self._open_sem()
        try:
            data, self.created = self._open_shm(self.name, self._layout.size)
            try:
                meta, meta_created = self._open_shm(sidecar.name_of(self.name), sidecar.SIZE)
            except BaseException:
                data.close_fd()
                raise
        except BaseException:
            sem.close()
            raise
        self._h = _Handles(sem, objects.inode(sem_path(self.name)), data, meta)
        self._restore_writer = not self._adopt_meta(meta_created)
        self._restore_daemon = True  # our pid, NOT_YET and a fresh heartbeat, at the first chance
        self._flush_now()

    def _open_sem(self) -> tuple[posix_ipc.Semaphore, bool]:
        return objects.open_sem(self.name, self._access(), self._log)

    def _open_shm(self, name: str, size: int) -> tuple[posix_ipc.SharedMemory, bool]:
        return objects.open_shm(self.name, name, size, self._access(), self._log)

    def _access(self) -> objects.Access:
        if self._access_cache is None:
            self._access_cache = objects.Access.of(self._settings)
        return self._access_cache

    def _adopt_meta(self, created: bool) -> bool:
        """Continue the sequence and keep the writer's part of a sidecar a previous daemon left; True if so."""
        if created:
            return False
        try:
            raw = os.pread(self._handles().meta_fd, sidecar.SIZE, 0).ljust(sidecar.SIZE, b"\0")
        except OSError:
            return False
        old = sidecar.unpack(raw)
        if not old.valid or old.layout_hash != self._layout.hash or old.direction is not self._direction:
            return False
        self._seq, self._update_mono, self._update_wall = old.seq, old.update_mono_ns, old.update_wall_ns
        self._applied_seq, self._result = old.applied_seq, old.result
        self._writer = (old.writer_pid, old.writer_seq, old.writer_wall_ns)
        return True

    # -----------------------------------------------------------------------------------------------------------
    # the daemon's operations

    def try_publish(self, data: bytes, quality: Quality, stamp_ns: int | None = None) -> bool:
        """publish() if the semaphore is free right now; False (nothing written) if it is taken.

        The hot path of the daemon (docs/performance.md), hence written out rather than through `_run`.
        """
        h = self._h
        if h is None or self._direction is not Direction.TO_ROS or len(data) != self._layout.size:
            self._check_publish(data)
            h = self._handles()
        sem = h.sem
        try:
            sem.acquire(0)
        except posix_ipc.BusyError:
            return False
        overposts = take_back_overposts(sem) if sem.value > 0 else 0
        try:
            if self._restore_data or self._restore_writer or self._restore_daemon:
                self._restore_locked()
            os.pwrite(h.data_fd, data, 0)
            self._data = data
            self._quality = quality
            self._seq += 1
            self._stats.publishes += 1
            self._update_mono = now = time.monotonic_ns()
            self._update_wall = time.time_ns() if stamp_ns is None else stamp_ns
            self._write_daemon(now, h.meta_fd)
        except OSError as e:
            raise SegmentError(f"segment {self.name}: {e}") from e
        finally:
            sem.release()
        if overposts:
            self._note(Held(sem, overposts))
        if self.observer is not None:
            self.observer(self)
        return True

    async def publish(self, data: bytes, quality: Quality, stamp_ns: int | None = None) -> None:
        """to_ros: write the struct and advance the sequence, under the semaphore (never blocks the loop).

        `stamp_ns` is the sample's wall-clock time (CLOCK_REALTIME ns); now when None.
        """
        if not self.try_publish(data, quality, stamp_ns):
            await self._locked(lambda: self._publish_locked(data, quality, stamp_ns))
            if self.observer is not None:
                self.observer(self)

    async def set_quality(self, quality: Quality) -> None:
        """Change quality (and heartbeat) without touching the data or the sequence."""

        def write() -> None:
            self._quality = quality
            self._write_daemon()

        await self._locked(write)
        if self.observer is not None and self._direction is Direction.TO_ROS:
            self.observer(self)

    async def read(self) -> Snapshot:
        """to_device: the struct's bytes and the writer sequence, under the semaphore."""
        snapshot = await self._locked(self._read_locked)
        if snapshot is None:  # the object shrank under us: repair it, and report what we last saw
            self.check()
            pid, seq, wall = self._writer
            return Snapshot(self._data, seq, wall, pid)
        return snapshot

    @property
    def writer_seq(self) -> int:
        """to_device: the writer sequence as last read (at open: the adopted sidecar's, or 0 for a new one)."""
        return self._writer[1]

    async def seed(self, data: bytes) -> bool:
        """to_device: fill a data object this open() created with `data` (the map's safe values), so the
        segment starts out saying what the device was told; True if it did. An existing object is left alone:
        its content belongs to the ROS writer; so is a new one a writer already wrote to (its writer sequence
        moved since open), whose command must not be overwritten."""
        if not self.created:
            return False

        if len(data) != self._layout.size:
            raise ValueError(f"segment {self.name}: {len(data)} bytes, the struct has {self._layout.size}")
        opened_seq = self.writer_seq

        def write() -> bool:
            h = self._handles()
            writer = os.pread(h.meta_fd, sidecar.WRITER.size, sidecar.WRITER_OFFSET)
            if len(writer) == sidecar.WRITER.size and sidecar.WRITER.unpack(writer)[1] != opened_seq:
                return False  # a writer was first
            os.pwrite(h.data_fd, data, 0)
            self._data = data
            return True

        seeded = await self._locked(write)
        self.created = False
        return seeded

    async def report(self, applied_seq: int, result: Result, quality: Quality) -> None:
        """to_device: record what became of the command with writer sequence `applied_seq`."""

        def write() -> None:
            self._applied_seq, self._result, self._quality = applied_seq, result, quality
            self._advance(None)
            self._write_daemon()

        await self._locked(write)

    @property
    def holding_safe(self) -> bool:
        """to_device: what the sidecar says now of the device holding the safe values."""
        return bool(self._flags & sidecar.FLAG_HOLDING_SAFE)

    async def hold(self, holding_safe: bool) -> None:
        """to_device: say in the sidecar whether the device holds the safe values instead of the segment's
        command (a fired deadman); written only when it changes."""
        flags = sidecar.FLAG_HOLDING_SAFE if holding_safe else 0
        if flags == self._flags:
            return

        def write() -> None:
            self._flags = flags
            self._write_daemon()

        await self._locked(write)

    async def heartbeat(self) -> None:
        """Refresh the daemon heartbeat in the sidecar."""
        await self._locked(self._write_daemon)

    def _check_publish(self, data: bytes) -> None:
        if self._direction is not Direction.TO_ROS:
            raise SegmentError(f"segment {self.name} is to_device: its data belongs to the ROS side")
        if len(data) != self._layout.size:
            raise ValueError(f"segment {self.name}: {len(data)} bytes, the struct has {self._layout.size}")

    def _publish_locked(self, data: bytes, quality: Quality, stamp_ns: int | None) -> None:
        os.pwrite(self._handles().data_fd, data, 0)
        self._data = data
        self._quality = quality
        self._advance(stamp_ns)
        self._stats.publishes += 1
        self._write_daemon()

    def _read_locked(self) -> Snapshot | None:
        h = self._handles()
        data = os.pread(h.data_fd, self._layout.size, 0)
        writer = os.pread(h.meta_fd, sidecar.WRITER.size, sidecar.WRITER_OFFSET)
        if len(data) != self._layout.size or len(writer) != sidecar.WRITER.size:
            return None
        pid, seq, wall = sidecar.WRITER.unpack(writer)
        self._data = data
        self._writer = (pid, seq, wall)
        return Snapshot(data, seq, wall, pid)

    def _advance(self, stamp_ns: int | None) -> None:
        self._seq += 1
        self._update_mono = time.monotonic_ns()
        self._update_wall = time.time_ns() if stamp_ns is None else stamp_ns

    def _write_daemon(self, beat: int | None = None, fd: int | None = None) -> None:
        """Write the daemon's part of the sidecar (bytes 0..67), with a fresh heartbeat (now unless `beat`)."""
        self._restore_daemon = False
        tail = sidecar.DAEMON_TAIL.pack(
            self._seq,
            self._update_mono,
            self._update_wall,
            time.monotonic_ns() if beat is None else beat,
            self._applied_seq,
            self._result,
            self._flags,
        )
        os.pwrite(self._handles().meta_fd if fd is None else fd, self._heads[self._quality] + tail, 0)

    # -----------------------------------------------------------------------------------------------------------
    # locking

    async def _locked(self, work: Callable[[], _T]) -> _T:
        """Run `work` holding the semaphore, taken without blocking the loop (gatewayd.shm.sem.take)."""
        held = try_take(self._handles().sem)
        if held is None:
            held = await take(lambda: self._handles().sem, self._settings.lock_timeout)
        return self._run(held, work)

    def _run(self, held: Held, work: Callable[[], _T]) -> _T:
        """The critical section: pending restores first, then `work`; always posts; counts repairs."""
        try:
            self._restore_locked()
            return work()
        except OSError as e:
            raise SegmentError(f"segment {self.name}: {e}") from e
        finally:
            held.release()
            self._note(held)

    def _note(self, held: Held) -> None:
        if held.waited:
            self._stats.lock_waits += 1
        if held.recovered:
            self._stats.lock_recoveries += 1
            self._log.warning(
                "segment_lock_recovered",
                held_longer_than_ms=round(self._settings.lock_timeout * 1000, 1),
                action="posted the semaphore once for a dead holder",
            )
        if held.overposts:
            self._stats.overposts_fixed += 1
            self._log.warning("segment_overpost_fixed", extra_posts=held.overposts, action="took it back to 1")

    # -----------------------------------------------------------------------------------------------------------
    # re-creation

    def check(self) -> bool:
        """Re-create the segment if a peer unlinked or truncated it (inode/size); True if it did.

        Raises PermissionProblem if a peer re-created an object that this process cannot open; the old
        handles stay in place, and the next call tries again.
        """
        try:
            return self._check()
        except OSError as e:
            raise SegmentError(f"segment {self.name}: cannot check or repair it: {e}") from e

    def _check(self) -> bool:
        h = self._h
        if h is None:
            return False
        # Fast path, every poll: our objects still have a name (nlink) and their size; the semaphore's name
        # still points at ours. One stat and two fstats, no path building.
        sem_st = objects.stat_of(self._sem_file)
        sem_ino = sem_st.st_ino if sem_st is not None else None
        d, m = os.fstat(h.data_fd), os.fstat(h.meta_fd)
        mode = self._access().mode
        if (sem_ino == h.sem_ino and d.st_nlink and m.st_nlink and d.st_size == self._layout.size
                and m.st_size == sidecar.SIZE and d.st_mode & 0o7777 == mode and m.st_mode & 0o7777 == mode
                and sem_st is not None and sem_st.st_mode & 0o7777 == mode and sem_st.st_size > 0):
            return False
        if sem_st is not None and sem_ino == h.sem_ino and sem_st.st_size == 0:
            # Our mapped semaphore's file was truncated (by its owner): the next sem_* call would be SIGBUS.
            # Drop the handle without touching it; the segment is reopened (and the file vetted) later.
            raise SegmentError(f"segment {self.name}: its semaphore file was truncated to 0 bytes; dropped")
        self._restore_modes(h, (d, m, sem_st if sem_ino == h.sem_ino else None), mode)
        repairs: list[str] = []
        if sem_ino is None or sem_ino != h.sem_ino:
            sem, created = self._open_sem()
            h.sem.close()
            h.sem, h.sem_ino = sem, objects.inode(sem_path(self.name))
            repairs.append("semaphore " + ("re-created" if created else "replaced by a peer"))
        data = self._check_shm(h.data, self.name, self._layout.size, repairs)
        if data is not None:
            h.data, h.data_fd = data, data.fd
        meta = self._check_shm(h.meta, sidecar.name_of(self.name), sidecar.SIZE, repairs)
        if meta is not None:
            h.meta, h.meta_fd = meta, meta.fd
        if not repairs:
            return False
        self._stats.recreations += 1
        self._log.warning("segment_recreated", repairs=repairs)
        self._flush_now()
        return True

    def _restore_modes(self, h: _Handles, stats: tuple[os.stat_result | None, ...], mode: int) -> None:
        """Set the map's mode back on objects of ours that someone chmod'ed (e.g. 000, locking the ROS side out);
        objects another user owns keep their mode (we may not change it; open() logged that)."""
        data_st, meta_st, sem_st = stats
        me = os.geteuid()
        targets: tuple[tuple[os.stat_result | None, int | str, str], ...] = (
            (data_st, h.data_fd, self.name), (meta_st, h.meta_fd, sidecar.name_of(self.name)),
            (sem_st, self._sem_file, "semaphore"))
        for st, target, label in targets:
            if st is None or st.st_mode & 0o7777 == mode or st.st_uid != me:
                continue
            os.chmod(target, mode)
            self._stats.modes_restored += 1
            self._log.warning("segment_mode_restored", object=label, found=f"{st.st_mode & 0o7777:04o}",
                              mode=f"{mode:04o}")

    def _check_shm(
        self, shm: posix_ipc.SharedMemory, name: str, size: int, repairs: list[str]
    ) -> posix_ipc.SharedMemory | None:
        """The re-opened object if `name` no longer names `shm`; fixes its size in place otherwise."""
        st = os.fstat(shm.fd)
        ino = objects.inode(shm_path(name))
        is_data = name == self.name
        if ino == st.st_ino:
            if st.st_size == size:
                return None
            os.ftruncate(shm.fd, size)
            repairs.append(f"{name} truncated to {st.st_size} bytes, sized back to {size}")
            self._mark_restore(is_data, created=True)
            return None
        new, created = self._open_shm(name, size)
        shm.close_fd()
        repairs.append(f"{name} " + ("re-created" if created else "replaced by a peer"))
        self._mark_restore(is_data, created)
        return new

    def _mark_restore(self, is_data: bool, created: bool) -> None:
        """What to rewrite into a repaired object: the sidecar always; data if it is ours or we made it.

        A to_device object a peer re-created holds that peer's content: it is left alone.
        """
        if not is_data:
            self._restore_writer = self._restore_daemon = True
        elif self._direction is Direction.TO_ROS or created:
            self._restore_data = True

    def _flush_now(self) -> None:
        """Write pending restores now if the semaphore is free; else the next locked operation will."""
        held = try_take(self._handles().sem)
        if held is not None:
            self._run(held, lambda: None)

    def _restore_locked(self) -> None:
        h = self._handles()
        if self._restore_data:
            os.pwrite(h.data_fd, self._data, 0)
            self._restore_data = False
        if self._restore_writer:
            tail = sidecar.pack_writer(*self._writer).ljust(sidecar.SIZE - sidecar.WRITER_OFFSET, b"\0")
            os.pwrite(h.meta_fd, tail, sidecar.WRITER_OFFSET)
            self._restore_writer = False
        if self._restore_daemon:
            self._write_daemon()

    # -----------------------------------------------------------------------------------------------------------

    def close(self) -> None:
        """Release fds and the semaphore handle. Does not unlink."""
        h, self._h = self._h, None
        if h is None:
            return
        h.data.close_fd()
        h.meta.close_fd()
        h.sem.close()

    def _handles(self) -> _Handles:
        if self._h is None:
            raise SegmentError(f"segment {self.name} is not open")
        return self._h
