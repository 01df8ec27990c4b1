"""A Config written back as a device map: what `gatewayctl validate --expand` prints, profiles expanded.

Every value is written so that parsing the text gives an equal Config (durations in the unit that reads
back exactly, integers for integer types, explicit encodings); comments, anchors and `x-` keys are not kept.
Fields, struct members and buses are written one per line, in flow style.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import yaml

from gatewayd import protocols
from gatewayd.config.compat import element, numeric_prim
from gatewayd.config.durations import duration
from gatewayd.model import (
    Array,
    Bus,
    CanBus,
    CanopenBus,
    Config,
    CType,
    Device,
    Encoding,
    Field,
    GatewaySettings,
    HealthSettings,
    Member,
    ModbusRtuBus,
    OnRange,
    Order,
    Parity,
    Register,
    RosMapping,
    RosQos,
    Rs485,
    Segment,
    SerialBus,
    StructType,
    Time,
    Value,
    WriteFc,
    ZenohSettings,
    type_name,
)

HEADER = "# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.\n"
_DEFAULT_MAX_GAP = Device("", "", 1, 1.0, ()).max_gap


class _Flow(dict[str, Any]):
    """A mapping written on one line."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that writes _Flow mappings in flow style."""


def _represent_flow(dumper: yaml.SafeDumper, data: _Flow) -> yaml.Node:
    return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=True)


_Dumper.add_representer(_Flow, _represent_flow)


def render_map(config: Config) -> str:
    """The map text of a Config."""
    data: dict[str, Any] = {"gateway": _gateway(config.gateway)}
    if config.types:
        data["types"] = {t.name: _struct(t) for t in config.types}
    data["buses"] = {b.name: _bus(b) for b in config.buses}
    kinds = {b.name: b.kind for b in config.buses}
    data["devices"] = {d.name: _device(d, kinds[d.bus]) for d in config.devices}
    if config.zenoh is not None:
        data["zenoh"] = _zenoh(config.zenoh)
    if config.metrics is not None:
        data["metrics"] = {"listen": config.metrics.listen}
    body = yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=10_000, allow_unicode=True)
    return HEADER + body


def _gateway(gateway: GatewaySettings) -> dict[str, Any]:
    shm = gateway.shm
    return {
        "shm": _Flow(mode=f"{shm.mode:04o}", group=shm.group, lock_timeout=duration(shm.lock_timeout)),
        "control_socket": gateway.control_socket,
        **({} if gateway.health == HealthSettings() else {"health": _health(gateway.health)}),
    }


def _health(health: HealthSettings) -> _Flow:
    if health.segment is None:
        return _Flow(enabled=False)
    return _Flow(segment=health.segment, period=duration(health.period))


def _struct(struct: StructType) -> dict[str, Any]:
    return {"members": {m.name: _member(m) for m in struct.members}, "span": struct.span}


def _member(member: Member) -> _Flow:
    out = _Flow(type=type_name(member.type))
    if member.source is not None:
        out["offset"] = member.source.address
        layout = _wire(member.type, member.source)
        layout.pop(member.source.table.value)
        out.update(layout)
    return out


def _bus(bus: Bus) -> dict[str, Any]:
    if bus.kind not in protocols.BUILTIN:  # a plugin's kind writes its own bus back
        found = protocols.kind(bus.kind)
        if found is None or found.render_bus is None:
            raise ValueError(f"bus {bus.name}: writing back a {bus.kind!r} bus is not supported")
        render: Callable[[Bus], dict[str, Any]] = protocols.resolve(found.render_bus)
        return render(bus)
    backoff = _Flow(min=duration(bus.backoff_min), max=duration(bus.backoff_max))
    if isinstance(bus, SerialBus | CanopenBus | CanBus):
        return _plain_bus(bus, backoff)
    if not isinstance(bus, ModbusRtuBus):
        return _Flow(kind=bus.kind, host=bus.host, port=bus.port, timeout=duration(bus.timeout), backoff=backoff)
    out = _Flow(kind=bus.kind, device=bus.device, baudrate=bus.baudrate, parity=bus.parity.value)
    out.update(stopbits=bus.stopbits, bytesize=bus.bytesize, timeout=duration(bus.timeout))
    if bus.silence is not None:
        out["silence"] = duration(bus.silence)
    out["turnaround"] = duration(bus.turnaround)
    if bus.rs485 != Rs485():
        out["rs485"] = _rs485(bus.rs485)
    out["backoff"] = backoff
    return out


def _zenoh(z: ZenohSettings) -> dict[str, Any]:
    out: dict[str, Any] = {"mode": z.mode, "connect": list(z.connect), "listen": list(z.listen)}
    r = z.ros2
    out["ros2"] = False if r is None else _Flow(domain_id=r.domain_id, node=r.node, namespace=r.namespace,
                                                 distro=r.distro, attachment=r.attachment)
    if r is not None and r.package is not None:
        out["ros2"]["package"] = r.package
    if z.robot is not None:
        out["fleet"] = _Flow(robot=z.robot)
    if z.config is not None:
        out["config"] = z.config
    return out


