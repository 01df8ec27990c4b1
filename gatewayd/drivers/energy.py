"""The energy a battery delivered, today and since install (Wh), integrated from V x I and kept in a state file.

Discharge power (-V x I while the current is negative, 0 while charging) is integrated with the trapezoid
rule between consecutive samples; a gap longer than `max_gap` (the BMS was unreadable, the daemon stopped)
is not bridged, so an outage adds nothing rather than a guess. "Today" is the local calendar day of the
sample's wall-clock time and restarts at 0 at local midnight.

The state file is a small JSON object `{"version": 1, "day": "YYYY-MM-DD", "today_wh": .., "total_wh": ..}`,
written atomically (a temporary file in the same directory, fsync, rename, fsync of the directory) at most
every `save_every` seconds and on close, so a power cut loses at most that much and never leaves a torn
file. A missing, unreadable or corrupt file is logged and counting starts afresh: never fatal. Where the
file lives: the device option `state_file`, else `$STATE_DIRECTORY` (systemd's StateDirectory=gatewayd),
else /var/lib/gatewayd, as `energy_<device>.json`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from datetime import datetime
from pathlib import Path

import structlog

log = structlog.get_logger()

VERSION = 1
DEFAULT_DIRECTORY = "/var/lib/gatewayd"


def state_path(device: str, option: str | None, environ: dict[str, str] | None = None) -> Path:
    """Where a device's energy state lives (see the module docstring)."""
    if option:
        return Path(option)
    env = os.environ if environ is None else environ
    directory = env.get("STATE_DIRECTORY", "").split(":")[0] or DEFAULT_DIRECTORY
    return Path(directory) / f"energy_{device}.json"


def local_day(wall: float) -> str:
    """The local calendar day of a wall-clock time, as YYYY-MM-DD."""
    return datetime.fromtimestamp(wall).date().isoformat()


class EnergyCounter:
    """Wh delivered today and in total for one battery; `update` per sample, `close` when the driver stops."""

    def __init__(self, path: Path, *, save_every: float = 60.0, max_gap: float = 30.0) -> None:
        self.path = path
        self.save_every = save_every
        self.max_gap = max_gap
        self.today = 0.0
        self.total = 0.0
        self.day = ""
        self._last: tuple[float, float] | None = None  # (monotonic time, discharge power W) of the last sample
        self._saved_at: float | None = None
        self._dirty = False
        self._save_failed = False

    def load(self, wall: float) -> None:
        """Read the state file; a missing or corrupt one is logged and counting starts from 0."""
        self.day = local_day(wall)
        try:
            raw = json.loads(self.path.read_text())
            today, total, day = float(raw["today_wh"]), float(raw["total_wh"]), str(raw["day"])
            if raw.get("version") != VERSION or not (math.isfinite(today) and math.isfinite(total)):
                raise ValueError(f"unexpected content {raw!r:.80}")
            if today < 0 or total < 0:
                raise ValueError("negative energy")
        except FileNotFoundError:
            log.info("energy state starts afresh", path=str(self.path), reason="no state file yet")
            return
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("energy state starts afresh", path=str(self.path), reason=f"unusable state file: {exc}")
            return
        self.total = total
        self.today = today if day == self.day else 0.0

    def update(self, voltage: float, current: float, mono: float, wall: float) -> None:
        """Add the energy delivered since the previous sample (V, A with discharge negative, times in s)."""
        day = local_day(wall)
        if day != self.day:
            self.day, self.today = day, 0.0
            self._dirty = True
        power = -voltage * current if math.isfinite(voltage) and math.isfinite(current) else math.nan
        if not math.isfinite(power):
            self._last = None
            return
        power = max(0.0, power)
        if self._last is not None:
            dt = mono - self._last[0]
            if 0 < dt <= self.max_gap:
                wh = (self._last[1] + power) / 2 * dt / 3600
                self.today += wh
                self.total += wh
                self._dirty = self._dirty or wh > 0
        self._last = (mono, power)
        if self._saved_at is None:
            self._saved_at = mono
        elif self._dirty and mono - self._saved_at >= self.save_every:
            self.save()
            self._saved_at = mono

    def gap(self) -> None:
        """The samples stopped (the device was lost): the next one starts a new stretch of integration."""
        self._last = None

    def save(self) -> None:
        """Write the state file atomically; a failure is logged once per run of failures, never raised."""
        text = json.dumps({"version": VERSION, "day": self.day, "today_wh": self.today, "total_wh": self.total})
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "w") as out:
                out.write(text)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, self.path)
            _fsync_directory(self.path.parent)
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink()
            if not self._save_failed:
                log.error("energy state not saved", path=str(self.path), error=str(exc))
            self._save_failed = True
            return
        if self._save_failed:
            log.info("energy state saved again", path=str(self.path))
        self._save_failed = False
        self._dirty = False

    def close(self) -> None:
        """Save what was counted since the last save."""
        if self._dirty:
            self.save()


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
