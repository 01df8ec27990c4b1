"""The `gatewayctl dump --json` shape of one segment (docs/segments.md), defined once.

`gatewayctl dump` fills it from what it reads in shared memory (gatewayd/ctl/dump.py); the zenoh fleet view
fills it from the sample the daemon itself just published (gatewayd/zenoh/fleet.py), so the two can never
disagree on a key.
"""

from __future__ import annotations

import math
from typing import Any

from gatewayd.model import Segment, Value


def jsonable(value: Value | None) -> Any:
    """A field value as JSON has it (non-finite floats spelled NaN, Infinity, -Infinity)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    return value


def segment_entry(segment: Segment, values: dict[str, Value], *, quality: str | None, age_ms: float | None,
                  seq: int, daemon_pid: int, heartbeat_age_ms: float | None, daemon_alive: bool,
                  layout_ok: bool) -> dict[str, Any]:
    """One readable segment in the dump shape (to_device adds its writer's keys: gatewayd/ctl/dump.py)."""
    return {
        "direction": segment.direction.value,
        "quality": quality,
        "age_ms": round(age_ms, 1) if age_ms is not None else None,
        "seq": seq,
        "daemon_pid": daemon_pid,
        "heartbeat_age_ms": round(heartbeat_age_ms, 1) if heartbeat_age_ms is not None else None,
        "daemon_alive": daemon_alive,
        "layout_ok": layout_ok,
        "error": None,
        "fields": {f.name: {"value": jsonable(values.get(f.name)), "unit": f.unit} for f in segment.fields},
    }
