"""The soak's reader: every to_ros segment of the map, read like a ROS node reads it, and what it saw.

What counts (docs/reliability.md says the same):
- a *sample* is a read that found a new `seq`; `published` is how far the daemon's `seq` advanced meanwhile. A
  reader slower than the daemon sees fewer samples than were published: that is no gap, so it is not counted;
- a *fault* is a `seq` that went backwards under the same daemon pid, or a `daemon_pid` that changed;
- the *age* of a read is now minus `update_mono_ns` (the age of the newest sample): its maximum per segment is
  set against that segment's `stale_after`, and reads older than that are counted (`stale_reads`);
- a *quality drop* is a read whose quality is not GOOD after one that was.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from gatewayd.errors import SegmentError
from gatewayd.model import Config, Direction, Quality
from gatewayd.shm.layout import layout_of
from gatewayd.shm.peer import Peer


@dataclass
class Window:
    """What the reader saw while a fault was being tried: max age (s) and quality drops per segment."""

    max_age: dict[str, float] = field(default_factory=dict)
    drops: dict[str, int] = field(default_factory=dict)
    faults: int = 0

    def worst(self, stale_after: dict[str, float]) -> list[str]:
        """Segments that dropped quality or aged past stale_after in this window."""
        return sorted(n for n, age in self.max_age.items() if age > stale_after[n] or self.drops.get(n, 0))


@dataclass
class SegWatch:
    """One to_ros segment: the peer reading it and its counters."""

    peer: Peer
    stale_after: float
    reads: int = 0
    samples: int = 0
    first_seq: int | None = None
    last_seq: int = 0
    pid: int = 0
    published: int = 0
    backwards: int = 0
    pid_changes: int = 0
    read_errors: int = 0
    max_age: float = 0.0
    stale_reads: int = 0
    drops: int = 0
    good: bool = False
    stale_at: list[float] = field(default_factory=list)  # s into the soak of the first stale reads

    def as_json(self) -> dict[str, Any]:
        return {"stale_after_s": self.stale_after, "reads": self.reads, "samples": self.samples,
                "published": self.published, "max_age_s": round(self.max_age, 4), "stale_reads": self.stale_reads,
                "quality_drops": self.drops, "seq_backwards": self.backwards, "pid_changes": self.pid_changes,
                "read_errors": self.read_errors, "stale_at_s": self.stale_at}


class Watcher:
    """Reads every to_ros segment of `config` on each `poll()`; not thread-safe (the soak's loop owns it)."""

    def __init__(self, config: Config) -> None:
        self.segments: dict[str, SegWatch] = {}
        for device, seg in config.segments():
            if seg.direction is Direction.TO_ROS:
                self.segments[seg.name] = SegWatch(Peer(seg.name, layout_of(seg)), device.stale_after(seg))
        self._windows: list[Window] = []
        self.started = time.monotonic()

    @property
    def stale_after(self) -> dict[str, float]:
        return {n: w.stale_after for n, w in self.segments.items()}

    def open(self) -> Window:
        """Start collecting into a new window (until `close`)."""
        window = Window()
        self._windows.append(window)
        return window

    def close(self, window: Window) -> Window:
        self._windows.remove(window)
        return window

    def poll(self) -> None:
        """One read of every segment."""
        for name, w in self.segments.items():
            try:
                w.peer.poll()
            except SegmentError:
                w.read_errors += 1  # unlinked by a fault, or between re-creation and re-attach
                continue
            meta = w.peer.last_meta
            if meta is None:
                continue
            self._account(name, w, meta.daemon_pid, meta.seq, meta.quality, meta.update_mono_ns)

    def _account(self, name: str, w: SegWatch, pid: int, seq: int, quality: Quality, update_ns: int) -> None:
        w.reads += 1
        fault = False
        if w.pid and pid != w.pid:
            w.pid_changes += 1
            fault = True
        elif w.first_seq is not None and seq < w.last_seq:
            w.backwards += 1
            fault = True
        if w.first_seq is None or fault:
            w.first_seq = seq
        elif seq != w.last_seq:
            w.samples += 1
            w.published += seq - w.last_seq
        w.pid, w.last_seq = pid, seq
        age = (time.monotonic_ns() - update_ns) / 1e9 if update_ns else 0.0
        w.max_age = max(w.max_age, age)
        if age > w.stale_after:
            w.stale_reads += 1
            if len(w.stale_at) < 20:
                w.stale_at.append(round(time.monotonic() - self.started, 2))
        dropped = w.good and quality is not Quality.GOOD
        w.good = quality is Quality.GOOD
        if dropped:
            w.drops += 1
        for window in self._windows:
            window.max_age[name] = max(window.max_age.get(name, 0.0), age)
            if dropped:
                window.drops[name] = window.drops.get(name, 0) + 1
            if fault:
                window.faults += 1

    def close_all(self) -> None:
        for w in self.segments.values():
            w.peer.close()

    def summary(self) -> dict[str, Any]:
        return {n: w.as_json() for n, w in self.segments.items()}

    def faults(self) -> int:
        """Sequence faults: seq backwards or another daemon pid, over all segments."""
        return sum(w.backwards + w.pid_changes for w in self.segments.values())
