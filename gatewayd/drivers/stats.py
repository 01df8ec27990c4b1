"""Traffic counters of one bus, kept by its driver, for `gatewayctl status` (utilisation, errors per unit)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass(slots=True)
class BusStats:
    """What a driver has seen on its bus since `since` (time.monotonic()); only the driver writes it.

    `busy` sums, per transaction, the time from sending the request to the end of the reply (or of the
    timeout, or of the turnaround after a broadcast): the time the line was taken, so busy / wall time is
    the bus's utilisation. Timeouts, corrupt replies (`crc_errors`, also counted in `frame_errors`) and
    exception replies are counted per unit id.
    """

    since: float = field(default_factory=time.monotonic)
    busy: float = 0.0
    transactions: int = 0
    broadcasts: int = 0
    crc_errors: int = 0
    frame_errors: int = 0  # replies refused: bad CRC, or well framed but not answering the request
    junk_bytes: int = 0  # received bytes that belonged to no awaited reply (noise, late or stray replies)
    timeouts: dict[int, int] = field(default_factory=dict)
    exceptions: dict[int, int] = field(default_factory=dict)

    def utilisation(self, now: float | None = None) -> float:
        """Busy time over wall time since `since` (0..1)."""
        wall = (time.monotonic() if now is None else now) - self.since
        return min(1.0, self.busy / wall) if wall > 0 else 0.0

    def count(self, table: dict[int, int], unit: int) -> None:
        """Add one to a per-unit counter (`timeouts` or `exceptions`)."""
        table[unit] = table.get(unit, 0) + 1

    def as_json(self, now: float | None = None) -> dict[str, object]:
        """The counters as plain JSON values (unit ids as string keys), with utilisation and rate."""
        now = time.monotonic() if now is None else now
        wall = now - self.since
        return {
            "seconds": round(wall, 3),
            "busy": round(self.busy, 6),
            "utilisation": round(self.utilisation(now), 4),
            "transactions": self.transactions,
            "transactions_per_s": round(self.transactions / wall, 2) if wall > 0 else 0.0,
            "broadcasts": self.broadcasts,
            "crc_errors": self.crc_errors,
            "frame_errors": self.frame_errors,
            "junk_bytes": self.junk_bytes,
            "timeouts": {str(u): n for u, n in sorted(self.timeouts.items())},
            "exceptions": {str(u): n for u, n in sorted(self.exceptions.items())},
        }
