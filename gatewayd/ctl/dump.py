"""`gatewayctl dump`: a device's segments read straight from shared memory, as text or stable JSON.

A BMS (a jbd or daly device) is shown as a battery table instead of a field list: voltage, current, charge,
the temperature sensors, FETs, protections by name, the over-current alarm, energy, and every cell with the
lowest and highest marked (and its temperature, if any cell's is known); its JSON entry adds a `bms` object
with the same reading (docs/devices/bms.md).
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

from gatewayd.model import Device, Direction
from gatewayd.snapshot import device_state


def _num(value: Any, digits: int, unit: str = "") -> str:
    if not isinstance(value, int | float) or isinstance(value, bool):
        return "n/a" if value in (None, "NaN") else str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f}{(' ' + unit) if unit else ''}"


def render_bms(name: str, seg: dict[str, Any]) -> list[str]:
    """A BMS segment as a battery table (see the module docstring)."""
    v = {k: f["value"] for k, f in seg["fields"].items()}
    b = seg["bms"]
    on = {True: "on", False: "OFF"}
    alarm = (f"ALARM: |{_num(v['current'], 1, 'A')}| above {_num(v['overcurrent_limit'], 1, 'A')}"
             if v["overcurrent"] else f"ok (limit {_num(v['overcurrent_limit'], 1, 'A')})"
             if v["overcurrent_limit"] else "no limit set")
    temps = ", ".join(_num(t, 1) for t in v["sensor_temperature"])
    lines = [
        f"    voltage       {_num(v['voltage'], 2, 'V'):>10}     current {_num(v['current'], 2, 'A'):>9}     "
        f"power {_num(v['power'], 1, 'W')}",
        f"    charge        {_num(v['percentage'] * 100 if isinstance(v['percentage'], float) else None, 1, '%'):>10}"
        f"     {_num(v['charge'], 2, 'Ah')} of {_num(v['capacity'], 2, 'Ah')} (design "
        f"{_num(v['design_capacity'], 2, 'Ah')}), {v['cycles']} cycles",
        f"    state         {b['status']}, health {b['health']}, {b['technology']}",
        f"    temperature   {_num(v['temperature'], 1, 'degC'):>10}     sensors {temps} degC",
        f"    FETs          charge {on.get(v['charge_fet'], '?')}, discharge {on.get(v['discharge_fet'], '?')}",
        f"    protection    {', '.join(b['protection']) or 'none'}",
        f"    over-current  {alarm}",
        f"    energy used   {_num(v['energy_today'], 1, 'Wh')} today, {_num(v['energy_total'], 1, 'Wh')} since install",
        f"    cells         min {_num(v['cell_min'], 3, 'V')}, max {_num(v['cell_max'], 3, 'V')}, delta "
        f"{_num(v['cell_delta'] * 1000 if isinstance(v['cell_delta'], float) else None, 0, 'mV')}",
    ]
    cell_temps = v.get("cell_temperature") or []
    if not any(isinstance(t, float) and math.isfinite(t) for t in cell_temps):
        cell_temps = []  # all unknown (NaN), as from every JBD and Daly BMS: not worth a column
    for i, cell in enumerate(b["cells"]):
        notes = [n for n in (cell["mark"] and f"<- {cell['mark']}", cell["balancing"] and "balancing") if n]
        if i < len(cell_temps):
            notes.insert(0, _num(cell_temps[i], 1, "degC"))
        lines.append(f"      cell {cell['cell']:>2}   {_num(cell['voltage'], 3, 'V')}  {'  '.join(notes)}".rstrip())
    if v.get("location") or v.get("serial_number"):
        lines.append(f"    location      {v.get('location') or '-'}, serial number {v.get('serial_number') or '-'}")
    return lines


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
            if seg.get("holding_safe"):
                head += ("\n    THE DEVICE HOLDS THE SAFE VALUES (deadman fired, or no command delivered since "
                         "gatewayd started or reconnected); a new command (writer seq advance) replaces them")
        if not seg["daemon_alive"]:
            head += "  [gatewayd not running: no heartbeat]"
        if not seg["layout_ok"]:
            head += "  [LAYOUT MISMATCH: the segment was not written by this map]"
        lines.append(head)
        if "bms" in seg:
            lines += render_bms(name, seg)
            continue
        width = max((len(f) for f in seg["fields"]), default=0)
        for field, fv in seg["fields"].items():
            unit = f" {fv['unit']}" if fv["unit"] else ""
            device = f"   (device has {_fmt(fv['device'])}{unit})" if "device" in fv else ""
            lines.append(f"    {field:<{width}}  {_fmt(fv['value'])}{unit}{device}")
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


def _scalars(counters: dict[str, Any]) -> str:
    """A driver's counters on one line: `name value` for each number, text or list (nested objects skipped)."""
    shown = []
    for key, value in counters.items():
        if isinstance(value, list):
            value = ", ".join(map(str, value)) or "none"
        if not isinstance(value, dict):
            shown.append(f"{key.replace('_', ' ')} {value}")
    return ", ".join(shown)


def print_status(status: dict[str, Any]) -> None:
    """The human form of the daemon's status reply."""
    print(f"gatewayd: {status['summary']} (map {status['map']}, up {status['uptime_s']} s)")
    if "loop" in status:  # a daemon from before --loop does not say
        print(f"  event loop: {status['loop']} {status.get('loop_version', '')}".rstrip())
    for name, bus in status["buses"].items():
        print(f"  bus {name} ({bus['kind']}): {'up' if bus['up'] else 'DOWN'}, connects {bus['connects']}, "
              f"reconnects {bus['reconnects']}, failures {bus['failures']}")
        if "traffic" in bus and "utilisation" not in bus["traffic"]:  # a serial or CAN line's own counters
            print(f"    traffic: {_scalars(bus['traffic'])}")
        elif "traffic" in bus:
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
        if dev.get("driver"):
            print(f"    driver: {_scalars(dev['driver'])}")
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
