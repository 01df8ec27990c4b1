"""Typed, bounded reads of YAML mapping values, each failure recorded as a located Problem.

Every getter returns None when the key is absent, null, or wrong (having recorded why), so a parser carries on
and reports every mistake in one pass. An explicit `null` counts as "not given" for optional keys.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from typing import TypeVar

from gatewayd.config.durations import parse_duration
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode, SeqNode
from gatewayd.errors import Problem
from gatewayd.hints import Invalid, did_you_mean

E = TypeVar("E", bound=enum.Enum)


class Report:
    """The problems found in one map (and in the profiles its devices use), errors and warnings alike.

    A problem is located in the file of the node it is about (a node read from a profile names the profile);
    `in_file_order` sorts by each problem's order key, its position unless `add` was given another.
    """

    def __init__(self, file: str) -> None:
        self.file = file
        self._found: list[tuple[tuple[int, ...], Problem]] = []

    @property
    def problems(self) -> list[Problem]:
        """Every problem recorded, in the order found."""
        return [p for _, p in self._found]

    def add(self, problem: Problem, order: tuple[int, ...] | None = None) -> None:
        """Record a problem built elsewhere (YAML reading, a profile); `order` defaults to its position."""
        self._found.append((order or (problem.line, problem.column), problem))

    def record(self, at: Node, path: str, message: str, hint: str | None, warning: bool) -> None:
        """Record a problem located at a node (its first character); error and warn call this."""
        self.add(Problem(at.file or self.file, at.line, at.column, path, message, hint, warning))

    def error(self, at: Node, path: str, message: str, hint: str | None = None) -> None:
        """Record an error located at a node (its first character)."""
        self.record(at, path, message, hint, False)

    def warn(self, at: Node, path: str, message: str, hint: str | None = None) -> None:
        """Record a warning: shown by validate, never fatal."""
        self.record(at, path, message, hint, True)

    def invalid(self, at: Node, path: str, exc: Invalid) -> None:
        """Record an error raised by a pure parser (durations, type names)."""
        self.error(at, path, exc.message, exc.hint)

    def where(self, at: Node) -> str:
        """A node's position as another message names it: `LINE:COL` in this file, `FILE:LINE:COL` elsewhere."""
        file = at.file or self.file
        return f"{at.line}:{at.column}" if file == self.file else f"{file}:{at.line}:{at.column}"

    @property
    def has_errors(self) -> bool:
        """True if any problem is an error (then no Config is built)."""
        return any(not p.warning for _, p in self._found)

    def in_file_order(self) -> list[Problem]:
        """Every problem sorted by its order key; problems with equal keys keep the order found."""
        return [p for _, p in sorted(self._found, key=lambda found: found[0])]


def join(path: str, key: str) -> str:
    """The dotted key path of `key` under `path`."""
    return f"{path}.{key}" if path else key


def describe(node: Node) -> str:
    """What a node is, for `expected X, got Y` messages."""
    if isinstance(node, MapNode):
        return "a mapping"
    if isinstance(node, SeqNode):
        return "a list"
    value = node.value
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"{node.text} (a boolean)"
    if isinstance(value, int | float):
        return f"the number {node.text}"
    if isinstance(value, str):
        return f"the text '{value}'"
    return f"'{node.text}' ({type(value).__name__})"


def is_null(node: Node) -> bool:
    """True for an explicit YAML null (`~`, `null`, or nothing after the colon)."""
    return isinstance(node, ScalarNode) and node.value is None


def check_keys(
    report: Report,
    node: MapNode,
    path: str,
    allowed: Sequence[str],
    elsewhere: Mapping[str, str] | None = None,
    ignore_prefix: str = "",
) -> None:
    """Unknown keys are errors at the key (with a did-you-mean); `elsewhere` keys say why they are misplaced.

    `ignore_prefix` names keys that are allowed without being listed (the map's `x-` extension keys): a map
    with many of them is then still checked in linear time, and they are never offered as a did-you-mean.
    """
    misplaced = elsewhere or {}
    known = frozenset(allowed)
    for entry in node.entries:
        if entry.name in known or (ignore_prefix and entry.name.startswith(ignore_prefix)):
            continue
        if entry.name in misplaced:
            report.error(entry.key, join(path, entry.name), misplaced[entry.name])
            continue
        hint = did_you_mean(entry.name, (*allowed, *misplaced))
        report.error(entry.key, join(path, entry.name), f"unknown key '{entry.name}'", hint)