def _ros(ros: RosMapping) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if ros.topic is not None:
        out["topic"] = ros.topic
    if ros.type is not None:
        out["type"] = ros.type
    if ros.fields:
        out["fields"] = _Flow(ros.fields)
    if ros.qos != RosQos():
        out["qos"] = _Flow(depth=ros.qos.depth, durability=ros.qos.durability, reliability=ros.qos.reliability)
    return out


def _plain_bus(bus: SerialBus | CanopenBus | CanBus, backoff: _Flow) -> _Flow:
    """The buses of non-register devices: every setting by its map key, durations written as durations."""
    out = _Flow(kind=bus.kind)
    for f in dataclasses.fields(bus):
        value = getattr(bus, f.name)
        if f.name in ("name", "backoff_min", "backoff_max") or value is None:
            continue
        if isinstance(value, Parity):
            value = value.value
        elif isinstance(value, Rs485):
            value = _rs485(value)
        elif f.name in ("timeout", "sync", "heartbeat"):
            value = duration(value)
        out[f.name] = value
    out["backoff"] = backoff
    return out


def _rs485(rs485: Rs485) -> _Flow:
    out = _Flow(mode=rs485.mode)
    if rs485.rts_active_high != Rs485().rts_active_high:
        out["rts_active_high"] = rs485.rts_active_high
    for key, seconds in (("delay_before_tx", rs485.delay_before_tx), ("delay_before_rx", rs485.delay_before_rx)):
        if seconds:
            out[key] = duration(seconds)
    return out


def _device(device: Device, kind: str) -> dict[str, Any]:
    if device.protocol is not None:  # a non-register device: its kind's module writes it back
        found = protocols.kind(kind)
        if found is None or found.render_device is None:
            raise ValueError(f"device {device.name}: writing back a device on a {kind!r} bus is not supported")
        render: Callable[[Device], dict[str, Any]] = protocols.resolve(found.render_device)
        return render(device)
    out: dict[str, Any] = {"bus": device.bus, "unit_id": device.unit_id, "poll": duration(device.poll)}
    if device.write_fc is not WriteFc.AUTO:
        out["write_fc"] = device.write_fc.value
    if device.max_gap != _DEFAULT_MAX_GAP:
        out["max_gap"] = device.max_gap
    if device.timeout is not None:
        out["timeout"] = duration(device.timeout)
    out["segments"] = {s.name: _segment(s) for s in device.segments}
    return out


def _segment(segment: Segment) -> dict[str, Any]:
    out: dict[str, Any] = {"direction": segment.direction.value}
    if segment.deadman is not None:
        out["deadman"] = duration(segment.deadman)
    if segment.stale_after is not None:
        out["stale_after"] = duration(segment.stale_after)
    if segment.remote_write:
        out["remote_write"] = True
    if segment.ros is not None:
        out["ros"] = _ros(segment.ros)
    out["fields"] = {f.name: _field(f) for f in segment.fields}
    return out


def _field(field: Field) -> _Flow:
    out = _Flow(type=type_name(field.type))
    if field.source is not None:
        out["from"] = _wire(field.type, field.source)
    if field.target is not None:
        out["to"] = _wire(field.type, field.target)
    if field.scale != 1.0:
        out["scale"] = field.scale
    if field.offset != 0.0:
        out["offset"] = field.offset
    if field.unit is not None:
        out["unit"] = field.unit
    for key, bound in (("min", field.minimum), ("max", field.maximum)):
        if bound is not None:
            out[key] = _number(field.type, bound)
    if field.on_range is not OnRange.CLAMP:
        out["on_range"] = field.on_range.value
    if field.once:
        out["once"] = True
    if field.restores_outputs:
        out["restores_outputs"] = True
    if field.safe is not None:
        out["safe"] = _value(field.type, field.safe)
    if field.constant is not None:
        out["value"] = _value(field.type, field.constant)
    return out


def _wire(ctype: CType, register: Register) -> _Flow:
    """A `from:`/`to:` mapping (also a member's layout keys, once the table key is taken out)."""
    out = _Flow({register.table.value: register.address})
    inner = element(ctype)
    if register.table.is_bits or isinstance(inner, StructType):
        return out
    if not isinstance(inner, Time):
        if register.bit is not None:
            out["bit"] = register.bit
        else:
            out["encoding"] = register.encoding.value
        if register.encoding is Encoding.STRING:
            out["count"] = register.count
    if register.byte_order is not Order.BIG:
        out["byte_order"] = register.byte_order.value
    if register.word_order is not Order.BIG:
        out["word_order"] = register.word_order.value
    return out


def _number(ctype: CType, number: float) -> int | float:
    """A bound as the field's type reads it: an integer for integer types."""
    prim = numeric_prim(ctype)
    return int(number) if prim is not None and not prim.is_float else number


def _value(ctype: CType, value: Value) -> Any:
    """A safe value or constant in the map's form: lists for arrays and TIME."""
    if isinstance(value, tuple):
        return [_value(ctype.element, v) for v in value] if isinstance(ctype, Array) else list(value)
    if isinstance(value, Mapping):
        return {k: _value(ctype, v) for k, v in value.items()}
    return value
