"""Zenoh key expressions: rmw_zenoh's data keys for ROS 2 topics, and gatewayd's own fleet keys.

rmw_zenoh (every release from Humble 0.1.0 to Rolling 0.12.0, `TopicInfo` in liveliness_utils.cpp) publishes
a topic on `<domain>/<topic without one leading and one trailing '/'>/<pkg>::msg::dds_::<Name>_/<hash>`:
inner slashes stay, and subscribers use that exact key, so one wrong character means silent non-delivery.
Liveliness tokens instead mangle names (`/` → `%`) so that one name stays one chunk.

The fleet side lives under `gatewayd/<robot>/`: `<device>/<segment>` carries each segment's value (the
`dump --json` shape), `@status` and `@dump/<device>` are answered by the daemon's queryable. `@` chunks are
verbatim in zenoh: a `gatewayd/**` subscriber never matches them by accident.
"""

from __future__ import annotations

import re

FLEET_ROOT = "gatewayd"
_TYPE = re.compile(r"([A-Za-z][A-Za-z0-9_]*)/(msg|srv|action)/([A-Za-z][A-Za-z0-9_]*)\Z")
_NAME_CHUNK = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*\Z")  # a fleet key chunk: no wildcard, no '@', no '/'


def strip_slashes(name: str) -> str:
    """Remove one leading and one trailing `/` (rmw_zenoh's strip_slashes), nothing else."""
    if name.startswith("/"):
        name = name[1:]
    if name.endswith("/"):
        name = name[:-1]
    return name


def mangle(name: str) -> str:
    """A name as one liveliness-token chunk: every `/` becomes `%` (`/robot1` → `%robot1`, `/` → `%`)."""
    return name.replace("/", "%")


def demangle(chunk: str) -> str:
    """The inverse of `mangle`."""
    return chunk.replace("%", "/")


def dds_type_name(msgtype: str) -> str:
    """`sensor_msgs/msg/BatteryState` → `sensor_msgs::msg::dds_::BatteryState_` (ValueError if not pkg/msg/Name)."""
    m = _TYPE.match(msgtype)
    if m is None:
        raise ValueError(f"'{msgtype}' is not a ROS 2 type name pkg/msg/Name")
    return f"{m.group(1)}::{m.group(2)}::dds_::{m.group(3)}_"


def ros_type_name(dds: str) -> str:
    """`sensor_msgs::msg::dds_::BatteryState_` → `sensor_msgs/msg/BatteryState` (rmw's _demangle_if_ros_type)."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"'{dds}' is not a DDS-style ROS type name")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def normalize_namespace(namespace: str) -> str:
    """A node namespace as ROS expands it: absolute, no trailing `/` (except the root `/`)."""
    ns = "/" + namespace.strip("/")
    return ns


def topic_fqn(namespace: str, topic: str, node: str | None = None) -> str:
    """The fully-qualified topic as rcl expands it: absolute as is, relative under the node's namespace,
    `~/x` under the node's own name (`/<namespace>/<node>/x`). ValueError for what cannot be expanded."""
    ns = normalize_namespace(namespace).rstrip("/")
    if topic.startswith("~"):
        if node is None or not topic.startswith("~/"):
            raise ValueError(f"topic '{topic}' cannot be expanded to a fully-qualified ROS name")
        ns, topic = f"{ns}/{node}", topic[2:]
    if not topic.strip("/") or "~" in topic:
        raise ValueError(f"topic '{topic}' cannot be expanded to a fully-qualified ROS name")
    if topic.startswith("/"):
        return "/" + topic.strip("/")
    return f"{ns}/{topic.strip('/')}"


def data_key(domain: int, fqn: str, msgtype: str, type_hash: str) -> str:
    """The key rmw_zenoh publishes and subscribes a topic on (see the module docstring)."""
    return f"{domain}/{strip_slashes(fqn)}/{dds_type_name(msgtype)}/{type_hash}"


def data_key_any_hash(domain: int, fqn: str, msgtype: str) -> str:
    """The data key with the hash chunk a wildcard: what a subscriber uses to see every hash (and refuse some)."""
    return f"{domain}/{strip_slashes(fqn)}/{dds_type_name(msgtype)}/*"


def check_chunk(name: str, what: str) -> str:
    """A robot, device or segment name usable as one fleet key chunk (ValueError otherwise)."""
    if not _NAME_CHUNK.match(name):
        raise ValueError(f"{what} '{name}' cannot be a zenoh key chunk (letters, digits, _ . - only)")
    return name


def fleet_key(robot: str, device: str, segment: str) -> str:
    """Where a segment's value lives for the fleet: `gatewayd/<robot>/<device>/<segment>`."""
    return f"{FLEET_ROOT}/{robot}/{device}/{segment}"


def status_key(robot: str) -> str:
    """The queryable answering `gatewayctl --remote <robot> status`."""
    return f"{FLEET_ROOT}/{robot}/@status"


def dump_key(robot: str, device: str) -> str:
    """The queryable answering `gatewayctl --remote <robot> dump <device>`."""
    return f"{FLEET_ROOT}/{robot}/@dump/{device}"


def values_pattern(robot: str) -> str:
    """The queryable of a robot's segment values (`**` never matches the verbatim `@status`/`@dump` chunks)."""
    return f"{FLEET_ROOT}/{robot}/*/*"


def dump_pattern(robot: str) -> str:
    """The queryable answering a dump of any of a robot's devices."""
    return f"{FLEET_ROOT}/{robot}/@dump/*"
