"""The whole map — gateway settings, buses, devices (explicit or from profiles) and their segments, the zenoh and
metrics sections — into one validated Config."""

from __future__ import annotations

import re
from pathlib import Path

from gatewayd import protocols
from gatewayd.config.buses import MODBUS_TCP_KEYS, parse_buses
from gatewayd.config.checks import Sites, check_all, check_bus_load, check_topics
from gatewayd.config.devices import parse_device
from gatewayd.config.expand import Profiles
from gatewayd.config.metrics import parse_metrics
from gatewayd.config.names import check_name
from gatewayd.config.profiles import ProfileLibrary
from gatewayd.config.protocol_devices import Context, bus_kind_of, parse_protocol_device
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_bool,
    get_duration,
    get_map,
    get_str,
    join,
    value_of,
)
from gatewayd.config.structs import StructTable
from gatewayd.config.yamlmarks import MapNode, ScalarNode, compose
from gatewayd.config.zenoh import parse_zenoh
from gatewayd.errors import Problem
from gatewayd.model import Config, Device, GatewaySettings, HealthSettings, ShmSettings

__all__ = [
    "EXTENSION_PREFIX", "GATEWAY_KEYS", "HEALTH_KEYS", "MODBUS_TCP_KEYS", "SHM_KEYS", "TOP_KEYS",
    "parse_map",
]

TOP_KEYS = ("gateway", "types", "buses", "devices", "zenoh", "metrics")
EXTENSION_PREFIX = "x-"  # top-level keys the parser ignores: a place for YAML anchors (`x-defaults: &d`)
GATEWAY_KEYS = ("shm", "control_socket", "health")
SHM_KEYS = ("mode", "group", "lock_timeout")
HEALTH_KEYS = ("enabled", "segment", "period")
_MODE = re.compile(r"[0-7]{3,4}")


def parse_map(text: str, file: str, library: ProfileLibrary | None = None) -> tuple[Config | None, list[Problem]]:
    """The Config of a map's text (None if any error) and every problem, errors and warnings, in file order.

    Profiles come from `library`, by default `profiles.d/` next to `file` and then the shipped ones.
    """
    report = Report(file)
    root, problems = compose(text, file)
    for problem in problems:
        report.add(problem)
    if root is None:
        if not problems:
            report.error(ScalarNode(1, 1, None, ""), "", "the map is empty", "it needs buses: and devices:")
        return None, report.in_file_order()
    top = as_map(report, root, "")
    if top is None:
        return None, report.in_file_order()
    check_keys(report, top, "", TOP_KEYS, ignore_prefix=EXTENSION_PREFIX)
    gateway = _gateway(report, top)
    structs = StructTable(report, get_map(report, top, "types", ""))
    buses = parse_buses(report, top)
    sites = Sites()
    profiles = Profiles(library or ProfileLibrary.for_map(file), buses.kinds, structs, sites)
    devices_node = get_map(report, top, "devices", "", required=True)
    profiles.declare_types(report, devices_node)
    context = Context(Path(file).parent, structs.view(""), sites, buses.kinds, {b.name: b for b in buses.buses})
    devices = _devices(report, devices_node, structs, sites, profiles, context)
    types = structs.all()
    zenoh = parse_zenoh(report, top)
    metrics = parse_metrics(report, top)
    check_all(report, sites, structs)
    check_topics(report, sites, devices)
    _check_health_name(report, top, gateway.health, devices)
    check_bus_load(report, buses.buses, buses.nodes, devices)
    if report.has_errors:
        return None, report.in_file_order()
    return Config(Path(file), gateway, buses.buses, devices, types, zenoh, metrics), report.in_file_order()


def _gateway(report: Report, top: MapNode) -> GatewaySettings:
    node = get_map(report, top, "gateway", "")
    if node is None:
        return GatewaySettings()
    check_keys(report, node, "gateway", GATEWAY_KEYS)
    socket = get_str(report, node, "control_socket", "gateway")
    return GatewaySettings(_shm(report, node), socket or GatewaySettings().control_socket, _health(report, node))


def _health(report: Report, gateway: MapNode) -> HealthSettings:
    path = "gateway.health"
    default = HealthSettings()
    node = get_map(report, gateway, "health", "gateway")
    if node is None:
        return default
    check_keys(report, node, path, HEALTH_KEYS)
    enabled = get_bool(report, node, "enabled", path)
    segment = default.segment
    name = node.entry("segment")
    where = join(path, "segment")
    key = name.value if name is not None and get_str(report, node, "segment", path) is not None else None
    if isinstance(key, ScalarNode) and check_name(report, key, where, "segment"):
        segment = key.text
    period = get_duration(report, node, "period", path)
    if period is not None and not 0.1 <= period <= 60:
        entry = node.entry("period")
        if entry is not None:
            report.error(entry.value, join(path, "period"), "the health period must be between 100ms and 60s",
                         "diagnostics are read about once a second")
        period = None
    return HealthSettings(None if enabled is False else segment, period or default.period)


def _check_health_name(report: Report, top: MapNode, health: HealthSettings, devices: tuple[Device, ...]) -> None:
    """The health segment's name may not be one of the map's segments (both would be one shm object)."""
    if health.segment is None or not any(s.name == health.segment for d in devices for s in d.segments):
        return
    gateway = top.entry("gateway")
    section = gateway.value if gateway is not None and isinstance(gateway.value, MapNode) else None
    entry = section.entry("health") if section is not None else None
    at = entry.value if entry is not None else top
    report.error(at, "gateway.health", f"the health segment '{health.segment}' has the name of a segment of the map",
                 "give `gateway.health.segment` another name")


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
    if mode & 0o002:
        report.warn(value, path, f"mode {value.value} lets every local user write the segments: any of them can "
                    "forge commands, and truncating a semaphore file can crash the processes that map it",
                    'share a group instead: gateway.shm.group, with mode "0660"')
    return mode


def _devices(
    report: Report, node: MapNode | None, structs: StructTable, sites: Sites, profiles: Profiles, context: Context
) -> tuple[Device, ...]:
    if node is None:
        return ()
    if not node.entries:
        report.error(node, "devices", "a map needs at least one device")
    devices: list[Device] = []
    for entry in node.entries:
        path = join("devices", entry.name)
        named = check_name(report, entry.key, path, "device")
        value = entry.value
        kind = bus_kind_of(value, profiles.bus_kinds)
        if isinstance(value, MapNode) and kind is not None and not protocols.registers(kind):
            device = parse_protocol_device(report, entry.name, value, path, kind, context)
        elif isinstance(value, MapNode) and value.entry("profile") is not None:
            device = profiles.device(report, entry.name, value, path)
        else:
            device = parse_device(report, entry.name, value, path, profiles.bus_kinds, structs.view(""), sites)
        if device is not None and named:
            devices.append(device)
    return tuple(devices)
