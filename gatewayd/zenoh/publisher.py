"""The daemon's zenoh side: segments out to ROS 2 (rmw_zenoh's wire) and to the fleet, commands back in.

How it meets the poll loop: `observe(segment)` is the Gateway's observer (gatewayd.shm.segment.Segment
.observer), called on the event loop after every to_ros sample or quality change. It notes the segment's
latest (data, quality, stamp, seq) under a lock and wakes the worker thread - nothing else, so the fieldbus
path never waits for zenoh, a newer sample replaces one not yet sent (latest value wins; such a skipped
update is not a loss: the publisher's own sequence counts only what it sends), and a dead or slow router
costs the devices nothing. Zenoh puts use CongestionControl.DROP (rmw's default for KEEP_LAST), and a
sample nobody subscribes to (zenoh's matching status) is not even made, except on latched topics.

The worker thread owns the session: it opens it (a client retries with a backoff until its router answers),
declares the node's NN token, per to_ros topic a publisher (a zenoh-ext AdvancedPublisher with a cache of
`depth` samples where the mapping says transient_local) and its MP token, per to_device topic a subscription
(gatewayd.zenoh.commands), with a health segment a /diagnostics publisher (its DiagnosticArray: one status per
device and per bus, gatewayd.health, read from the health segment by this thread once a period; no bridge
node needed) and, with `fleet: {robot}`, the fleet queryables
(gatewayd.zenoh.queries). Then it turns noted samples into CDR + attachment puts and fleet values, and writes
accepted commands into their segments. Once open, zenoh itself reconnects to a router that went away and
re-declares everything.

Thread safety: the loop only calls `observe`, `start`, `stop` and `status`; the worker never touches gateway
state; the fleet `@status` query reaches Gateway.status() through `run_coroutine_threadsafe` on the loop.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from typing import Any

import structlog
import zenoh

from gatewayd import health
from gatewayd.drivers.backoff import Backoff
from gatewayd.errors import SegmentError
from gatewayd.model import Config, Direction, Quality, Ros2Settings, RosQos, Segment, Value, ZenohSettings
from gatewayd.ros.convert import diagnostic_array, to_message
from gatewayd.shm import client
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.peer import Peer
from gatewayd.shm.segment import Segment as ShmSegment
from gatewayd.zenoh import attachment, fleet, keyexpr, liveliness
from gatewayd.zenoh.commands import CommandIntake
from gatewayd.zenoh.queries import FleetQueries
from gatewayd.zenoh.session import open_session
from gatewayd.zenoh.topics import Topic, plan

log = structlog.get_logger()

Status = Callable[[], dict[str, Any]]
STATUS_TIMEOUT = 2.0  # seconds a fleet status query waits for the event loop
DIAGNOSTICS = ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", RosQos(depth=10))  # as the ROS nodes publish it


@dataclass(frozen=True, slots=True)
class Noted:
    """The latest of one segment as the observer saw it."""

    data: bytes
    quality: Quality
    stamp_ns: int
    seq: int


@dataclass(slots=True)
class _Out:
    """One to_ros topic's zenoh publisher, its GID and its own sample count."""

    topic: Topic
    publisher: Any
    gid: bytes
    count: int = 0
    sent_seq: int = 0  # the segment seq last published (a quality change alone is not a ROS sample)
    failing: str | None = None


@dataclass(slots=True)
class _HealthOut:
    """The /diagnostics publisher of the health segment: its plan, key and type, and once declared its
    publisher, GID and own sample count."""

    plan: health.HealthPlan
    key: str
    hash: str
    peer: Peer
    publisher: Any = None
    gid: bytes = b""
    count: int = 0
    due: float = 0.0  # time.monotonic() of the next put


@dataclass(slots=True)
class PublisherStats:
    """What `status` shows of the zenoh side."""

    opens: int = 0
    open_failures: int = 0
    samples: int = 0
    superseded: int = 0
    failures: int = 0
    fleet_values: int = 0
    commands_written: int = 0
    command_failures: int = 0
    last_error: str | None = None
    skipped: list[str] = field(default_factory=list)


