"""ROS 2 commands over zenoh into to_device segments: subscriptions, checks, and who may write.

Each mapped to_device segment is a ROS subscription (an MS token, a subscriber on its data key with the hash
chunk a wildcard, so a sender with another hash is refused with a reason instead of silently unheard). A
sample is accepted when its key carries our type hash, its attachment parses in the configured format, its
CDR decodes to the segment's message and the message carries the mapped fields. It is then handed to the
publisher's worker, which writes it like any other writer (`gatewayd.shm.client.write`, advancing the writer
sequence: deadman, clamps and allow-lists apply as for robin_bridge).

Who may write: a segment with `remote_write: true` takes commands from anywhere on the zenoh network. Without
it, only from this board: the sender's GID (from the attachment) is looked up among the graph's MP tokens,
whose zid chunk names its zenoh session, and that session must be linked to ours directly over loopback.
Through a router every sender looks remote (the router relays, we cannot see where from), so in client mode
only `remote_write: true` segments accept zenoh commands; in peer mode, ROS nodes on this board link to us.
Callbacks run on zenoh's threads: they only check and hand over; they never touch gateway state.
"""

from __future__ import annotations

import ipaddress
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import structlog
import zenoh

from gatewayd.model import Value
from gatewayd.ros.convert import from_message
from gatewayd.zenoh import attachment, keyexpr, liveliness
from gatewayd.zenoh.topics import Topic
from gatewayd.zenoh.typehash import TypeStore

log = structlog.get_logger()

Accept = Callable[[Topic, dict[str, Value]], None]


@dataclass(slots=True)
class CommandStats:
    """Counters of one subscribed segment, for status."""

    received: int = 0
    accepted: int = 0
    refused: int = 0
    last_refusal: str | None = None
    by_reason: dict[str, int] = field(default_factory=dict)


class CommandIntake:
    """The zenoh side of every mapped to_device segment (see the module docstring)."""

    def __init__(self, topics: list[Topic], store: TypeStore, fmt: str, accept: Accept) -> None:
        self._topics = topics
        self._store = store
        self._fmt = fmt
        self._accept = accept
        self._session: zenoh.Session | None = None
        self._lock = threading.Lock()
        self._senders: dict[bytes, str] = {}  # GID -> zid of every MP token in our domain
        self.stats = {t.segment.name: CommandStats() for t in topics}
        self._handles: list[Any] = []

    def declare(self, session: zenoh.Session, identity: liveliness.NodeIdentity, eids: Callable[[], int],
                domain: int) -> None:
        """Subscribe every segment and declare its MS token (called once the session is open)."""
        self._session = session
        if not self._topics:
            return
        if any(not t.segment.remote_write for t in self._topics):
            self._handles.append(session.liveliness().declare_subscriber(
                f"{liveliness.ROOT}/{domain}/**", self._on_token, history=True))
        for topic in self._topics:
            key = keyexpr.data_key_any_hash(domain, topic.fqn, topic.type)
            self._handles.append(session.declare_subscriber(key, self._handler(topic)))
            token = identity.endpoint_token(liveliness.SUBSCRIPTION, eids(), topic.fqn, topic.type, topic.hash,
                                            topic.qos)
            self._handles.append(session.liveliness().declare_token(token))

    def undeclare(self) -> None:
        """Drop the subscriptions and tokens (their DELETE tells the graph at once)."""
        for handle in reversed(self._handles):
            handle.undeclare()
        self._handles.clear()

    def _handler(self, topic: Topic) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            self.take(topic, str(sample.key_expr), sample.payload.to_bytes(),
                      sample.attachment.to_bytes() if sample.attachment is not None else None)
        return on_sample

    def take(self, topic: Topic, key: str, payload: bytes, raw_attachment: bytes | None) -> None:
        """Check one received sample and hand it on, or refuse it with a reason (counted, logged on change)."""
        stats = self.stats[topic.segment.name]
        stats.received += 1
        result = self._check(topic, key, payload, raw_attachment)
        if isinstance(result, str):
            stats.refused += 1
            stats.by_reason[result.split(":")[0]] = stats.by_reason.get(result.split(":")[0], 0) + 1
            if result != stats.last_refusal:
                log.warning("zenoh command refused", segment=topic.segment.name, reason=result)
            stats.last_refusal = result
            return
        stats.accepted += 1
        if stats.last_refusal is not None:
            log.info("zenoh commands accepted again", segment=topic.segment.name)
            stats.last_refusal = None
        self._accept(topic, result)

    def _check(self, topic: Topic, key: str, payload: bytes, raw: bytes | None) -> dict[str, Value] | str:
        their_hash = key.rsplit("/", 1)[-1]
        if their_hash != topic.hash:
            return (f"type hash: the sender's {topic.type} is {their_hash}, gatewayd's ({self._store.distro}) "
                    f"{topic.hash}: set ros2.distro to the sender's distro")
        if raw is None:
            return "no attachment: not an rmw_zenoh publisher"
        try:
            att = attachment.decode(raw, self._fmt)
        except ValueError as exc:
            return f"attachment: {exc} (ros2.attachment is {self._fmt})"
        if not topic.segment.remote_write and not self.is_local(att.gid):
            return ("not from this board: the sender is not linked to gatewayd over loopback; set "
                    "remote_write: true on the segment to take commands from the network")
        try:
            msg = self._store.deserialize(topic.type, payload)
            return from_message(topic.binding, topic.segment, msg)
        except (ValueError, TypeError, IndexError) as exc:
            return f"message: {exc}"

    # -- who sent it ---------------------------------------------------------------------------------------

    def _on_token(self, sample: zenoh.Sample) -> None:
        token = str(sample.key_expr)
        parts = token.split("/")
        if len(parts) < 13 or parts[5] != liveliness.PUBLISHER:
            return
        gid = liveliness.gid(token)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._senders[gid] = parts[2]
            else:
                self._senders.pop(gid, None)

    def is_local(self, gid: bytes) -> bool:
        """Whether the publisher with this GID runs in a zenoh session linked to ours over loopback."""
        with self._lock:
            zid = self._senders.get(gid)
        if zid is None or self._session is None:
            return False
        return any(str(link.zid) == zid and loopback_locator(str(link.dst)) for link in self._session.info.links())


def loopback_locator(locator: str) -> bool:
    """`tcp/127.0.0.1:7447`, `tcp/[::1]:7447`, `tcp/localhost:7447` → True."""
    host = locator.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
