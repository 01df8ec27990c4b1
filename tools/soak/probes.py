"""What the soak samples of the daemon process every second: RSS, open descriptors, CPU time (from /proc)."""

from __future__ import annotations

import os
import statistics
from dataclasses import dataclass, field
from typing import Any

from tools.bench.common import cpu_ns, status_kb


@dataclass(frozen=True, slots=True)
class ProcSample:
    """One look at /proc/PID: monotonic time (s), VmRSS (kB), open descriptors, utime + stime (s)."""

    t: float
    rss_kb: int
    fds: int
    cpu_s: float
    load1: float = 0.0  # the machine's 1-minute load average then


def sample(pid: int, now: float) -> ProcSample:
    """Read the three figures; OSError once the process is gone."""
    try:
        rss = status_kb(pid, "VmRSS")
    except KeyError:  # exiting: the status file has no memory lines any more
        rss = 0
    return ProcSample(now, rss, len(os.listdir(f"/proc/{pid}/fd")), cpu_ns(pid) / 1e9, os.getloadavg()[0])


@dataclass
class ProcSeries:
    """Every sample of a run, and the figures the report gives of them."""

    samples: list[ProcSample] = field(default_factory=list)
    edge: int = 10  # samples whose median is the "start" and the "end" figure (one noisy second is not growth)

    def add(self, s: ProcSample) -> None:
        self.samples.append(s)

    def _ends(self, key: str) -> tuple[float, float]:
        values = [getattr(s, key) for s in self.samples]
        n = max(1, min(self.edge, len(values) // 3))
        return statistics.median(values[:n]), statistics.median(values[-n:])

    def cpu_percent(self) -> list[float]:
        """% of one core in each interval between samples."""
        out = []
        for a, b in zip(self.samples, self.samples[1:], strict=False):
            if b.t > a.t:
                out.append(100.0 * (b.cpu_s - a.cpu_s) / (b.t - a.t))
        return out

    def summary(self) -> dict[str, Any]:
        """Start/end (medians of the first and last `edge` samples), max and growth of RSS (MB) and fds; CPU."""
        if not self.samples:
            return {"samples": 0}
        rss0, rss1 = self._ends("rss_kb")
        fd0, fd1 = self._ends("fds")
        cpu = self.cpu_percent()
        first, last = self.samples[0], self.samples[-1]
        span = last.t - first.t
        return {
            "samples": len(self.samples),
            "rss_mb": {"start": round(rss0 / 1024, 2), "end": round(rss1 / 1024, 2),
                       "max": round(max(s.rss_kb for s in self.samples) / 1024, 2),
                       "growth": round((rss1 - rss0) / 1024, 2)},
            "fds": {"start": fd0, "end": fd1, "max": max(s.fds for s in self.samples), "growth": fd1 - fd0},
            "loadavg_1min": {"median": round(statistics.median(s.load1 for s in self.samples), 2),
                             "max": round(max(s.load1 for s in self.samples), 2)},
            "max_sample_interval_s": round(max((b.t - a.t for a, b in zip(self.samples, self.samples[1:],
                                                                           strict=False)), default=0.0), 3),
            "cpu_percent": {
                "mean": round(100.0 * (last.cpu_s - first.cpu_s) / span, 2) if span > 0 else None,
                "median": round(statistics.median(cpu), 2) if cpu else None,
                "max": round(max(cpu), 2) if cpu else None,
            },
        }
