"""Profile parameters: typed declarations with defaults, the values devices give, and `${name}` substitution.

A profile declares `parameters: {NAME: {type, default, unit, min, max, description}}`; a device using the
profile sets `NAME: value` among its own keys. Wherever a value in the profile is exactly `${NAME}` (quoted
inside a flow mapping: `{max: "${max_field}"}`), the device's value — or the default — takes its place, as
the YAML value it was written as. Nothing is evaluated: no arithmetic, no references inside longer text.
A parameter without `default` must be set by every device; `default: null` makes it optional, and a
reference to an unset optional parameter is a null, which counts as the key not being given.
"""

from __future__ import annotations

import math
import re
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass

from gatewayd.config.durations import parse_duration
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    describe,
    get_map,
    get_str,
    is_null,
    join,
    scalar_number,
    value_of,
)
from gatewayd.config.yamlmarks import Entry, MapNode, Node, ScalarNode, SeqNode
from gatewayd.hints import Invalid, did_you_mean
from gatewayd.model import Prim

PARAM_KEYS = ("type", "default", "unit", "min", "max", "description")
PARAM_TYPES: tuple[str, ...] = (*(p.value for p in Prim), "STRING", "DURATION")
_REFERENCE = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)\}")
_NUMERIC = frozenset(p.value for p in Prim if p is not Prim.BOOL)


@dataclass(frozen=True, slots=True)
class Parameter:
    """A setting a profile takes from each device that uses it (a wheel radius, a watchdog timeout).

    `default` is the node of the declared default; None when the device must set the parameter (a null
    node: optional, unset). `type` is an IEC elementary type name, STRING (text) or DURATION (`500ms`).
    """

    name: str
    type: str
    default: Node | None
    unit: str | None = None
    minimum: int | float | None = None
    maximum: int | float | None = None
    description: str | None = None

    @property
    def required(self) -> bool:
        """True if every device using the profile must set it."""
        return self.default is None

    def shown(self) -> str:
        """`NAME TYPE = DEFAULT UNIT`, as `gatewayctl profiles` lists it."""
        if self.default is None:
            value = " (required)"
        elif is_null(self.default):
            value = " (optional)"
        else:
            value = f" = {self.default.text}" if isinstance(self.default, ScalarNode) else ""
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} {self.type}{value}{unit}"


def parse_parameters(report: Report, root: MapNode, reserved: Collection[str]) -> dict[str, Parameter]:
    """The declarations under a profile's `parameters:`; names in `reserved` (device keys) are refused."""
    node = get_map(report, root, "parameters", "")
    found: dict[str, Parameter] = {}
    for entry in node.entries if node is not None else ():
        path = join("parameters", entry.name)
        if entry.name in reserved:
            message = f"parameter name '{entry.name}' is a device key"
            report.error(entry.key, path, message, "parameters are set among the device's own keys")
            continue
        if not check_name(report, entry.key, path, "parameter"):
            continue
        parameter = _declaration(report, entry, path)
        if parameter is not None:
            found[entry.name] = parameter
    return found


def _declaration(report: Report, entry: Entry, path: str) -> Parameter | None:
    mapping = as_map(report, entry.value, path)
    if mapping is None:
        return None
    check_keys(report, mapping, path, PARAM_KEYS)
    kind = get_str(report, mapping, "type", path, required=True)
    unit = get_str(report, mapping, "unit", path)
    description = get_str(report, mapping, "description", path)
    if kind is not None and kind not in PARAM_TYPES:
        at = value_of(report, mapping, "type", path) or mapping
        message = f"unknown parameter type '{kind}'; known: {', '.join(PARAM_TYPES)}"
        report.error(at, join(path, "type"), message, did_you_mean(kind, PARAM_TYPES))
        return None
    if kind is None:
        return None
    (lo_ok, lo), (hi_ok, hi) = (_bound(report, mapping, path, key, kind) for key in ("min", "max"))
    if not (lo_ok and hi_ok):
        return None
    default_entry = mapping.entry("default")
    parameter = Parameter(entry.name, kind, default_entry.value if default_entry else None, unit, lo, hi, description)
    given = default_entry is not None and not is_null(default_entry.value)
    if given and default_entry and not check_value(report, parameter, default_entry.value, join(path, "default")):
        return None
    return parameter


