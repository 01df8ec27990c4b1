"""Which segments become which ROS 2 topics over zenoh: resolved once per map, before any IO.

Every segment with a `ros:` mapping: a to_ros one is published, a to_device one subscribed. Its topic is
resolved by gatewayd.ros.mapping (ROS 2 dialect), expanded under the node's namespace, and typed by the
distro's store (generated types registered from gatewayd.ros.genmsg). The binding to message dicts is
gatewayd.ros.convert's `Binding` as `gatewayctl codegen ros2` builds it for its node, so both speak alike.
A segment whose mapping fails is left out with its reason (the daemon logs it; the map check found it first).
"""

from __future__ import annotations

from dataclasses import dataclass

from gatewayd.codegen.ros2 import binding as node_binding
from gatewayd.codegen.ros2 import default_package
from gatewayd.model import Config, Device, Direction, Ros2Settings, RosQos, Segment
from gatewayd.ros import genmsg, mapping
from gatewayd.ros.convert import Binding
from gatewayd.ros.msgdefs import ROS2
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.zenoh import keyexpr
from gatewayd.zenoh.typehash import TypeStore


@dataclass(frozen=True, slots=True)
class Topic:
    """One segment as one ROS 2 topic on rmw_zenoh's wire."""

    device: Device
    segment: Segment
    layout: Layout
    binding: Binding
    fqn: str  # /robot1/battery
    type: str  # pkg/msg/Name
    hash: str  # RIHS01_... or TypeHashNotSupported
    key: str  # the data key expression
    qos: RosQos

    @property
    def direction(self) -> Direction:
        return self.segment.direction


def plan(config: Config, ros2: Ros2Settings, package: str | None = None) -> tuple[TypeStore, list[Topic], list[str]]:
    """The store, the topics and, for each mapped segment left out, why. `package` holds the generated types;
    by default `gatewayctl codegen ros2`'s (`gatewayd_<map stem>_msgs`): the package name is part of the type
    hash, so ROS nodes built from that package hear these topics."""
    package = package or f"{default_package(config)}_msgs"
    skipped: list[str] = []
    try:
        generated = {f"{package}/msg/{name}": text for name, text in genmsg.generated_types(config, package, ROS2)
                     .items()}
    except ValueError as exc:
        generated = {}
        skipped.append(f"generated types: {exc}")
    store = TypeStore(ros2.distro, generated)
    topics: list[Topic] = []
    for device, segment in config.segments():
        if segment.ros is None:
            continue
        try:
            topics.append(topic_of(device, segment, ros2, store, package))
        except (ValueError, KeyError) as exc:
            skipped.append(f"segment {segment.name}: {exc}")
    return store, topics, skipped


def topic_of(device: Device, segment: Segment, ros2: Ros2Settings, store: TypeStore, package: str) -> Topic:
    """One segment's topic; ValueError when its mapping does not resolve in ROS 2 or its type is unknown."""
    res = mapping.resolve(device, segment, package, ROS2)
    if not store.knows(res.type):
        raise ValueError(f"{res.type} is not a {ros2.distro} message type")
    fqn = keyexpr.topic_fqn(ros2.namespace, res.topic, ros2.node)
    binding = node_binding(device, segment, res, package)  # the same Binding the generated ROS 2 node uses
    type_hash = store.hash(res.type)
    key = keyexpr.data_key(ros2.domain_id, fqn, res.type, type_hash)
    return Topic(device, segment, layout_of(segment), binding, fqn, res.type, type_hash, key, res.qos)
