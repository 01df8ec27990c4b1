"""A ROS 2 (ament_python) package bridging a map's segments, plus the rosidl package of its generated messages.

Entry point: `render_ros2(config, out_dir, package=None) -> list[Path]`, called by `gatewayctl codegen ros2 MAP
-o DIR`. DIR is meant to be a colcon workspace's `src/`; written there:

    <pkg>/package.xml, setup.py, setup.cfg, resource/<pkg>   ament_python package, `ros2 run <pkg> bridge`
    <pkg>/<pkg>/bindings.py      the segments' structs (gatewayd.model objects), their layout hashes and how
                                 each is carried in ROS (gatewayd.ros.convert.Binding), as Python literals
    <pkg>/<pkg>/node.py          the rclpy glue (templates/ros2/node.py)
    <pkg>/launch/bridge.launch.py
    <pkg>_msgs/                  only when a segment has no standard type: package.xml, CMakeLists.txt,
                                 msg/*.msg (gatewayd.ros.genmsg, ROS 2 dialect)

`<pkg>` defaults to `gatewayd_<map file stem>` (lower case, other characters as `_`). How each segment maps
to a message is gatewayd.ros.mapping's (`resolve(..., dialect="ros2")`); this module adds, per carried field,
the Kind the node needs to spell values for rclpy without the message definitions. Output depends on the
map (and the gatewayd version): regenerating an unchanged map gives the same bytes.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

from gatewayd import __version__, health
from gatewayd.model import Array, Config, CType, Device, Scalar, Segment, String, StructType, Time
from gatewayd.ros import msgdefs
from gatewayd.ros.convert import Binding, Carry, Kind
from gatewayd.ros.genmsg import generated_types
from gatewayd.ros.mapping import Resolved, resolve, ros_base
from gatewayd.ros.msgdefs import ROS2, MsgField
from gatewayd.shm.layout import layout_of

_PACKAGE = re.compile(r"[a-z](?:[a-z0-9]|_(?!_))*\Z")
_FLOATS = frozenset(msgdefs.FLOATS)


def default_package(config: Config) -> str:
    """`gatewayd_<stem>` of the map's file name, spelled as ROS 2 wants package names."""
    stem = re.sub(r"[^a-z0-9]+", "_", config.path.stem.lower()).strip("_")
    return f"gatewayd_{stem}" if stem else "gatewayd_bridge"


def render_ros2(config: Config, out_dir: Path, package: str | None = None) -> list[Path]:
    """Write the package(s) under `out_dir`; the files written, sorted. ValueError when the map cannot be
    expressed in ROS 2 (a name ROS 2 refuses, a mapping wrong in ROS 2)."""
    pkg = package or default_package(config)
    if not _PACKAGE.match(pkg) or pkg.endswith("_"):
        raise ValueError(f"{pkg!r} is not a ROS 2 package name (lower case letters, digits, single _)")
    msgs = f"{pkg}_msgs"
    files = _files(config, pkg, msgs)
    written = []
    for relative, text in sorted(files.items()):
        path = out_dir / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_text(encoding="utf-8") != text:  # unchanged: keep mtime, no rebuild
            path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def _files(config: Config, pkg: str, msgs: str) -> dict[str, str]:
    resolved = [(d, s, resolve(d, s, msgs, ROS2)) for d, s in config.segments()]
    types = generated_types(config, msgs, ROS2)
    subs = {"@PKG@": pkg, "@MSGS@": msgs, "@MAP@": config.path.name, "@VERSION@": __version__}
    files = {
        f"{pkg}/package.xml": _template("package.xml", subs | {"@DEPENDS@": _depends(resolved, msgs, bool(types))}),
        f"{pkg}/setup.py": _template("setup.py.in", subs),
        f"{pkg}/setup.cfg": _template("setup.cfg", subs),
        f"{pkg}/resource/{pkg}": "",
        f"{pkg}/{pkg}/__init__.py": f'"""gatewayd bridge of {config.path.name} (generated; do not edit)."""\n',
        f"{pkg}/{pkg}/node.py": _template("node.py.in", subs),
        f"{pkg}/{pkg}/bindings.py": _bindings(config, resolved, msgs),
        f"{pkg}/launch/bridge.launch.py": _template("launch.py.in", subs),
    }
    if types:
        listed = "\n".join(f'  "msg/{name}.msg"' for name in types)
        files[f"{msgs}/package.xml"] = _template("msgs_package.xml", subs)
        files[f"{msgs}/CMakeLists.txt"] = _template("msgs_CMakeLists.txt", subs | {"@MSG_FILES@": listed})
        for name, text in types.items():
            files[f"{msgs}/msg/{name}.msg"] = text
    return files


def _template(name: str, subs: dict[str, str]) -> str:
    text = resources.files("gatewayd.codegen").joinpath("templates", "ros2", name).read_text(encoding="utf-8")
    for key, value in subs.items():
        text = text.replace(key, value)
    return text


def _depends(resolved: list[tuple[Device, Segment, Resolved]], msgs: str, generated: bool) -> str:
    packages = {"rclpy", "rosidl_runtime_py", "launch", "launch_ros", "diagnostic_msgs", "builtin_interfaces"}
    packages |= {r.package for _, _, r in resolved}
    if generated:
        packages.add(msgs)
    return "".join(f"  <exec_depend>{p}</exec_depend>\n" for p in sorted(packages))


# ---------------------------------------------------------------------------------------------------------------
# bindings.py


