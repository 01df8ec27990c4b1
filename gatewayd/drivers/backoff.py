"""Reconnect delays: capped exponential backoff with jitter, pure (no clock, no sleeping)."""

from __future__ import annotations

import random


class Backoff:
    """The delay before each reconnect attempt of one link; `reset()` once the link works again.

    Attempt n (from 0) waits a uniformly random time between `minimum` and min(`maximum`,
    `minimum` * 2**n): jitter over the whole window ("full jitter") so that links which failed together do
    not retry together, never shorter than `minimum` so a dead peer is not hammered. Pass a seeded `rng`
    for reproducible delays; the caller does the waiting.
    """

    def __init__(self, minimum: float, maximum: float, rng: random.Random | None = None) -> None:
        if not 0 < minimum <= maximum:
            raise ValueError(f"backoff needs 0 < min <= max, got min={minimum} max={maximum}")
        self._minimum = minimum
        self._maximum = maximum
        self._rng = rng if rng is not None else random.Random()
        self._attempt = 0

    @property
    def attempts(self) -> int:
        """Delays handed out since the last reset (the number of failed attempts so far)."""
        return self._attempt

    def ceiling(self) -> float:
        """The longest delay the next `next_delay()` can return."""
        # Cap the exponent: 2**1100 overflows a float, and the cap is reached long before.
        return min(self._maximum, self._minimum * 2.0 ** min(self._attempt, 1000))

    def next_delay(self) -> float:
        """Seconds to wait before the next attempt; each call widens the window until it reaches the cap."""
        delay = self._rng.uniform(self._minimum, self.ceiling())
        self._attempt += 1
        return delay

    def reset(self) -> None:
        """The link is up: the next failure starts again from the minimum."""
        self._attempt = 0
