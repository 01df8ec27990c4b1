"""C type names in the map (IEC 61131-3 spelling, upper case) to model types."""

from __future__ import annotations

import re
from collections.abc import Mapping

from gatewayd.hints import Invalid, did_you_mean
from gatewayd.model import Array, CType, Prim, Scalar, String, StructType, Time

MAX_STRING = 1024
MAX_ARRAY = 65536
DEFAULT_STRING = 80

# Words that are types without being a Prim; a declared struct may not take any of these names.
BUILTIN_NAMES: tuple[str, ...] = (*(p.value for p in Prim), "STRING", "TIME", "DURATION", "ARRAY")

_STRING = re.compile(r"STRING\s*\[\s*(?P<n>-?\d+)\s*\]")
_STRING_PARENS = re.compile(r"STRING\s*\(\s*(?P<n>\d+)\s*\)")
_ARRAY = re.compile(r"ARRAY\s*\[(?P<dims>[^\]]*)\]\s*OF\s+(?P<element>.+)", re.DOTALL)
_RANGE = re.compile(r"\s*(?P<low>[-+]?\d+)\s*\.\.\s*(?P<high>[-+]?\d+)\s*")


def parse_type(text: str, structs: Mapping[str, StructType]) -> CType:
    """The type a name denotes; `structs` resolves names declared under `types:`. Raises Invalid."""
    name = text.strip()
    if name in Prim.__members__:
        return Scalar(Prim[name])
    if name in ("TIME", "DURATION"):
        return Time()
    if name in structs:
        return structs[name]
    if name.startswith("STRING"):
        return _string(name)
    if name.startswith("ARRAY"):
        return _array(name, structs)
    raise Invalid(f"unknown type '{name}'", _unknown_hint(name, structs))


def _unknown_hint(name: str, structs: Mapping[str, StructType]) -> str | None:
    upper = name.upper()
    if upper != name and (upper.startswith(("STRING", "ARRAY")) or " OF " in upper):
        try:
            parse_type(upper, structs)
        except Invalid:
            pass
        else:
            return f"did you mean {upper}?"
    return did_you_mean(name, (*BUILTIN_NAMES, *structs))


def _string(name: str) -> String:
    if name == "STRING":
        return String(DEFAULT_STRING)
    match = _STRING.fullmatch(name)
    if match is None:
        parens = _STRING_PARENS.fullmatch(name)
        hint = f"write STRING[{parens['n']}]" if parens else "write STRING or STRING[n]"
        raise Invalid(f"unknown type '{name}'", hint)
    length = int(match["n"])
    if not 1 <= length <= MAX_STRING:
        raise Invalid(f"STRING length {length} is out of range 1..{MAX_STRING}")
    return String(length)


def _array(name: str, structs: Mapping[str, StructType]) -> Array:
    match = _ARRAY.fullmatch(name)
    if match is None:
        raise Invalid(f"unknown type '{name}'", "write ARRAY[0..9] OF REAL")
    dims = match["dims"]
    if "," in dims:
        raise Invalid(f"'{name}' is multidimensional; ROBIN does not support multidimensional arrays")
    bounds = _RANGE.fullmatch(dims)
    if bounds is None:
        raise Invalid(f"array bounds '[{dims}]' are not low..high", "write ARRAY[0..9] OF REAL")
    low, high = int(bounds["low"]), int(bounds["high"])
    if high < low:
        raise Invalid(f"array bounds {low}..{high} are empty (high < low)")
    if high - low + 1 > MAX_ARRAY:
        raise Invalid(f"array of {high - low + 1} elements is out of range 1..{MAX_ARRAY}")
    element = parse_type(match["element"], structs)
    if isinstance(element, Array):
        raise Invalid(
            f"'{name}' is an array of arrays; ROBIN does not support multidimensional arrays",
            "flatten it to one ARRAY",
        )
    return Array(element, low, high)
