"""The fleet side's values: a segment in the `gatewayctl dump --json` shape, from the sample the daemon holds.

`gatewayd.snapshot.segment_state` reads a segment from shared memory (what the queryable answers); the value
pushed on every update is built here from the sample the observer saw instead, so pushing never takes the
segment's semaphore (the poll loop's lock) from another thread. Both fill gatewayd/shm/dumpshape.py's one shape.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

from gatewayd.model import Quality, Segment
from gatewayd.shm.dumpshape import segment_entry
from gatewayd.shm.layout import Layout


def sample_state(segment: Segment, layout: Layout, data: bytes, quality: Quality, seq: int,
                 stamp_ns: int) -> dict[str, Any]:
    """A to_ros segment's sample in the `dump --json` shape (docs/segments.md), as gatewayd itself sees it."""
    age = (time.time_ns() - stamp_ns) / 1e6 if stamp_ns else None
    return segment_entry(segment, layout.unpack(data), quality=quality.name, age_ms=age, seq=seq,
                         daemon_pid=os.getpid(), heartbeat_age_ms=0.0, daemon_alive=True, layout_ok=True)


def encode(state: dict[str, Any]) -> bytes:
    """The zenoh payload of a state: compact JSON, UTF-8."""
    return json.dumps(state, separators=(",", ":")).encode()
