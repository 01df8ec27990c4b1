"""The driver registry: bus kind -> driver class, imported only when a map names that kind.

Built-in drivers are a static table of module and class names; other packages add kinds through the
`gatewayd.drivers` entry-point group (name = kind, object = the driver class), e.g. in their pyproject.toml:

    [project.entry-points."gatewayd.drivers"]
    my_bus = "my_package.driver:MyDriver"

A built-in kind cannot be replaced by an entry point. A driver class takes the bus's typed config as its
only constructor argument and does no IO until `connect()`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from gatewayd.model import Bus
    from gatewayd.types import RegisterDriver, SampleBus

ENTRY_POINT_GROUP = "gatewayd.drivers"

BUILTIN: Mapping[str, tuple[str, str]] = {
    "modbus_tcp": ("gatewayd.drivers.mbap", "MbapDriver"),
    "modbus_rtu": ("gatewayd.drivers.modbus_rtu", "ModbusRtuDriver"),
    "modbus_rtu_over_tcp": ("gatewayd.drivers.modbus_rtu_tcp", "ModbusRtuOverTcpDriver"),
    "modbus_udp": ("gatewayd.drivers.mbap", "MbapDriver"),
}

DriverClass = Callable[[Any], "RegisterDriver"]

# Buses of non-register devices: bus kind -> (module, class) of its SampleBus (gatewayd.types).
SAMPLE_BUSES: Mapping[str, tuple[str, str]] = {
    "serial": ("gatewayd.drivers.serial_line", "SerialLine"),
    "canopen": ("gatewayd.drivers.canopen_bus", "CanopenNetwork"),
    "can": ("gatewayd.drivers.can_dbc", "DbcBus"),
}


def kinds() -> tuple[str, ...]:
    """Every bus kind a driver is available for: built-in ones first, then entry points, sorted."""
    extra = sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in BUILTIN)
    return (*BUILTIN, *extra)


def load(kind: str) -> DriverClass:
    """The driver class for a bus kind, importing its module now. Raises LookupError for an unknown kind."""
    if kind in BUILTIN:
        module, name = BUILTIN[kind]
        return cast(DriverClass, getattr(importlib.import_module(module), name))
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == kind:
            return cast(DriverClass, ep.load())
    raise LookupError(f"no driver for bus kind {kind!r} (available: {', '.join(kinds())})")


def create(bus: Bus) -> RegisterDriver:
    """A new, unconnected driver for this bus, of the class its `kind` names."""
    return load(bus.kind)(bus)


def create_sample_bus(bus: Bus) -> SampleBus:
    """A new, unopened SampleBus for a bus of non-register devices (serial, canopen, can)."""
    if bus.kind not in SAMPLE_BUSES:
        raise LookupError(f"no sample bus for kind {bus.kind!r} (available: {', '.join(SAMPLE_BUSES)})")
    module, name = SAMPLE_BUSES[bus.kind]
    return cast("SampleBus", getattr(importlib.import_module(module), name)(bus))
