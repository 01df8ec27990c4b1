"""One ROBIN segment as the daemon owns it: shm object + named semaphore of the same name, plus the sidecar.

(Stub of the agreed interface; the shm work fills it in.)
"""

from __future__ import annotations

from dataclasses import dataclass

from gatewayd.model import Direction, Quality, Result, ShmSettings
from gatewayd.shm.layout import Layout


@dataclass(frozen=True, slots=True)
class Snapshot:
    """A to_device segment's content as read under the lock."""

    data: bytes
    writer_seq: int


@dataclass(slots=True)
class SegmentStats:
    """Counters shown by `gatewayctl status`."""

    lock_recoveries: int = 0
    overposts_fixed: int = 0
    recreations: int = 0
    lock_waits: int = 0


class Segment:
    """The daemon's handle on one segment. Never unlinks; re-creates what a peer unlinked or truncated."""

    def __init__(self, layout: Layout, direction: Direction, settings: ShmSettings) -> None:
        raise NotImplementedError

    @property
    def name(self) -> str:
        raise NotImplementedError

    @property
    def stats(self) -> SegmentStats:
        raise NotImplementedError

    def open(self) -> None:
        """Create or attach data, sidecar and semaphore; apply mode/group. Raises SegmentError/PermissionProblem."""
        raise NotImplementedError

    async def publish(self, data: bytes, quality: Quality, stamp_ns: int | None = None) -> None:
        """to_ros: write the struct and advance the sequence, under the semaphore (never blocks the loop)."""
        raise NotImplementedError

    async def set_quality(self, quality: Quality) -> None:
        """Change quality (and heartbeat) without touching the data or the sequence."""
        raise NotImplementedError

    async def read(self) -> Snapshot:
        """to_device: the struct's bytes and the writer sequence, under the semaphore."""
        raise NotImplementedError

    async def report(self, applied_seq: int, result: Result, quality: Quality) -> None:
        """to_device: record what became of the command with writer sequence `applied_seq`."""
        raise NotImplementedError

    async def heartbeat(self) -> None:
        """Refresh the daemon heartbeat in the sidecar."""
        raise NotImplementedError

    def check(self) -> bool:
        """Re-create the segment if a peer unlinked or truncated it (inode/size); True if it did."""
        raise NotImplementedError

    def close(self) -> None:
        """Release fds and the semaphore handle. Does not unlink."""
        raise NotImplementedError
