"""What `gatewayctl dump --json` shows of a device, read straight from shared memory: the picture both the
local tool (gatewayd/ctl/dump.py, which also renders it as text) and the fleet queryables over zenoh
(gatewayd/zenoh/queries.py) answer with, so neither imports the other.

A segment's entry is gatewayd/shm/dumpshape.py's shape, plus the writer's keys for to_device segments; a BMS
device's segment adds a `bms` object: its readings decoded (names for codes and protection bits, each cell
marked), docs/devices/bms.md.
"""

from __future__ import annotations

import time
from typing import Any

from gatewayd.codecs.jbd import protection_names
from gatewayd.errors import SegmentError
from gatewayd.model import Device, Direction, Segment
from gatewayd.shm import client
from gatewayd.shm.dumpshape import jsonable, segment_entry
from gatewayd.shm.layout import layout_of

HEARTBEAT_LOST = 5.0  # seconds without a daemon heartbeat before dump says the daemon is not running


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
    entry = segment_entry(
        segment, layout.unpack(snap.data), quality=meta.quality.name if meta.valid else None, age_ms=age,
        seq=meta.seq, daemon_pid=meta.daemon_pid, heartbeat_age_ms=beat,
        daemon_alive=beat is not None and beat < HEARTBEAT_LOST * 1000,
        layout_ok=meta.valid and meta.layout_hash == layout.hash and meta.struct_size == layout.size)
    if segment.direction is Direction.TO_DEVICE:
        holding = meta.valid and meta.holding_safe
        entry.update(writer_seq=meta.writer_seq, applied_seq=meta.applied_seq, result=meta.result.name,
                     holding_safe=holding)
        if holding:  # what the device has is the map's safe values, not what the segment holds
            for f in segment.fields:
                if f.safe is not None:
                    entry["fields"][f.name]["device"] = jsonable(f.safe)
    return entry


def device_state(device: Device) -> dict[str, Any]:
    """A device in the documented `dump --json` shape, read straight from its segments."""
    state: dict[str, Any] = {"device": device.name, "segments": {s.name: segment_state(s) for s in device.segments}}
    if device.protocol is not None and device.protocol.kind in BMS_PROTOCOLS:
        state["protocol"] = device.protocol.kind
        for seg in state["segments"].values():
            if seg["fields"]:
                seg["bms"] = bms_summary(seg["fields"])
    return state


# -- BMSs ------------------------------------------------------------------------------------------------------

BMS_PROTOCOLS = ("jbd", "daly")
SUPPLY_STATUS = ("UNKNOWN", "CHARGING", "DISCHARGING", "NOT_CHARGING", "FULL")  # sensor_msgs/BatteryState
SUPPLY_HEALTH = ("UNKNOWN", "GOOD", "OVERHEAT", "DEAD", "OVERVOLTAGE", "UNSPEC_FAILURE", "COLD",
                 "WATCHDOG_TIMER_EXPIRE", "SAFETY_TIMER_EXPIRE")
TECHNOLOGY = ("UNKNOWN", "NIMH", "LION", "LIPO", "LIFE", "NICD", "LIMN")


def _name(table: tuple[str, ...], code: Any) -> str:
    return table[code] if isinstance(code, int) and 0 <= code < len(table) else f"code {code}"


def bms_summary(fields: dict[str, Any]) -> dict[str, Any]:
    """The readings a technician looks at first, decoded: names for codes and bits, each cell marked."""
    v = {name: f["value"] for name, f in fields.items()}
    low, high = v.get("cell_min_index"), v.get("cell_max_index")
    cells = []
    for i, volts in enumerate(v.get("cell_voltage") or []):
        mark = "min" if i == low else "max" if i == high else None
        balancing = bool((v.get("cell_balancing") or [])[i:i + 1] == [True])
        cells.append({"cell": i + 1, "voltage": volts, "mark": mark, "balancing": balancing})
    return {
        "status": _name(SUPPLY_STATUS, v.get("power_supply_status")),
        "health": _name(SUPPLY_HEALTH, v.get("power_supply_health")),
        "technology": _name(TECHNOLOGY, v.get("power_supply_technology")),
        "protection": protection_names(v["protection"]) if isinstance(v.get("protection"), int) else [],
        "cells": cells,
    }
