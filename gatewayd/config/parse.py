"""The whole map — gateway settings, buses, devices and their segments — into one validated Config."""

from __future__ import annotations

import re
from collections.abc import Collection, Mapping
from pathlib import Path

from gatewayd.config.checks import Sites, check_all
from gatewayd.config.devices import parse_device
from gatewayd.config.hints import did_you_mean
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_duration,
    get_int,
    get_map,
    get_str,
    join,
    value_of,
)
from gatewayd.config.structs import StructTable
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode, compose
from gatewayd.errors import Problem
from gatewayd.model import Bus, Config, Device, GatewaySettings, ModbusTcpBus, ShmSettings, StructType

TOP_KEYS = ("gateway", "types", "buses", "devices")
EXTENSION_PREFIX = "x-"  # top-level keys the parser ignores: a place for YAML anchors (`x-defaults: &d`)
GATEWAY_KEYS = ("shm", "control_socket")
SHM_KEYS = ("mode", "group", "lock_timeout")
BUS_KINDS = ("modbus_tcp",)
MODBUS_TCP_KEYS = ("kind", "host", "port", "timeout", "backoff")
_MODE = re.compile(r"[0-7]{3,4}")


def parse_map(text: str, file: str) -> tuple[Config | None, list[Problem]]:
    """The Config of a map's text (None if any error) and every problem, errors and warnings, in file order."""
    report = Report(file)
    root, problems = compose(text, file)
    report.problems.extend(problems)
    if root is None:
        if not problems:
            report.error(ScalarNode(1, 1, None, ""), "", "the map is empty", "it needs buses: and devices:")
        return None, report.in_file_order()
    top = as_map(report, root, "")
    if top is None:
        return None, report.in_file_order()
    extensions = [e.name for e in top.entries if e.name.startswith(EXTENSION_PREFIX)]
    check_keys(report, top, "", (*TOP_KEYS, *extensions))
    gateway = _gateway(report, top)
    structs = StructTable(report, get_map(report, top, "types", ""))
    buses, bus_names = _buses(report, top)
    sites = Sites()
    devices = _devices(report, top, bus_names, structs, sites)
    types = structs.all()
    check_all(report, sites, structs)
    if report.has_errors:
        return None, report.in_file_order()
    return Config(Path(file), gateway, buses, devices, types), report.in_file_order()


def _gateway(report: Report, top: MapNode) -> GatewaySettings:
    node = get_map(report, top, "gateway", "")
    if node is None:
        return GatewaySettings()
    check_keys(report, node, "gateway", GATEWAY_KEYS)
    socket = get_str(report, node, "control_socket", "gateway")
    return GatewaySettings(_shm(report, node), socket or GatewaySettings().control_socket)


def _shm(report: Report, gateway: MapNode) -> ShmSettings:
    path = "gateway.shm"
    node = get_map(report, gateway, "shm", "gateway")
    if node is None:
        return ShmSettings()
    check_keys(report, node, path, SHM_KEYS)
    mode = _mode(report, node, path)
    group = get_str(report, node, "group", path)
    lock_timeout = get_duration(report, node, "lock_timeout", path)
    default = ShmSettings()
    return ShmSettings(default.mode if mode is None else mode, group, lock_timeout or default.lock_timeout)


def _mode(report: Report, node: MapNode, path: str) -> int | None:
    """Permission bits from quoted octal text: unquoted 0660 is YAML's integer 432, so it is refused."""
    value = value_of(report, node, "mode", path)
    if value is None:
        return None
    path = join(path, "mode")
    if not (isinstance(value, ScalarNode) and isinstance(value.value, str)):
        text = value.text if isinstance(value, ScalarNode) else ""
        hint = f'write "{text}"' if _MODE.fullmatch(text) else 'write e.g. "0660"'
        report.error(value, path, "mode must be quoted octal text", hint)
        return None
    if _MODE.fullmatch(value.value) is None:
        report.error(value, path, f"mode '{value.value}' is not an octal mode", 'write e.g. "0660"')
        return None
    mode = int(value.value, 8)
    if mode > 0o777:
        report.error(value, path, f"mode {value.value} is out of range 0000..0777")
        return None
    if mode & 0o600 != 0o600:
        report.error(value, path, f"mode {value.value} does not let gatewayd (the owner) read and write")
        return None
    return mode


def _buses(report: Report, top: MapNode) -> tuple[tuple[Bus, ...], set[str]]:
    """The valid buses, and every declared bus name (so a broken bus is not also an 'unknown bus')."""
    node = get_map(report, top, "buses", "", required=True)
    buses: list[Bus] = []
    names: set[str] = set()
    for entry in node.entries if node is not None else ():
        path = join("buses", entry.name)
        names.add(entry.name)
        named = check_name(report, entry.key, path, "bus")
        bus = _bus(report, entry.name, entry.value, path)
        if bus is not None and named:
            buses.append(bus)
    return tuple(buses), names


def _bus(report: Report, name: str, node: Node, path: str) -> Bus | None:
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    kind = get_str(report, mapping, "kind", path, required=True)
    if kind is None:
        return None
    if kind not in BUS_KINDS:
        at = value_of(report, mapping, "kind", path) or mapping
        message = f"unknown bus kind '{kind}'; known kinds: {', '.join(BUS_KINDS)}"
        report.error(at, join(path, "kind"), message, did_you_mean(kind, BUS_KINDS))
        return None
    check_keys(report, mapping, path, MODBUS_TCP_KEYS)
    host = get_str(report, mapping, "host", path, required=True)
    port = get_int(report, mapping, "port", path, 1, 65535)
    timeout = get_duration(report, mapping, "timeout", path)
    backoff = _backoff(report, mapping, path)
    if host is None or backoff is None:
        return None
    default = ModbusTcpBus(name, host)
    return ModbusTcpBus(
        name,
        host,
        default.port if port is None else port,
        timeout or default.timeout,
        backoff[0] or default.backoff_min,
        backoff[1] or default.backoff_max,
    )


def _backoff(report: Report, bus: MapNode, path: str) -> tuple[float | None, float | None] | None:
    """(min, max) reconnect backoff as given (None: default); None when min > max."""
    node = get_map(report, bus, "backoff", path)
    if node is None:
        return None, None
    path = join(path, "backoff")
    check_keys(report, node, path, ("min", "max"))
    lo = get_duration(report, node, "min", path)
    hi = get_duration(report, node, "max", path)
    default = ModbusTcpBus("", "")
    if (lo or default.backoff_min) > (hi or default.backoff_max):
        lo_node, hi_node = value_of(report, node, "min", path), value_of(report, node, "max", path)
        lo_text = lo_node.text if isinstance(lo_node, ScalarNode) else "100ms (the default)"
        hi_text = hi_node.text if isinstance(hi_node, ScalarNode) else "10s (the default)"
        report.error(hi_node or lo_node or node, path, f"backoff min {lo_text} is greater than max {hi_text}")
        return None
    return lo, hi


def _devices(
    report: Report, top: MapNode, bus_names: Collection[str], structs: Mapping[str, StructType], sites: Sites
) -> tuple[Device, ...]:
    node = get_map(report, top, "devices", "", required=True)
    if node is None:
        return ()
    if not node.entries:
        report.error(node, "devices", "a map needs at least one device")
    devices: list[Device] = []
    for entry in node.entries:
        path = join("devices", entry.name)
        named = check_name(report, entry.key, path, "device")
        device = parse_device(report, entry.name, entry.value, path, bus_names, structs, sites)
        if device is not None and named:
            devices.append(device)
    return tuple(devices)
