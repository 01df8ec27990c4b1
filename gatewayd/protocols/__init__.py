"""The one table of bus kinds: for each, what parses its `buses:` entry, what parses and writes back (`validate
--expand`) the devices on it, and the driver that runs it.

Built-in kinds are listed here. Other packages add kinds through the `gatewayd.kinds` entry-point group (name =
the kind, object = a `BusKind`), e.g. in their pyproject.toml:

    [project.entry-points."gatewayd.kinds"]
    acme_counter = "acme_gatewayd.kind:KIND"

A built-in kind cannot be replaced by an entry point. Every reference in a `BusKind` is "module:attribute"
text, imported only when a map uses the kind (a map without CAN never imports python-can). The functions it
names take:

- `parse_bus(report, name, kind, mapping, path) -> Bus | None`: the bus's typed settings, every mistake
  recorded in `report` (gatewayd.config.reading's located-error helpers);
- `parse_device(report, name, node, path, kind, context) -> Device | None` (not for register kinds, whose
  devices are Modbus register maps parsed by gatewayd/config/devices.py); the device's `DeviceProtocol.settings`
  is the kind's own frozen settings object, which its driver takes as it is;
- `render_device(device) -> dict` and `render_bus(bus) -> dict`: the map keys that parse back to an equal one;
- `driver`: a class taking the typed bus: a `RegisterDriver` (gatewayd.types) for a register kind, else a
  `SampleBus`.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

ENTRY_POINT_GROUP = "gatewayd.kinds"


@dataclass(frozen=True, slots=True)
class BusKind:
    """One bus kind (see the module's docstring for what each reference names)."""

    name: str
    parse_bus: str
    driver: str
    registers: bool = False
    parse_device: str | None = None
    render_device: str | None = None
    render_bus: str | None = None


_BUSES = "gatewayd.config.buses"
BUILTIN: Mapping[str, BusKind] = {k.name: k for k in (
    BusKind("modbus_tcp", f"{_BUSES}:parse_network", "gatewayd.drivers.mbap:MbapDriver", registers=True),
    BusKind("modbus_rtu", f"{_BUSES}:parse_rtu", "gatewayd.drivers.modbus_rtu:ModbusRtuDriver", registers=True),
    BusKind("modbus_rtu_over_tcp", f"{_BUSES}:parse_network",
            "gatewayd.drivers.modbus_rtu_tcp:ModbusRtuOverTcpDriver", registers=True),
    BusKind("modbus_udp", f"{_BUSES}:parse_network", "gatewayd.drivers.mbap:MbapDriver", registers=True),
    BusKind("serial", f"{_BUSES}:parse_serial", "gatewayd.drivers.bms:serial_line",
            parse_device="gatewayd.config.serial_devices:parse_serial_device",
            render_device="gatewayd.config.serial_devices:render_device"),
    BusKind("canopen", f"{_BUSES}:parse_can", "gatewayd.drivers.cia402:canopen_network",
            parse_device="gatewayd.protocols.cia402:parse_can_device",
            render_device="gatewayd.protocols.cia402:render_device"),
    BusKind("can", f"{_BUSES}:parse_can", "gatewayd.drivers.can_dbc:DbcBus",
            parse_device="gatewayd.protocols.dbc:parse_dbc_device",
            render_device="gatewayd.protocols.dbc:render_device"),
)}


def names() -> tuple[str, ...]:
    """Every bus kind a map may name: the built-in ones in their order, then entry points', sorted."""
    extra = sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in BUILTIN)
    return (*BUILTIN, *extra)


def kind(name: str) -> BusKind | None:
    """The kind of that name (None: no such kind). An entry point that is not a BusKind raises TypeError."""
    if name in BUILTIN:
        return BUILTIN[name]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            found = ep.load()
            if not isinstance(found, BusKind) or found.name != name:
                raise TypeError(f"entry point {ep.value!r} of {ENTRY_POINT_GROUP} is not the BusKind {name!r}")
            return found
    return None


def registers(name: str | None) -> bool:
    """True for a kind whose devices are Modbus-style register maps (False for an unknown kind)."""
    found = kind(name) if name is not None else None
    return found is not None and found.registers


def resolve(ref: str) -> Any:
    """The object a "module:attribute" reference names, importing its module now."""
    module, _, attribute = ref.partition(":")
    return getattr(importlib.import_module(module), attribute)