class ZenohPublisher:
    """Publishes a map's segments over zenoh as rmw_zenoh does; see the module docstring for the contract."""

    def __init__(self, config: Config, status: Status | None = None, *, package: str | None = None,
                 retry_min: float = 0.5, retry_max: float = 10.0) -> None:
        if config.zenoh is None:
            raise ValueError("the map has no zenoh: section")
        self._status = status
        self._package = package
        self.enabled = True  # False after a reload to a map without zenoh: (observe then only notes)
        self._configure(config, config.zenoh)
        self._lock = threading.Lock()
        self._pending: dict[str, Noted] = {}
        self._commands: deque[tuple[Topic, dict[str, Value]]] = deque()
        self._wake = threading.Event()
        self._woken = False  # the worker was woken and has not taken the batch yet
        # Segments whose samples someone wants now: a subscriber matches one of their publishers (zenoh's
        # matching status, kept by listeners on zenoh's threads), or a latched topic's cache keeps them.
        self._wanted: set[str] = set()
        self._matching: dict[tuple[str, str], bool] = {}
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._backoff = Backoff(retry_min, retry_max)
        self._session: zenoh.Session | None = None
        self._outs: dict[str, _Out] = {}
        self._fleet_pubs: dict[str, Any] = {}
        self._tokens: list[Any] = []
        self._listeners: list[Any] = []
        self._intake: CommandIntake | None = None
        self._queries: FleetQueries | None = None
        self.identity: liveliness.NodeIdentity | None = None
        self.connected = threading.Event()  # set once the session is open and everything declared

    def _configure(self, config: Config, settings: ZenohSettings) -> None:
        """What to publish and subscribe for a map: resolved once, before any IO."""
        self.settings = settings
        self.config = config
        self.stats = PublisherStats()
        self._ros2: Ros2Settings | None = settings.ros2
        self._topics: list[Topic] = []
        self._health: _HealthOut | None = None
        if self._ros2 is not None:
            package = self._package or self._ros2.package
            self._store, self._topics, self.stats.skipped = plan(config, self._ros2, package)
            for reason in self.stats.skipped:
                log.warning("segment not on ROS 2 over zenoh", reason=reason)
            health_plan = health.plan_of(config)
            if health_plan is not None:
                fqn, msgtype, _ = DIAGNOSTICS
                type_hash = self._store.hash(msgtype)
                key = keyexpr.data_key(self._ros2.domain_id, fqn, msgtype, type_hash)
                peer = Peer(health_plan.segment.name, layout_of(health_plan.segment))
                self._health = _HealthOut(health_plan, key, type_hash, peer)
        self._fleet: dict[str, tuple[str, Segment, Layout]] = {}
        if settings.robot is not None:
            self._fleet = {s.name: (keyexpr.fleet_key(settings.robot, d.name, s.name), s, layout_of(s))
                           for d, s in config.segments() if s.direction is Direction.TO_ROS}

    # -- the loop's side -----------------------------------------------------------------------------------

    def observe(self, segment: ShmSegment) -> None:
        """The Gateway's observer: note the segment's latest and wake the worker (never blocks on zenoh)."""
        noted = Noted(segment.data, segment.quality, segment.stamp_ns, segment.seq)
        name = segment.name
        with self._lock:
            if name in self._pending and name in self._wanted:
                self.stats.superseded += 1
            self._pending[name] = noted
            wake = name in self._wanted and not self._woken
            self._woken |= wake
        if wake:  # one wake-up per batch, and none for a sample nobody subscribes to (or no router)
            self._wake.set()

    async def start(self) -> None:
        """Start the worker thread (it opens the session; a router that is not there yet is retried)."""
        self._loop = asyncio.get_running_loop()
        self._stopping.clear()
        self._thread = threading.Thread(target=self._run, name="gatewayd-zenoh", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """Undeclare everything (the graph sees the node go at once) and close the session."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 10.0)
            self._thread = None

    async def reload(self, config: Config) -> None:
        """A new map (SIGHUP): the session is closed and opened again for the new topics; a map without
        `zenoh:` leaves the publisher inert (turning zenoh on needs a restart: the Gateway has no observer)."""
        await self.stop()
        with self._lock:
            self._pending.clear()
        if config.zenoh is None:
            self.enabled = False
            log.info("zenoh off after reload")
            return
        self.enabled = True
        self._configure(config, config.zenoh)
        await self.start()

    def status(self) -> dict[str, Any]:
        """The zenoh side for `gatewayctl status`."""
        s = self.stats
        out: dict[str, Any] = {
            "connected": self.connected.is_set(), "mode": self.settings.mode, "opens": s.opens,
            "open_failures": s.open_failures, "samples": s.samples, "superseded": s.superseded,
            "failures": s.failures, "fleet_values": s.fleet_values, "commands_written": s.commands_written,
            "command_failures": s.command_failures, "last_error": s.last_error, "skipped": list(s.skipped),
            "topics": {t.segment.name: t.key for t in self._topics},
        }
        if self.identity is not None:
            out["zid"] = self.identity.zid
        if self._intake is not None:
            out["commands"] = {n: {"received": c.received, "accepted": c.accepted, "refused": c.refused,
                                   "last_refusal": c.last_refusal} for n, c in self._intake.stats.items()}
        return out

    def _loop_status(self) -> dict[str, Any]:
        """Gateway.status() run on the event loop, from a zenoh thread (the loop alone owns gateway state)."""
        if self._status is None or self._loop is None:
            raise RuntimeError("no status source")
        status = self._status

        async def call() -> dict[str, Any]:
            return status()

        try:
            return asyncio.run_coroutine_threadsafe(call(), self._loop).result(STATUS_TIMEOUT)
        except FutureTimeout:
            raise RuntimeError(f"the event loop did not answer within {STATUS_TIMEOUT:g} s") from None

    # -- the worker thread ---------------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                if self._session is None:
                    if not self._open():
                        self._stopping.wait(self._backoff.next_delay())
                    continue
                self._wake.wait(self._health_wait())
                self._wake.clear()
                with self._lock:
                    self._woken = False
                self._drain()
                self._put_health()
        finally:
            self._close()

    def _open(self) -> bool:
        try:
            session = open_session(self.settings)
        except zenoh.ZError as exc:
            self.stats.open_failures += 1
            if self.stats.last_error != str(exc):
                log.warning("zenoh session not open yet; retrying", error=str(exc),
                            connect=list(self.settings.connect))
            self.stats.last_error = str(exc)
            return False
        self._session = session
        self._backoff.reset()
        self.stats.opens += 1
        self.stats.last_error = None
        self._declare(session)
        self.connected.set()
        log.info("zenoh session open", zid=str(session.zid()), mode=self.settings.mode,
                 topics=len(self._topics), fleet=self.settings.robot)
        self._wake.set()  # publish what was noted while connecting
        return True

    def _declare(self, session: zenoh.Session) -> None:
        ros2 = self._ros2
        if ros2 is not None:
            ident = liveliness.NodeIdentity(ros2.domain_id, str(session.zid()), 0, ros2.namespace, ros2.node)
            self.identity = ident
            self._tokens.append(session.liveliness().declare_token(ident.node_token()))
            eids = iter(range(1, 1 << 31))
            for topic in self._topics:
                if topic.direction is Direction.TO_ROS:
                    token = ident.endpoint_token(liveliness.PUBLISHER, next(eids), topic.fqn, topic.type,
                                                 topic.hash, topic.qos)
                    publisher = self._publisher(session, topic)
                    self._outs[topic.segment.name] = _Out(topic, publisher, liveliness.gid(token))
                    self._watch(topic.segment.name, "ros", publisher)
                    self._tokens.append(session.liveliness().declare_token(token))
            if self._health is not None:
                fqn, msgtype, qos = DIAGNOSTICS
                h = self._health
                token = ident.endpoint_token(liveliness.PUBLISHER, next(eids), fqn, msgtype, h.hash, qos)
                h.publisher = session.declare_publisher(h.key, congestion_control=zenoh.CongestionControl.DROP)
                h.gid = liveliness.gid(token)
                self._watch(h.plan.segment.name, "ros", h.publisher)
                self._tokens.append(session.liveliness().declare_token(token))
            intake = CommandIntake([t for t in self._topics if t.direction is Direction.TO_DEVICE], self._store,
                                   ros2.attachment, self._accept)
            intake.declare(session, ident, lambda: next(eids), ros2.domain_id)
            self._intake = intake
        for name, (key, _, _) in self._fleet.items():
            self._fleet_pubs[name] = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
            self._watch(name, "fleet", self._fleet_pubs[name])
        if self.settings.robot is not None:
            self._queries = FleetQueries(self.config, self.settings.robot,
                                         self._loop_status if self._status is not None else None)
            self._queries.declare(session)

    def _watch(self, name: str, role: str, publisher: Any) -> None:
        """Keep `name` in `_wanted` while a subscriber matches the publisher (always for an AdvancedPublisher)."""
        if not isinstance(publisher, zenoh.Publisher):
            self._set_matching(name, role, True)
            return

        def changed(status: zenoh.MatchingStatus) -> None:
            self._set_matching(name, role, status.matching)

        self._listeners.append(publisher.declare_matching_listener(changed))
        self._set_matching(name, role, _matching(publisher))

    def _set_matching(self, name: str, role: str, matching: bool) -> None:
        with self._lock:
            self._matching[(name, role)] = matching
            wanted = any(m for (n, _), m in self._matching.items() if n == name)
            if wanted and name not in self._wanted:
                self._wanted.add(name)
                self._woken = True
                self._wake.set()  # a subscriber came: send the latest noted sample at once
            elif not wanted:
                self._wanted.discard(name)

    @staticmethod
    def _publisher(session: zenoh.Session, topic: Topic) -> Any:
        drop = zenoh.CongestionControl.DROP
        if topic.qos.durability != "transient_local":
            return session.declare_publisher(topic.key, congestion_control=drop)
        from zenoh import ext  # rmw_zenoh's latching: an AdvancedPublisher with a cache (unstable API in Python)

        reliable = topic.qos.reliability == "reliable"
        miss = ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5) if reliable else None
        return ext.declare_advanced_publisher(session, topic.key, congestion_control=drop,
                                              cache=ext.CacheConfig(max_samples=topic.qos.depth),
                                              publisher_detection=True, sample_miss_detection=miss)

    def _drain(self) -> None:
        with self._lock:
            batch, self._pending = self._pending, {}
        for n, (name, noted) in enumerate(batch.items()):
            if n:
                time.sleep(0)  # hand the GIL back between samples: the loop waits at most one sample's work
            out = self._outs.get(name)
            if out is not None and noted.seq != out.sent_seq and noted.seq > 0 and _subscribed(out.publisher):
                self._send(out, noted)
            fleet_pub = self._fleet_pubs.get(name)
            if fleet_pub is not None and _subscribed(fleet_pub):
                self._push_fleet(name, noted)
        while self._commands:
            topic, values = self._commands.popleft()
            self._write(topic, values)

    def _send(self, out: _Out, noted: Noted) -> None:
        topic = out.topic
        try:
            values = topic.layout.unpack(noted.data)
            msg = to_message(topic.binding, values, noted.stamp_ns)
            payload = self._store.serialize(topic.type, msg)
        except (ValueError, TypeError, KeyError, OverflowError) as exc:
            self.stats.failures += 1
            if out.failing != str(exc):
                log.error("segment cannot be sent as its ROS message", segment=topic.segment.name, error=str(exc))
            out.failing = str(exc)
            return
        assert self._ros2 is not None
        out.count += 1
        att = attachment.encode(attachment.Attachment(out.count, noted.stamp_ns, out.gid), self._ros2.attachment)
        out.publisher.put(payload, attachment=att)
        out.sent_seq = noted.seq
        self.stats.samples += 1
        if out.failing is not None:
            log.info("segment sent as its ROS message again", segment=topic.segment.name)
            out.failing = None

    def _health_wait(self) -> float | None:
        """Seconds until the next /diagnostics put is due (None: no health segment)."""
        h = self._health
        if h is None or h.publisher is None:
            return None
        return max(0.0, h.due - time.monotonic())

    def _put_health(self) -> None:
        """Once a period, while someone listens: the health segment as diagnostic_msgs/DiagnosticArray on
        /diagnostics (every entry STALE with the reason when it cannot be read or gatewayd stopped)."""
        h = self._health
        now = time.monotonic()
        if h is None or h.publisher is None or now < h.due:
            return
        h.due = now + h.plan.period
        if not _subscribed(h.publisher):
            return
        try:
            sample = h.peer.read()
        except SegmentError as exc:
            statuses = health.diagnostics(h.plan, None, f"health segment: {exc}")
            stamp = time.time_ns()
        else:
            meta = sample.meta
            written = meta.update_wall_ns != 0
            silent = (time.monotonic_ns() - meta.heartbeat_mono_ns) / 1e9
            problem = health.problem_of(meta.quality, written, silent, health.silent_after(h.plan))
            statuses = health.diagnostics(h.plan, sample.values if written else None, problem)
            stamp = meta.update_wall_ns or time.time_ns()
        payload = self._store.serialize(DIAGNOSTICS[1], diagnostic_array(statuses, stamp))
        assert self._ros2 is not None
        h.count += 1
        att = attachment.encode(attachment.Attachment(h.count, stamp, h.gid), self._ros2.attachment)
        h.publisher.put(payload, attachment=att)
        self.stats.samples += 1

    def _push_fleet(self, name: str, noted: Noted) -> None:
        _, segment, layout = self._fleet[name]
        state = fleet.sample_state(segment, layout, noted.data, noted.quality, noted.seq, noted.stamp_ns)
        self._fleet_pubs[name].put(fleet.encode(state))
        self.stats.fleet_values += 1

    def _accept(self, topic: Topic, values: dict[str, Value]) -> None:
        """A checked command from a zenoh thread: queued for the worker (it may wait for the semaphore)."""
        self._commands.append((topic, values))
        self._wake.set()

    def _write(self, topic: Topic, values: dict[str, Value]) -> None:
        try:
            client.write(topic.segment.name, topic.layout, values)
        except (SegmentError, ValueError) as exc:
            self.stats.command_failures += 1
            log.error("zenoh command not written", segment=topic.segment.name, error=str(exc))
            return
        self.stats.commands_written += 1

    def _close(self) -> None:
        self.connected.clear()
        session, self._session = self._session, None
        if session is None:
            return
        if self._intake is not None:
            self._intake.undeclare()
        if self._queries is not None:
            self._queries.undeclare()
        for handle in [*self._listeners, *reversed(self._tokens)]:
            handle.undeclare()
        self._tokens.clear()
        self._listeners.clear()
        with self._lock:
            self._wanted.clear()
            self._matching.clear()
        for pub in [*self._outs.values()]:
            pub.publisher.undeclare()
        if self._health is not None and self._health.publisher is not None:
            self._health.publisher.undeclare()
            self._health.publisher = None
            self._health.peer.close()
        for fpub in self._fleet_pubs.values():
            fpub.undeclare()
        self._outs.clear()
        self._fleet_pubs.clear()
        self._intake = self._queries = None
        self.identity = None
        session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() unannotated
        log.info("zenoh session closed")


def _subscribed(publisher: Any) -> bool:
    """Whether a sample is worth making now: someone subscribes (zenoh's matching status, which a client learns
    from its router), or the publisher keeps a cache for late joiners (an AdvancedPublisher: always)."""
    return not isinstance(publisher, zenoh.Publisher) or _matching(publisher)


def _matching(publisher: zenoh.Publisher) -> bool:
    """The publisher's matching status (eclipse-zenoh returns a MatchingStatus, its stub says bool)."""
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))