def _bound(report: Report, mapping: MapNode, path: str, key: str, kind: str) -> tuple[bool, int | float | None]:
    """(True, a declared `min`/`max` or None if absent), or (False, None) when it is wrong (recorded)."""
    node = value_of(report, mapping, key, path)
    if node is None:
        return True, None
    if kind not in _NUMERIC:
        report.error(node, join(path, key), f"{key} applies to numeric parameters, not {kind}")
        return False, None
    number = scalar_number(report, node, join(path, key))
    return number is not None, number


def check_value(report: Report, parameter: Parameter, node: Node, path: str) -> bool:
    """True if the node is a value of the parameter's type within its bounds; else records why not."""
    raw = node.value if isinstance(node, ScalarNode) else None
    kind = parameter.type
    if kind == "BOOL":
        ok = isinstance(raw, bool)
        expected = "true or false"
    elif kind in ("STRING", "DURATION"):
        ok = isinstance(raw, str) and bool(raw)
        expected = "text" if kind == "STRING" else "a duration such as 500ms"
    elif Prim(kind).is_float:
        ok = isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw)
        expected = "a number"
    else:
        ok = isinstance(raw, int) and not isinstance(raw, bool)
        expected = "an integer"
    if not ok:
        report.error(node, path, f"parameter {parameter.name} is {kind}: expected {expected}, got {describe(node)}")
        return False
    if kind == "DURATION":
        try:
            parse_duration(raw)
        except Invalid as exc:
            report.invalid(node, path, exc)
            return False
        return True
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        return _in_range(report, parameter, node, path, raw)
    return True


def _in_range(report: Report, parameter: Parameter, node: Node, path: str, number: int | float) -> bool:
    lo, hi = parameter.minimum, parameter.maximum
    if not Prim(parameter.type).is_float:
        type_lo, type_hi = Prim(parameter.type).int_range
        lo = type_lo if lo is None else max(lo, type_lo)
        hi = type_hi if hi is None else min(hi, type_hi)
    if (lo is not None and number < lo) or (hi is not None and number > hi):
        shown = f"{'-inf' if lo is None else _show(lo)}..{'inf' if hi is None else _show(hi)}"
        report.error(node, path, f"{parameter.name} {_show(number)} is out of range {shown}")
        return False
    return True


def _show(number: int | float) -> str:
    return str(number) if isinstance(number, int) else f"{number:g}"


def substitute(report: Report, node: Node, values: Mapping[str, Node | None], path: str) -> Node:
    """A copy of the tree with every `${NAME}` value replaced by the parameter's value node (placed where the
    reference is, so later problems point at it); an unset optional parameter becomes a null."""
    if isinstance(node, MapNode):
        entries = tuple(
            Entry(e.key, substitute(report, e.value, values, join(path, e.name))) for e in node.entries
        )
        return MapNode(node.line, node.column, entries, node.file)
    if isinstance(node, SeqNode):
        items = tuple(substitute(report, item, values, f"{path}[{i}]") for i, item in enumerate(node.items))
        return SeqNode(node.line, node.column, items, node.file)
    if not (isinstance(node, ScalarNode) and isinstance(node.value, str) and "${" in node.value):
        return node
    match = _REFERENCE.fullmatch(node.value)
    null = ScalarNode(node.line, node.column, None, "", node.file)
    if match is None:
        report.error(node, path, f"'{node.value}': a parameter reference must be the whole value, as '${{name}}'")
        return null
    name = match["name"]
    if name not in values:
        hint = did_you_mean(name, values) or (
            f"parameters: {', '.join(values)}" if values else "declare it under parameters:"
        )
        report.error(node, path, f"unknown parameter '{name}'", hint)
        return null
    value = values[name]
    if value is None or not isinstance(value, ScalarNode):
        return null
    return ScalarNode(node.line, node.column, value.value, value.text, node.file)


def references(node: Node, path: str) -> Iterator[tuple[ScalarNode, str]]:
    """Every scalar under `node` that uses `${...}`, with its path (for places where parameters are not
    allowed)."""
    if isinstance(node, MapNode):
        for entry in node.entries:
            yield from references(entry.value, join(path, entry.name))
    elif isinstance(node, SeqNode):
        for i, item in enumerate(node.items):
            yield from references(item, f"{path}[{i}]")
    elif isinstance(node.value, str) and "${" in node.value:
        yield node, path
