"""Which names the map may give buses, devices, segments, fields and types (they all end up in C)."""

from __future__ import annotations

import re

from gatewayd.config.reading import Report
from gatewayd.config.yamlmarks import ScalarNode

# Segment names become the shm object name, the semaphore name (sem.<name>), the C struct name and the ROS
# topic name; the sidecar is <name>.meta. 200 characters leave room for "sem." and ".meta" under NAME_MAX.
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,199}")

# C11 and C++20 keywords: robin_bridge compiles the generated header as C++, the C codegen as C.
KEYWORDS = frozenset(
    """
    auto break case char const continue default do double else enum extern float for goto if inline int long
    register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while
    _Alignas _Alignof _Atomic _Bool _Complex _Generic _Imaginary _Noreturn _Static_assert _Thread_local
    alignas alignof and and_eq asm bitand bitor bool catch char8_t char16_t char32_t class compl concept consteval
    constexpr constinit const_cast co_await co_return co_yield decltype delete dynamic_cast explicit export false
    friend mutable namespace new noexcept not not_eq nullptr operator or or_eq private protected public
    reinterpret_cast requires static_assert static_cast template this thread_local throw true try typeid typename
    using virtual wchar_t xor xor_eq
    """.split()  # noqa: SIM905 -- a keyword list reads best as the words themselves
)

_WHY = {
    "segment": "segment names become shm, semaphore, C struct and ROS topic names",
    "device": "device names appear in generated C and in gatewayctl commands",
    "bus": "bus names appear in generated C and in gatewayctl commands",
    "field": "field names become C struct members and ROS message fields",
    "member": "member names become C struct members and ROS message fields",
    "type": "type names become C struct names and ROS message names",
    "parameter": "parameter names are keys of the devices that use the profile",
}


def check_name(report: Report, key: ScalarNode, path: str, what: str) -> bool:
    """True if `key` may name a `what` (segment, device, bus, field, member, type, parameter); else records why
    not."""
    name = key.text
    rule = "letters, digits and _, not starting with a digit, at most 200 characters"
    if IDENTIFIER.fullmatch(name) is None:
        report.error(key, path, f"{what} name '{name}' is not a C identifier", f"{_WHY[what]}: {rule}")
        return False
    if name in KEYWORDS:
        report.error(key, path, f"{what} name '{name}' is a C or C++ keyword", _WHY[what])
        return False
    if what == "segment" and not name[0].isalpha():
        report.warn(key, path, f"segment name '{name}' does not start with a letter", "ROS 1 topic names must")
    return True
