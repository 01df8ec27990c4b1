"""A long-running ROS-side peer of one segment: attach when it appears, read new samples, write commands.

This is the reader/writer library the generated ROS 2 node (and any other program beside gatewayd) uses. It
needs posix_ipc and the standard library only: importing it pulls in `gatewayd.model`, `gatewayd.errors` and
`gatewayd.shm.{client,layout,meta,packing,sem}`, none of which imports the daemon's dependencies (pymodbus,
structlog, python-can, canopen, PyYAML), so `pip install --no-deps gatewayd posix_ipc` is enough.

    peer = Peer("conveyor_state", layout_of(segment))
    sample = peer.poll()          # a Sample when gatewayd published since the last poll, else None
    peer.write({"speed_setpoint": 1.2})   # to_device: data + writer_seq/writer_wall_ns/writer_pid, one hold

The peer never creates or unlinks anything (it opens without O_CREAT), re-attaches when gatewayd re-created
the objects (docs/segments.md section 7), and refuses data whose sidecar names another layout than its own.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

from gatewayd.errors import LayoutMismatch, PermissionProblem, SegmentError
from gatewayd.model import Quality, Result, Value
from gatewayd.shm.client import LOCK_TIMEOUT, SegmentClient
from gatewayd.shm.layout import Layout
from gatewayd.shm.meta import Meta

__all__ = ["LayoutMismatch", "Peer", "Sample"]

# Seconds between looks for objects gatewayd re-created (a peer unlinked them): it does so within a poll period,
# and a new object's first sample is this much late at worst.
REATTACH_CHECK = 0.2


@dataclass(frozen=True, slots=True)
class Sample:
    """One consistent read of a segment: its fields and its sidecar, taken under the semaphore."""

    values: dict[str, Value]
    meta: Meta

    @property
    def seq(self) -> int:
        """to_ros: +1 per publish; to_device: +1 per command result gatewayd recorded."""
        return self.meta.seq

    @property
    def quality(self) -> Quality:
        """How far the values can be trusted (GOOD, STALE, COMM_LOST...), as gatewayd last said."""
        return self.meta.quality

    @property
    def stamp_ns(self) -> int:
        """CLOCK_REALTIME (ns) of the sample (to_ros) or of the last result (to_device): the ROS header stamp."""
        return self.meta.update_wall_ns

    @property
    def result(self) -> Result:
        """to_device: what became of the command with writer sequence `meta.applied_seq`."""
        return self.meta.result


class Peer:
    """One segment as a ROS-side process sees it; not thread-safe (one owner, like a ROS timer callback)."""

    def __init__(
        self,
        name: str,
        layout: Layout,
        *,
        write: bool = False,
        timeout: float = LOCK_TIMEOUT,
        reattach_check: float = REATTACH_CHECK,
    ) -> None:
        self.name = name
        self._reattach_check = reattach_check
        self.layout = layout
        self._write = write
        self._timeout = timeout
        self._client: SegmentClient | None = None
        self._seen: tuple[int, int] | None = None  # (daemon pid, seq) of the last sample poll() returned
        self.last_meta: Meta | None = None  # the sidecar as the latest read saw it, new sample or not
        self._checked = time.monotonic() - reattach_check

    @property
    def attached(self) -> bool:
        """Whether the segment's objects are open (attach() succeeded and nothing failed since)."""
        return self._client is not None

    def attach(self) -> bool:
        """Open the segment if it exists (False if not yet: gatewayd not started); re-open a replaced one.

        PermissionProblem (this user may not use it) is raised: that needs a person, not a retry.
        """
        if self._client is not None and self._due() and self._client.replaced():
            self.close()
            self._seen = None  # other objects: their seq is not comparable with the old one's
        if self._client is None:
            try:
                self._client = SegmentClient.open(self.name, write=self._write)
            except PermissionProblem:
                raise
            except SegmentError:
                return False
        return True

    def _due(self) -> bool:
        """Whether to look for re-created objects now: two stats cost more than a read, so every `reattach_check` s."""
        now = time.monotonic()
        if now - self._checked < self._reattach_check:
            return False
        self._checked = now
        return True

    def read(self) -> Sample:
        """The current content. SegmentError if the segment is missing or has no gatewayd sidecar,
        LayoutMismatch if gatewayd runs another struct under this name."""
        data, meta = self._fetch()
        return Sample(self.layout.unpack(data), meta)

    def poll(self) -> Sample | None:
        """The current content if gatewayd published it since the last poll (a new seq), else None.

        A new `seq` is a new sample even when the values are equal; a restarted gatewayd (new pid) counts as
        new too. The struct is decoded only for a new sample. Errors as for `read`.
        """
        data, meta = self._fetch()
        key = (meta.daemon_pid, meta.seq)
        if key == self._seen or meta.seq == 0:
            return None
        self._seen = key
        return Sample(self.layout.unpack(data), meta)

    def _fetch(self) -> tuple[bytes, Meta]:
        if not self.attach():
            raise SegmentError(f"segment {self.name} does not exist: is gatewayd running?")
        assert self._client is not None
        try:
            reading = self._client.read(None, self._timeout)  # the object's size: checked against ours below
        except SegmentError:
            self.close()  # truncated or vanished under us: re-attach next time
            raise
        meta = reading.meta
        if not meta.valid:
            raise SegmentError(f"segment {self.name} has no gatewayd sidecar (yet): is gatewayd running this map?")
        if meta.layout_hash != self.layout.hash or meta.struct_size != self.layout.size or (
            len(reading.data) != self.layout.size
        ):
            raise LayoutMismatch(
                f"segment {self.name}: gatewayd runs a struct with hash {meta.layout_hash:016x} and "
                f"{meta.struct_size} bytes (object: {len(reading.data)}), this peer was built for "
                f"{self.layout.hash:016x} and {self.layout.size} bytes: regenerate it from the map gatewayd runs"
            )
        self.last_meta = meta
        return reading.data, meta

    def write(self, values: Mapping[str, Value]) -> int:
        """Store `values` (top-level fields; others keep their bytes) and advance the writer sequence.

        Returns the new writer sequence, which gatewayd answers in `applied_seq`/`result`. The deadman of the
        segment stays satisfied while commands keep coming faster than its period.
        """
        if not self._write:
            raise SegmentError(f"segment {self.name} was opened for reading")
        if not self.attach():
            raise SegmentError(f"segment {self.name} does not exist: is gatewayd running?")
        assert self._client is not None
        try:
            return self._client.write(self.layout, values, self._timeout)
        except SegmentError:
            self.close()
            raise

    def close(self) -> None:
        """Release the descriptors; unlinks nothing. The next call attaches again."""
        if self._client is not None:
            self._client.close()
            self._client = None

