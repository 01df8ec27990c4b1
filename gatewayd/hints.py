"""Did-you-mean hints, and the exception the pure parsers (durations, type names) raise."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class Invalid(Exception):
    """A value that cannot be parsed; the caller turns it into a located Problem."""

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint


def did_you_mean(word: str, candidates: Iterable[str]) -> str | None:
    """`did you mean X?` for the closest candidate (case mistakes first), or None when nothing is close."""
    names = list(candidates)
    folded = {name.casefold(): name for name in names}
    if word.casefold() in folded:
        return f"did you mean {folded[word.casefold()]}?"
    for probe in (word, word.upper(), word.lower()):
        close = difflib.get_close_matches(probe, names, n=1, cutoff=0.6)
        if close:
            return f"did you mean {close[0]}?"
    return None
