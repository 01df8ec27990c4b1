"""The soak's verdict and its two forms: the JSON summary and the table printed at the end.

The run did not hold (exit 1) when: the daemon exited; its RSS grew more than `--max-rss-growth` MB or its
descriptors more than `--max-fd-growth` (medians of the first and last ten samples); no command was answered,
or one was never answered, or one got anything but APPLIED (every value is in range); a value said APPLIED was
not what the device holds; a to_ros `seq` went backwards or its daemon pid changed; a fault did not hold.
Quality drops and stale reads outside the faults' windows are reported, not judged: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import Counter
from pathlib import Path
from typing import Any

from tools.bench.common import machine
from tools.soak.command import CommandStats
from tools.soak.faults import Outcome
from tools.soak.probes import ProcSeries
from tools.soak.watch import Watcher

KEEP = ("timestamp", "level", "event", "device", "segment", "bus", "field", "error", "code")  # of a log entry


def log_problems(log: Path) -> dict[str, Any]:
    """`level event` -> count of the daemon's warning and error lines (JSON log), and the first non-JSON lines."""
    counts: Counter[str] = Counter()
    other: list[str] = []
    first: list[dict[str, Any]] = []
    try:
        lines = log.read_bytes().splitlines()
    except OSError:
        return {}
    for line in lines:
        try:
            entry = json.loads(line)
        except ValueError:
            counts["non-JSON line"] += 1
            if len(other) < 5:
                other.append(line[:300].decode(errors="replace"))
            continue
        level = str(entry.get("level", "")) if isinstance(entry, dict) else ""
        if level in ("warning", "error", "critical"):
            counts[f"{level} {entry.get('event')}"] += 1
            if len(first) < 40:
                first.append({k: entry[k] for k in KEEP if k in entry})
    return {"counts": dict(counts), "non_json": other, "first": first} if counts else {}


def _failures(args: argparse.Namespace, s: dict[str, Any]) -> list[str]:
    out = []
    if s["daemon_exit"] is not None:
        out.append(f"gatewayd exited with status {s['daemon_exit']}")
    proc = s["process"]
    if proc.get("samples", 0) < 2:
        out.append("fewer than two samples of the daemon")
    else:
        if proc["rss_mb"]["growth"] > args.max_rss_growth:
            out.append(f"RSS grew {proc['rss_mb']['growth']} MB (limit {args.max_rss_growth})")
        if proc["fds"]["growth"] > args.max_fd_growth:
            out.append(f"descriptors grew by {proc['fds']['growth']} (limit {args.max_fd_growth})")
    c = s["commands"]
    if not c["answered"]:
        out.append("no command was answered")
    if c["unanswered"]:
        out.append(f"{c['unanswered']} command(s) never answered")
    other = {k: v for k, v in c["results"].items() if k != "APPLIED"}
    if other:
        out.append(f"in-range commands answered other than APPLIED: {other}")
    if c["device_mismatches"]:
        out.append(f"{len(c['device_mismatches'])} APPLIED value(s) not at the device")
    if c["answered"] >= 2 * args.verify_every and not c["verified_at_device"]:
        out.append("no APPLIED value was read back from the device")
    faults = sum(w["seq_backwards"] + w["pid_changes"] for w in s["segments"].values())
    if faults:
        out.append(f"{faults} sequence fault(s) (seq backwards or another daemon pid)")
    out.extend(f"fault {f['kind']} at {f['at_s']} s ({f['target'] or 'daemon'}) did not hold"
               for f in s["faults"] if not f["held"])
    return out


def build(args: argparse.Namespace, started_wall: float, elapsed: float, series: ProcSeries, watcher: Watcher,
          commands: CommandStats, outcomes: list[Outcome], daemon_exit: int | None,
          log: dict[str, Any]) -> dict[str, Any]:
    """The JSON summary, with `held` and the list of what did not."""
    info = machine()
    summary: dict[str, Any] = {
        "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(started_wall)),
        "planned_s": args.duration, "elapsed_s": round(elapsed, 1), "map": str(args.map or "demo copy"),
        "machine": {"host": platform.node(), "nproc": os.cpu_count(), "commit": info.get("commit"),
                    "loadavg_end": [round(x, 2) for x in os.getloadavg()]},
        "settings": {"rate_hz": args.rate, "verify_every": args.verify_every, "fault_every_s": args.fault_every,
                     "daemon_args": list(args.daemon_arg)},
        "daemon_exit": daemon_exit,
        "process": series.summary(),
        "segments": watcher.summary(),
        "commands": commands.summary(),
        "faults": [o.as_json() for o in outcomes],
        "daemon_log_warnings": log,
    }
    failures = _failures(args, summary)
    summary["failures"] = failures
    summary["held"] = not failures
    return summary


def _row(*cells: object) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(s: dict[str, Any]) -> str:
    """The human form: process, segments, commands, faults, verdict."""
    p, c = s["process"], s["commands"]
    lines = [f"soak {s['started']}, {s['elapsed_s']} s of {s['planned_s']:g} s, map {s['map']}, "
             f"commit {s['machine']['commit']}", ""]
    if p.get("samples"):
        r, f, cpu = p["rss_mb"], p["fds"], p["cpu_percent"]
        lines += [_row("daemon", "start", "end", "max", "growth"), _row("---", "---", "---", "---", "---"),
                  _row("RSS MB", r["start"], r["end"], r["max"], r["growth"]),
                  _row("fds", f["start"], f["end"], f["max"], f["growth"]),
                  f"CPU % of one core: mean {cpu['mean']}, median {cpu['median']}, max {cpu['max']} "
                  f"({p['samples']} samples)", ""]
    lines += [_row("to_ros segment", "samples", "published", "max age s", "stale_after s", "stale reads",
                   "quality drops", "seq faults"), _row(*["---"] * 8)]
    for name, w in s["segments"].items():
        lines.append(_row(name, w["samples"], w["published"], w["max_age_s"], round(w["stale_after_s"], 3),
                          w["stale_reads"],
                          w["quality_drops"], w["seq_backwards"] + w["pid_changes"]))
    lat = c["latency_ms"]
    lines += ["", f"commands: {c['sent']} sent, {c['answered']} answered, {c['superseded']} superseded, "
              f"{c['unanswered']} unanswered; results {c['results']}; latency ms median {lat['median']}, "
              f"p99 {lat['p99']}, max {lat['max']}; {c['verified_at_device']} read back at the device, "
              f"{len(c['device_mismatches'])} mismatched", ""]
    lines += [_row("fault", "at s", "target", "held", "detail"), _row(*["---"] * 5)]
    skip = {"kind", "at_s", "target", "held", "reader_max_age_s"}
    for f in s["faults"]:
        detail = ", ".join(f"{k}={v}" for k, v in f.items() if k not in skip)
        lines.append(_row(f["kind"], f["at_s"], f["target"] or "-", "yes" if f["held"] else "**no**", detail))
    log = s["daemon_log_warnings"]
    if log:
        lines += ["", f"daemon log warnings/errors: {log['counts']}"]
        lines += [f"  non-JSON: {line}" for line in log["non_json"]]
    lines += ["", "HELD" if s["held"] else "DID NOT HOLD:\n- " + "\n- ".join(s["failures"])]
    return "\n".join(lines)
