"""`gatewayctl dump`: a device's segments read straight from shared memory, as text or stable JSON."""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

from gatewayd.errors import SegmentError
from gatewayd.model import Device, Direction, Segment, Value
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of

HEARTBEAT_LOST = 5.0  # seconds without a daemon heartbeat before dump says the daemon is not running


def _jsonable(value: Value | None) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def segment_state(segment: Segment) -> dict[str, Any]:
    """One segment in the documented `dump --json` shape (docs/segments.md, "gatewayctl dump --json")."""
    layout = layout_of(segment)
    entry: dict[str, Any] = {"direction": segment.direction.value}
    try:
        snap = client.read(segment.name, layout)
    except SegmentError as exc:
        entry.update(quality=None, age_ms=None, seq=None, error=str(exc), fields={})
        return entry
    meta = snap.meta
    now = time.monotonic_ns()
    age = (now - meta.update_mono_ns) / 1e6 if meta.update_mono_ns else None
    beat = (now - meta.heartbeat_mono_ns) / 1e6 if meta.heartbeat_mono_ns else None
    values = layout.unpack(snap.data)
    entry.update(
        quality=meta.quality.name if meta.valid else None,
        age_ms=round(age, 1) if age is not None else None,
        seq=meta.seq,
        daemon_pid=meta.daemon_pid,
        heartbeat_age_ms=round(beat, 1) if beat is not None else None,
        daemon_alive=beat is not None and beat < HEARTBEAT_LOST * 1000,
        layout_ok=meta.valid and meta.layout_hash == layout.hash and meta.struct_size == layout.size,
        error=None,
        fields={f.name: {"value": _jsonable(values.get(f.name)), "unit": f.unit} for f in segment.fields},
    )
    if segment.direction is Direction.TO_DEVICE:
        entry.update(writer_seq=meta.writer_seq, applied_seq=meta.applied_seq, result=meta.result.name)
    return entry


def device_state(device: Device) -> dict[str, Any]:
    """A device in the documented `dump --json` shape, read straight from its segments."""
    return {"device": device.name, "segments": {s.name: segment_state(s) for s in device.segments}}


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def render(state: dict[str, Any]) -> str:
    """The human form: one block per segment, one line per field."""
    lines = [f"device {state['device']}"]
    for name, seg in state["segments"].items():
        if seg.get("error"):
            lines.append(f"  {name} ({seg['direction']}): UNAVAILABLE — {seg['error']}")
            continue
        age = f"{seg['age_ms']:.0f} ms" if seg["age_ms"] is not None else "never"
        head = f"  {name} ({seg['direction']}): {seg['quality']}, age {age}, seq {seg['seq']}"
        if seg["direction"] == Direction.TO_DEVICE.value:
            head += f", writer seq {seg['writer_seq']}, last command {seg['applied_seq']}: {seg['result']}"
        if not seg["daemon_alive"]:
            head += "  [gatewayd not running: no heartbeat]"
        if not seg["layout_ok"]:
            head += "  [LAYOUT MISMATCH: the segment was not written by this map]"
        lines.append(head)
        width = max((len(f) for f in seg["fields"]), default=0)
        for field, fv in seg["fields"].items():
            unit = f" {fv['unit']}" if fv["unit"] else ""
            lines.append(f"    {field:<{width}}  {_fmt(fv['value'])}{unit}")
    return "\n".join(lines)


def run(device: Device, *, as_json: bool, watch: bool, interval: float) -> int:
    """Print once, or every `interval` seconds until interrupted."""
    while True:
        state = device_state(device)
        if as_json:
            print(json.dumps(state), flush=True)
        else:
            if watch and sys.stdout.isatty():
                sys.stdout.write("\x1b[H\x1b[2J")
            print(render(state), flush=True)
            if watch and not sys.stdout.isatty():
                print(flush=True)
        if not watch:
            return 0
        time.sleep(interval)  # --watch: a synchronous CLI loop until Ctrl-C


def print_status(status: dict[str, Any]) -> None:
    """The human form of the daemon's status reply."""
    print(f"gatewayd: {status['summary']} (map {status['map']}, up {status['uptime_s']} s)")
    for name, bus in status["buses"].items():
        print(f"  bus {name} ({bus['kind']}): {'up' if bus['up'] else 'DOWN'}, connects {bus['connects']}, "
              f"reconnects {bus['reconnects']}, failures {bus['failures']}")
        if "traffic" in bus:
            t = bus["traffic"]
            per_unit = ", ".join(f"unit {u}: {n}" for u, n in t["timeouts"].items()) or "none"
            print(f"    utilisation {t['utilisation'] * 100:.1f} %, {t['transactions_per_s']:g} transactions/s, "
                  f"CRC errors {t['crc_errors']}, frame errors {t['frame_errors']}, junk bytes {t['junk_bytes']}, "
                  f"timeouts: {per_unit}")
    for name, dev in status["devices"].items():
        print(f"  device {name} on {dev['bus']}: {dev['state']}, poll {dev['poll_ms']:g} ms (achieved "
              f"{dev['period_ms']:g} ms), latency {dev['latency_ms']:g} ms, polls {dev['polls']}, errors "
              f"{dev['errors']} (timeouts {dev['timeouts']}, device errors {dev['device_errors']}), "
              f"overruns {dev['overruns']}, commands {dev['commands']} (clamped {dev['clamped']}, refused "
              f"{dev['refused']})")
        if dev["last_error"]:
            print(f"    last error: {dev['last_error']}")
        for seg_name, seg in dev["segments"].items():
            extra = []
            if seg.get("error"):
                extra.append(f"FAILED: {seg['error']}")
            if "deadman" in seg:
                dm = seg["deadman"]
                note = " (unguarded: writer never advanced the sequence)" if dm == "unarmed" else ""
                note = " (no deadman configured: commands unguarded)" if dm == "none" else note
                extra.append(f"deadman {dm}{note}, last command {seg['last_result']}")
            if seg.get("lock_recoveries") or seg.get("recreations") or seg.get("overposts_fixed"):
                extra.append(f"lock recoveries {seg['lock_recoveries']}, over-posts fixed {seg['overposts_fixed']}, "
                             f"re-created {seg['recreations']}")
            print(f"    {seg_name} ({seg['direction']}): " + "; ".join(extra or [seg["quality"]]))
