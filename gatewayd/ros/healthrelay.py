"""The health segment as a ROS 2 node reads it: one DiagnosticStatus dict per device and per bus, any time.

The generated ROS 2 node (`gatewayctl codegen ros2`) appends these to the segments' own statuses on
/diagnostics. Reading never raises: without a current picture (no segment yet, another layout, gatewayd
stopped or silent) every entry is STALE with the reason, as in the ROS 1 node.
"""

from __future__ import annotations

import time
from typing import Any

from gatewayd import health
from gatewayd.errors import SegmentError
from gatewayd.health import HealthPlan
from gatewayd.ros.convert import Octet
from gatewayd.shm.layout import layout_of
from gatewayd.shm.peer import Peer


class HealthRelay:
    """Reads one map's health segment (never creates it) and spells it with gatewayd.health."""

    def __init__(self, plan: HealthPlan, *, octet: Octet = int) -> None:
        self.plan = plan
        self.octet = octet
        self.peer = Peer(plan.segment.name, layout_of(plan.segment))
        self.limit = health.silent_after(plan)
        self._levels: tuple[Any, ...] | None = None

    def statuses(self, now_mono_ns: int | None = None) -> list[dict[str, Any]]:
        """The DiagnosticStatus dicts of the current picture (or every entry STALE with the reason)."""
        try:
            sample = self.peer.read()
        except SegmentError as e:  # LayoutMismatch is one
            return health.diagnostics(self.plan, None, f"health segment: {e}", self.octet)
        meta = sample.meta
        now = time.monotonic_ns() if now_mono_ns is None else now_mono_ns
        written = meta.update_wall_ns != 0
        problem = health.problem_of(meta.quality, written, (now - meta.heartbeat_mono_ns) / 1e9, self.limit)
        return health.diagnostics(self.plan, sample.values if written else None, problem, self.octet)

    def changed(self, statuses: list[dict[str, Any]]) -> bool:
        """True once after any entry's level changed since the last call."""
        levels = tuple(s["level"] for s in statuses)
        if levels == self._levels:
            return False
        self._levels = levels
        return True

    def close(self) -> None:
        """Release the segment (unlinks nothing)."""
        self.peer.close()