def value_of(report: Report, node: MapNode, key: str, path: str, required: bool = False) -> Node | None:
    """The key's value node; None if absent or null (an error at the parent mapping when required)."""
    entry = node.entry(key)
    if entry is None:
        if required:
            report.error(node, path, f"missing required key '{key}'")
        return None
    if is_null(entry.value):
        if required:
            report.error(entry.value, join(path, key), f"'{key}' is required; got null")
        return None
    return entry.value


def as_map(report: Report, node: Node, path: str) -> MapNode | None:
    """The node if it is a mapping; else None, recorded as a type error."""
    if isinstance(node, MapNode):
        return node
    report.error(node, path, f"expected a mapping, got {describe(node)}")
    return None


def get_map(report: Report, node: MapNode, key: str, path: str, required: bool = False) -> MapNode | None:
    """The key's mapping value (see value_of for absent, null and required)."""
    value = value_of(report, node, key, path, required)
    return None if value is None else as_map(report, value, join(path, key))


def get_str(report: Report, node: MapNode, key: str, path: str, required: bool = False) -> str | None:
    """The key's non-empty text value."""
    value = value_of(report, node, key, path, required)
    if value is None:
        return None
    if isinstance(value, ScalarNode) and isinstance(value.value, str) and value.value:
        return value.value
    got = "empty text" if isinstance(value, ScalarNode) and value.value == "" else describe(value)
    report.error(value, join(path, key), f"expected text, got {got}")
    return None


def scalar_int(report: Report, value: Node, path: str, label: str, lo: int, hi: int | None) -> int | None:
    """An integer within lo..hi (hi None: unbounded) from a node."""
    if not (isinstance(value, ScalarNode) and isinstance(value.value, int) and not isinstance(value.value, bool)):
        report.error(value, path, f"expected an integer, got {describe(value)}")
        return None
    number = value.value
    if number < lo or (hi is not None and number > hi):
        bounds = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        report.error(value, path, f"{label} {number} is out of range {bounds}")
        return None
    return number


def get_int(
    report: Report, node: MapNode, key: str, path: str, lo: int, hi: int | None, required: bool = False
) -> int | None:
    """The key's integer value within lo..hi; out of range is an error stating value and bounds."""
    value = value_of(report, node, key, path, required)
    return None if value is None else scalar_int(report, value, join(path, key), key, lo, hi)


def scalar_number(report: Report, value: Node, path: str) -> int | float | None:
    """A finite int or float (booleans are not numbers here)."""
    number = value.value if isinstance(value, ScalarNode) else None
    if isinstance(number, int | float) and not isinstance(number, bool):
        if isinstance(number, float) and not math.isfinite(number):
            report.error(value, path, f"{describe(value)} is not a finite number")
            return None
        return number
    report.error(value, path, f"expected a number, got {describe(value)}")
    return None


def get_number(report: Report, node: MapNode, key: str, path: str) -> int | float | None:
    """The key's finite number value (int or float)."""
    value = value_of(report, node, key, path)
    return None if value is None else scalar_number(report, value, join(path, key))


def get_bool(report: Report, node: MapNode, key: str, path: str) -> bool | None:
    """The key's boolean value (YAML 1.1: true/false/yes/no/on/off)."""
    value = value_of(report, node, key, path)
    if value is None:
        return None
    if isinstance(value, ScalarNode) and isinstance(value.value, bool):
        return value.value
    report.error(value, join(path, key), f"expected true or false, got {describe(value)}")
    return None


def get_duration(report: Report, node: MapNode, key: str, path: str, required: bool = False) -> float | None:
    """Seconds from a duration with a unit (`100ms`); bare numbers are refused with a hint."""
    value = value_of(report, node, key, path, required)
    if value is None:
        return None
    raw = value.value if isinstance(value, ScalarNode) else None
    if raw is None or isinstance(raw, bool):
        report.error(value, join(path, key), f"expected a duration such as 100ms, got {describe(value)}")
        return None
    try:
        return parse_duration(raw)
    except Invalid as exc:
        report.invalid(value, join(path, key), exc)
        return None


def get_choice(
    report: Report, node: MapNode, key: str, path: str, choices: type[E], required: bool = False
) -> E | None:
    """One of an enum's values, written as its value (`to_ros`, `clamp`, ...)."""
    value = value_of(report, node, key, path, required)
    if value is None:
        return None
    names = [c.value for c in choices]
    if isinstance(value, ScalarNode) and isinstance(value.value, str):
        for choice in choices:
            if choice.value == value.value:
                return choice
        report.error(
            value,
            join(path, key),
            f"{key} '{value.value}' is not one of {', '.join(names)}",
            did_you_mean(value.value, names),
        )
        return None
    report.error(value, join(path, key), f"expected one of {', '.join(names)}, got {describe(value)}")
    return None
