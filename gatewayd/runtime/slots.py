"""What a device task keeps per segment and per device, and the status picture built from it."""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any

from gatewayd.model import Device, Direction, Quality, Result, Segment
from gatewayd.runtime.commands import CommandTracker
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.segment import Segment as ShmSegment
from gatewayd.shm.segment import SegmentStats

# Consecutive misses (unanswered or corrupt replies, bad frames) before a device counts as lost, for every
# device task: a lone miss only ages the data (STALE after stale_after); line noise does not toggle outputs.
MISSES_FOR_COMM_LOST = 3


# Upper bounds (ms) of the cycle-latency histogram buckets (the last bucket is everything above the last bound).
LATENCY_BUCKETS_MS = (1.0, 2.5, 5.0, 10.0, 25.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 2500.0)


@dataclass(slots=True)
class DeviceStats:
    """What `gatewayctl status` shows per device."""

    polls: int = 0
    errors: int = 0
    timeouts: int = 0
    device_errors: int = 0
    overruns: int = 0
    commands: int = 0
    refused: int = 0
    clamped: int = 0
    latency_ms: float = 0.0
    period_ms: float = 0.0
    last_error: str | None = None
    deadman_firings: int = 0
    # Cycles by latency: one count per LATENCY_BUCKETS_MS bound and one above the last; their sum, in seconds.
    latency_counts: list[int] = field(default_factory=lambda: [0] * (len(LATENCY_BUCKETS_MS) + 1))
    latency_sum_s: float = 0.0

    def observe_latency(self, ms: float) -> None:
        """One cycle's latency into the histogram (and `latency_ms`)."""
        self.latency_ms = ms
        self.latency_counts[bisect.bisect_left(LATENCY_BUCKETS_MS, ms)] += 1
        self.latency_sum_s += ms / 1000


@dataclass(slots=True)
class Slot:
    """A segment of a device: its model, layout, shm handle (None while it cannot be opened), state."""

    segment: Segment
    layout: Layout
    shm: ShmSegment | None = None
    error: str | None = None
    failed_at: float = 0.0
    failures: int = 0  # times the segment could not be opened or was lost
    quality: Quality = Quality.NOT_YET
    last_good: float = 0.0
    tracker: CommandTracker | None = None
    result: Result = Result.NONE
    written: bool = False  # the sidecar was written (with a fresh heartbeat) during the current cycle
    safe_pending: str | None = None  # why a safe stop is due that the device has not taken yet
    counters: SegmentStats = field(default_factory=SegmentStats)  # kept across reopens of the segment

    @classmethod
    def of(cls, segment: Segment) -> Slot:
        """A slot for a segment, with a command tracker for to_device."""
        tracker = CommandTracker(segment) if segment.direction is Direction.TO_DEVICE else None
        return cls(segment=segment, layout=layout_of(segment), tracker=tracker)


def _segment_status(slot: Slot) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "direction": slot.segment.direction.value,
        "quality": slot.quality.name,
        "error": slot.error,
    }
    st = slot.counters
    entry.update(lock_recoveries=st.lock_recoveries, overposts_fixed=st.overposts_fixed,
                 recreations=st.recreations, modes_restored=st.modes_restored, failures=slot.failures,
                 publishes=st.publishes)
    if slot.tracker is not None:
        entry.update(deadman=slot.tracker.deadman.value, writer_seq=slot.tracker.seq, last_result=slot.result.name)
    return entry


def status_of(device: Device, state: Quality, s: DeviceStats, slots: list[Slot], reconnects: int) -> dict[str, Any]:
    """A JSON-ready picture of one device for the control socket."""
    return {
        "bus": device.bus,
        "state": state.name,
        "poll_ms": device.poll * 1000,
        "period_ms": round(s.period_ms, 2),
        "latency_ms": round(s.latency_ms, 2),
        "polls": s.polls,
        "errors": s.errors,
        "timeouts": s.timeouts,
        "device_errors": s.device_errors,
        "overruns": s.overruns,
        "commands": s.commands,
        "clamped": s.clamped,
        "refused": s.refused,
        "reconnects": reconnects,
        "deadman_firings": s.deadman_firings,
        "latency_histogram": {"le_ms": list(LATENCY_BUCKETS_MS), "counts": list(s.latency_counts),
                              "sum_s": round(s.latency_sum_s, 6)},
        "last_error": s.last_error,
        "segments": {slot.segment.name: _segment_status(slot) for slot in slots},
    }
