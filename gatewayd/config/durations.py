"""Durations in the map: a number with a unit (us, ms, s, min, h), always positive, as float seconds."""

from __future__ import annotations

import re
from decimal import Decimal
from fractions import Fraction

from gatewayd.hints import Invalid

UNITS: dict[str, Fraction] = {
    "us": Fraction(1, 1_000_000),
    "ms": Fraction(1, 1000),
    "s": Fraction(1),
    "min": Fraction(60),
    "h": Fraction(3600),
}
_ALIASES = {"µs": "us", "μs": "us"}
_FORM = re.compile(r"\s*(?P<sign>[-+]?)(?P<num>\d+(?:\.\d*)?|\.\d+)\s*(?P<unit>[^\s\d.]*)\s*")


def parse_duration(value: object) -> float:
    """Seconds for a duration such as `100ms` or `1.5s`; raises Invalid (with a hint) for anything else.

    A bare number is refused rather than guessed at: `poll: 100` could mean 100 ms or 100 s.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise Invalid("expected a duration such as 100ms or 1.5s")
    if not isinstance(value, str):
        text = str(value)
        raise Invalid(f"duration {text} has no unit", f"write {text}{'ms' if isinstance(value, int) else 's'}")
    match = _FORM.fullmatch(value)
    if match is None:
        raise Invalid(f"'{value}' is not a duration", "write a number and a unit: us, ms, s, min or h")
    unit = _ALIASES.get(match["unit"], match["unit"])
    if not unit:
        raise Invalid(f"duration {value.strip()} has no unit", f"write {match['num']}ms")
    if unit not in UNITS:
        hint = "write min for minutes or ms for milliseconds" if unit == "m" else "units: us, ms, s, min, h"
        raise Invalid(f"unknown unit '{unit}' in duration '{value.strip()}'", hint)
    seconds = Fraction(match["num"]) * UNITS[unit]
    if match["sign"] == "-" or seconds == 0:
        raise Invalid(f"duration {value.strip()} must be positive")
    return float(seconds)


def duration(seconds: float) -> str:
    """Duration text that parses back to exactly `seconds`: s from 1s, ms from 1ms, else us."""
    exact = Decimal(repr(seconds))
    if exact >= 1:
        unit, factor = "s", 1
    elif exact >= Decimal("0.001"):
        unit, factor = "ms", 1000
    else:
        unit, factor = "us", 1_000_000
    text = f"{format((exact * factor).normalize(), 'f')}{unit}"
    return text if parse_duration(text) == seconds else f"{format(exact, 'f')}s"
