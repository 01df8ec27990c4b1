"""The fleet side's values: a segment in the `gatewayctl dump --json` shape, from the sample the daemon holds.

`gatewayd.ctl.dump.segment_state` reads a segment from shared memory (what the queryable answers); the value
pushed on every update is built here from the sample the observer saw instead, so pushing never takes the
segment's semaphore (the poll loop's lock) from another thread. The keys are the same as dump's.
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any

from gatewayd.model import Quality, Segment, Value
from gatewayd.shm.layout import Layout


def jsonable(value: Value | None) -> Any:
    """A field value as JSON has it (non-finite floats as dump spells them)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    return value


def sample_state(segment: Segment, layout: Layout, data: bytes, quality: Quality, seq: int,
                 stamp_ns: int) -> dict[str, Any]:
    """A to_ros segment's sample in the `dump --json` shape (docs/segments.md), as gatewayd itself sees it."""
    values = layout.unpack(data)
    age = (time.time_ns() - stamp_ns) / 1e6 if stamp_ns else None
    return {
        "direction": segment.direction.value,
        "quality": quality.name,
        "age_ms": round(age, 1) if age is not None else None,
        "seq": seq,
        "daemon_pid": os.getpid(),
        "heartbeat_age_ms": 0.0,
        "daemon_alive": True,
        "layout_ok": True,
        "error": None,
        "fields": {f.name: {"value": jsonable(values.get(f.name)), "unit": f.unit} for f in segment.fields},
    }


def encode(state: dict[str, Any]) -> bytes:
    """The zenoh payload of a state: compact JSON, UTF-8."""
    return json.dumps(state, separators=(",", ":")).encode()