def _bindings(config: Config, resolved: list[tuple[Device, Segment, Resolved]], msgs: str) -> str:
    lines: list[str] = []
    for struct in _structs(config):
        members = ", ".join(f"Member({m.name!r}, {_py_type(m.type)})" for m in struct.members)
        lines.append(f"{_struct_var(struct)} = StructType({struct.name!r}, ({members},))")
    lines += ["", "SEGMENTS = {"]
    for _, segment in config.segments():
        lines.append(f"    {segment.name!r}: Segment(")
        lines.append(f"        {segment.name!r},\n        Direction.{segment.direction.name},\n        (")
        lines += [f"            Field({f.name!r}, {_py_type(f.type)})," for f in segment.fields]
        lines.append("        ),\n    ),")
    lines += ["}", "", "LAYOUT_HASHES = {"]
    for _, segment in config.segments():
        lines.append(f"    {segment.name!r}: 0x{layout_of(segment).hash:016x},")
    lines += ["}", "", "BINDINGS = ("]
    for device, segment, r in resolved:
        lines.append(f"    {_py_binding(binding(device, segment, r, msgs))},")
    lines += [")", ""]
    lines += _health_binding(config)
    body = "\n".join(lines)
    used = [n for n in _MODEL_NAMES if re.search(rf"\b{n}[(.]", body)]
    head = [
        f'"""The segments of {config.path.name} and how each travels in ROS 2. Generated by gatewayctl codegen ros2;',
        'do not edit (regenerate when the map changes)."""',
        "",
        f"from gatewayd.model import {', '.join(used)}",
        "from gatewayd.health import Entry, plan_from",
        "from gatewayd.ros.convert import Binding, Carry",
        "",
    ]
    return "\n".join(head) + "\n" + body


_MODEL_NAMES = ("Array", "Direction", "Field", "Member", "Prim", "RosQos", "Scalar", "Segment", "String", "StructType",
                "Time")


def _health_binding(config: Config) -> list[str]:
    """HEALTH: the health segment's plan (None when the map turns it off) and its layout hash."""
    plan = health.plan_of(config)
    if plan is None:
        return ["HEALTH = None", "HEALTH_HASH = 0", ""]
    entries = "".join(f"\n        {e!r}," for e in plan.entries)
    return [f"HEALTH = plan_from(\n    {plan.segment.name!r},\n    {plan.period!r},\n    ({entries}\n    ),\n)",
            f"HEALTH_HASH = 0x{layout_of(plan.segment).hash:016x}", ""]


def binding(device: Device, segment: Segment, r: Resolved, msgs: str) -> Binding:
    """What the node needs of a resolved segment: the mapping plus a Kind per carried field."""
    carries = tuple(
        Carry(
            a.msg_path,
            a.field,
            a.index,
            _element_kind(segment.field(a.field).type, a.msg_field.base, msgs)
            if a.index is not None
            else _kind(segment.field(a.field).type, a.msg_field, msgs),
            a.msg_field.length or None,
        )
        for a in r.assignments
    )
    silent_after = round(3 * device.poll + 1.0, 6)  # gatewayd refreshes the heartbeat at least once per poll
    return Binding(r.segment, r.device, r.direction, r.topic, r.type, r.stamped, carries, r.qos, silent_after)


def _py_binding(b: Binding) -> str:
    """The Binding as Python source (dataclass repr, but enums spelled as names)."""
    carries = "".join(f"\n            {c!r}," for c in b.carries)
    return (
        f"Binding(\n        {b.segment!r}, {b.device!r}, Direction.{b.direction.name}, {b.topic!r}, {b.type!r}, "
        f"{b.stamped!r},\n        ({carries}\n        ),\n        {b.qos!r},\n        {b.silent_after!r},\n    )"
    )


def _kind(ctype: CType, f: MsgField, msgs: str) -> Kind:
    """What a whole message field `f` holds when it carries a segment field of `ctype`."""
    if f.is_array:
        return ("array", _element_kind(ctype, f.base, msgs))
    return _element_kind(ctype, f.base, msgs)


def _element_kind(ctype: CType, base: str, msgs: str) -> Kind:
    """One element of base type `base` (the MultiArray rule spreads an ARRAY's elements over such elements)."""
    if isinstance(ctype, Array):
        ctype = ctype.element
    if base in ("time", "duration"):
        return "time"
    if base == "string":
        return "string"
    if base == "bool":
        return "bool"
    if base in _FLOATS:
        return "float"
    if base == "byte":
        return "octet"  # ROS 2's byte is an octet; rclpy wants bytes
    if "/" not in base:
        return "int"
    assert isinstance(ctype, StructType), (ctype, base)
    if base.startswith(f"{msgs}/"):
        fields = {m.name: ros_base(m.type, msgs, ROS2) for m in ctype.members}
    else:
        fields = {f.name: f for f in msgdefs.fields_of(base, ROS2) or ()}
    return ("struct", tuple((m.name, _kind(m.type, fields[m.name], msgs)) for m in ctype.members))


def _py_type(ctype: CType) -> str:
    if isinstance(ctype, Scalar):
        return f"Scalar(Prim.{ctype.prim.name})"
    if isinstance(ctype, String):
        return f"String({ctype.length})"
    if isinstance(ctype, Time):
        return "Time()"
    if isinstance(ctype, Array):
        return f"Array({_py_type(ctype.element)}, {ctype.low}, {ctype.high})"
    return _struct_var(ctype)


def _struct_var(struct: StructType) -> str:
    return f"STRUCT_{struct.name}"


def _structs(config: Config) -> list[StructType]:
    """Every struct type the segments use, once, each after the types it contains."""
    seen: dict[str, StructType] = {}

    def visit(ctype: CType) -> None:
        if isinstance(ctype, Array):
            visit(ctype.element)
        elif isinstance(ctype, StructType) and ctype.name not in seen:
            for m in ctype.members:
                visit(m.type)
            seen[ctype.name] = ctype

    for _, segment in config.segments():
        for f in segment.fields:
            visit(f.type)
    return list(seen.values())
