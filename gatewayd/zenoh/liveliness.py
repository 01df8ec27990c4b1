"""rmw_zenoh's liveliness tokens (the ROS graph), their QoS string and the GID derived from a token.

Token chunks (liveliness_utils.cpp, `Entity`), `~` meaning mangled (`/` → `%`):

    @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave~>/<namespace~>/<node>
    @ros2_lv/<domain>/<zid>/<nid>/<eid>/<MP|MS>/<enclave~>/<namespace~>/<node>/<topic~>/<dds type>/<hash>/<qos>

rmw refuses a token with an empty chunk, fewer than 9 (node) or 13 (endpoint) chunks, or a QoS string it
cannot parse. A node appears with its first endpoint but disappears only when its NN token goes, so the NN
token is always declared. The QoS string `<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>`
leaves a field empty for "rmw's default" - and that default durability changed between releases, so the
enums and the depth are always written; durations and liveliness are left empty (infinite and AUTOMATIC in
every release). Enum numbers are rmw/types.h's; Humble has no BEST_AVAILABLE, so 4/5 are never written.
"""

from __future__ import annotations

from dataclasses import dataclass

import xxhash

from gatewayd.model import RosQos
from gatewayd.zenoh.keyexpr import dds_type_name, mangle

ROOT = "@ros2_lv"
NODE = "NN"
PUBLISHER = "MP"
SUBSCRIPTION = "MS"

RELIABILITY = {"reliable": 1, "best_effort": 2}
DURABILITY = {"transient_local": 1, "volatile": 2}
KEEP_LAST = 1


def qos_string(qos: RosQos) -> str:
    """The explicit QoS chunk of an endpoint token: `1:2:1,10:,:,:,,` for reliable, volatile, keep_last 10."""
    rel = RELIABILITY[qos.reliability]
    dur = DURABILITY[qos.durability]
    return f"{rel}:{dur}:{KEEP_LAST},{qos.depth}:,:,:,,"


@dataclass(frozen=True, slots=True)
class NodeIdentity:
    """Who the gateway is in the ROS graph: the same zid, nid and names on every one of its tokens."""

    domain: int
    zid: str
    nid: int
    namespace: str  # absolute: `/robot1`, or `/`
    name: str
    enclave: str = "/"

    def _head(self, eid: int, kind: str) -> str:
        return (f"{ROOT}/{self.domain}/{self.zid}/{self.nid}/{eid}/{kind}/{mangle(self.enclave)}/"
                f"{mangle(self.namespace)}/{self.name}")

    def node_token(self) -> str:
        """The NN token: the node in `ros2 node list` until it is undeclared or the session ends."""
        return self._head(self.nid, NODE)

    def endpoint_token(self, kind: str, eid: int, fqn: str, msgtype: str, type_hash: str, qos: RosQos) -> str:
        """An MP (publisher) or MS (subscription) token for a topic of a ROS 2 type with its hash."""
        if kind not in (PUBLISHER, SUBSCRIPTION):
            raise ValueError(f"unknown endpoint kind {kind!r}")
        return (f"{self._head(eid, kind)}/{mangle(fqn)}/{mangle(dds_type_name(msgtype))}/{mangle(type_hash)}/"
                f"{qos_string(qos)}")


def gid(token: str) -> bytes:
    """The 16-byte GID rmw derives from an entity's token: XXH3-128, low 64 bits LE then high 64 bits LE."""
    return xxhash.xxh3_128_digest(token.encode())[::-1]
