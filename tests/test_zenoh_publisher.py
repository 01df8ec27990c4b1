"""The zenoh publisher against a real Gateway and real segments, heard by a "ROS-like" zenoh peer.

Everything on 127.0.0.1, multicast scouting off in every session: a zenoh router (as rmw_zenohd:
`peers_failover_brokering` off) on a free port, gatewayd's publisher as a client of it, and on the ROS side a
peer that parses tokens with rmw_zenoh's rules (tests/test_zenoh_wire.py's port of Entity::make), checks
attachments as rmw does and decodes payloads with rosbags' own store - not with the code under test. The
device is test_sampled's loopback motor, whose measured speed follows the commanded one.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from gatewayd import health
from gatewayd.ctl import remote
from gatewayd.errors import RemoteError
from gatewayd.model import (
    Bus,
    Config,
    Device,
    DeviceProtocol,
    Direction,
    Field,
    GatewaySettings,
    HealthSettings,
    Point,
    Prim,
    Quality,
    RosMapping,
    RosQos,
    Scalar,
    Segment,
    SerialBus,
    ZenohSettings,
)
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.snapshot import segment_state
from gatewayd.zenoh import attachment, liveliness
from gatewayd.zenoh.publisher import ZenohPublisher
from tests.test_sampled import LoopbackBus
from tests.test_zenoh_wire import parse_token

ROS = get_typestore(Stores.ROS2_JAZZY)
F64MA = ("std_msgs::msg::dds_::Float64MultiArray_/"
         "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f")
F64 = "std_msgs::msg::dds_::Float64_/RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"
DIAG_HASH = "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"  # rosbags' jazzy hash
_count = iter(range(1_000_000))


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def zconfig(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    """A loopback-only test session: multicast and gossip scouting off."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("timestamping/enabled", "true")
    if mode == "router":
        cfg.insert_json5("routing/router/peers_failover_brokering", "false")  # as rmw_zenohd
    return cfg


@dataclass
class RosSide:
    """A ROS-like peer: the graph it saw and the samples it heard, parsed as rmw_zenoh does."""

    session: zenoh.Session
    tokens: list[tuple[str, zenoh.SampleKind]] = field(default_factory=list)
    samples: dict[str, list[tuple[bytes, bytes | None]]] = field(default_factory=dict)
    handles: list[Any] = field(default_factory=list)
    declared: dict[str, Any] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def watch_graph(self, domain: int = 0) -> None:
        def on_token(s: zenoh.Sample) -> None:
            with self.lock:
                self.tokens.append((str(s.key_expr), s.kind))
        self.handles.append(self.session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", on_token,
                                                                          history=True))

    def hear(self, key: str) -> list[tuple[bytes, bytes | None]]:
        heard: list[tuple[bytes, bytes | None]] = self.samples.setdefault(key, [])

        def on_sample(s: zenoh.Sample) -> None:
            with self.lock:
                heard.append((s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else None))
        self.handles.append(self.session.declare_subscriber(key, on_sample))
        return heard

    def alive(self) -> set[str]:
        """Tokens put and not deleted since."""
        live: set[str] = set()
        with self.lock:
            for key, kind in self.tokens:
                (live.add if kind == zenoh.SampleKind.PUT else live.discard)(key)
        return live


@dataclass
class Net:
    """The loopback zenoh network of one test."""

    port: int
    router: zenoh.Session | None = None
    peers: list[zenoh.Session] = field(default_factory=list)

    @property
    def locator(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def start_router(self) -> None:
        self.router = zenoh.open(zconfig("router", [self.locator], []))

    def stop_router(self) -> None:
        if self.router is not None:
            self.router.close()  # type: ignore[no-untyped-call]
            self.router = None

    def ros_side(self, connect: str | None = None) -> RosSide:
        session = zenoh.open(zconfig("peer", [], [connect or self.locator]))
        self.peers.append(session)
        return RosSide(session)


@pytest.fixture
def net() -> Iterator[Net]:
    n = Net(free_port())
    n.start_router()
    yield n
    for p in n.peers:
        p.close()  # type: ignore[no-untyped-call]
    n.stop_router()


def motor_config(tag: str, zenoh_settings: ZenohSettings, *, remote_write: bool = True,
                 durability: str = "volatile", deadman: float | None = None) -> Config:
    """The loopback motor with a ROS mapping on both segments, and a zenoh section."""
    qos = RosQos(depth=1, durability=durability)
    state = Segment(f"{tag}_state", Direction.TO_ROS, (
        Field("speed", Scalar(Prim.REAL), point=Point("speed")),
        Field("ticks", Scalar(Prim.UDINT), point=Point("ticks")),
    ), stale_after=0.5, ros=RosMapping(topic="motor_state", type="std_msgs/Float64MultiArray", qos=qos))
    cmd = Segment(f"{tag}_cmd", Direction.TO_DEVICE, (
        Field("setpoint", Scalar(Prim.REAL), point=Point("setpoint"), minimum=-2.0, maximum=2.0, safe=0.0),
    ), ros=RosMapping(topic="motor_cmd", type="std_msgs/Float64"), remote_write=remote_write, deadman=deadman)
    device = Device("motor", "loop", 1, 0.02, (state, cmd), protocol=DeviceProtocol("loopback"), timeout=0.2)
    bus = SerialBus("loop", "/dev/null", backoff_min=0.05, backoff_max=0.1)
    gateway = GatewaySettings(health=HealthSettings(f"{tag}_health", 0.1))  # a health segment of the test's own
    return Config(Path("test.yaml"), gateway, (bus,), (device,), zenoh=zenoh_settings)


@dataclass
class Daemon:
    """A Gateway and its zenoh publisher, wired as the daemon wires them."""

    config: Config
    gateway: Gateway
    publisher: ZenohPublisher
    buses: list[LoopbackBus]

    @property
    def state(self) -> Segment:
        return self.config.devices[0].segments[0]

    @property
    def cmd(self) -> Segment:
        return self.config.devices[0].segments[1]


@pytest.fixture
async def daemon() -> AsyncIterator[Callable[..., Any]]:
    made: list[Daemon] = []

    async def start(settings: ZenohSettings, **kw: Any) -> Daemon:
        config = motor_config(f"t_zen{os.getpid()}_{next(_count)}", settings, **kw)
        buses: list[LoopbackBus] = []

        def factory(bus: Bus) -> LoopbackBus:
            buses.append(LoopbackBus(bus))
            return buses[-1]

        gateway: Gateway | None = None
        publisher = ZenohPublisher(config, status=lambda: gateway.status() if gateway else {},
                                   retry_min=0.05, retry_max=0.2)
        await publisher.start()
        gateway = Gateway(config, sample_bus_factory=factory, observer=publisher.observe)
        await gateway.start()
        d = Daemon(config, gateway, publisher, buses)
        made.append(d)
        return d

    yield start
    for d in made:
        await d.gateway.stop()
        await d.publisher.stop()
        for _, segment in d.config.segments():
            client.unlink(segment.name)
        for name in health.segment_names(d.config):
            client.unlink(name)


def settings_for(net: Net, **kw: Any) -> ZenohSettings:
    from gatewayd.model import Ros2Settings

    ros2 = Ros2Settings(domain_id=0, node="gatewayd", namespace="/robot1", distro="jazzy",
                        attachment=kw.pop("attachment", "compact"))
    return ZenohSettings(mode=kw.pop("mode", "client"), connect=(net.locator,), listen=kw.pop("listen", ()),
                         ros2=ros2, robot=kw.pop("robot", "robot1"))


async def until(ok: Callable[[], bool], timeout: float = 10.0) -> None:
    """Wait for a condition, bounded (these are integration tests over real sockets)."""
    deadline = time.monotonic() + timeout
    while not ok():
        assert time.monotonic() < deadline, "condition not reached in time"
        await asyncio.sleep(0.01)


def read(segment: Segment) -> tuple[dict[str, Any], client.Meta]:
    reading = client.read(segment.name, layout_of(segment))
    return layout_of(segment).unpack(reading.data), reading.meta


# ---------------------------------------------------------------------------------------------------------------
# ROS 2 out


async def test_ros_side_sees_the_node_its_publisher_and_every_sample(net: Net, daemon: Any) -> None:
    """NN and MP tokens parse by rmw's rules; samples carry 33-byte attachments counting 1, 2, 3 with the
    publisher's GID; the CDR decodes with rosbags to the segment's values."""
    ros = net.ros_side()
    ros.watch_graph()
    heard = ros.hear(f"0/robot1/motor_state/{F64MA}")
    d = await daemon(settings_for(net))
    await until(lambda: len(heard) >= 5)
    entities = [parse_token(t) for t in ros.alive()]
    nodes = [e for e in entities if e.kind == "NN"]
    pubs = [e for e in entities if e.kind == "MP"]
    subs = [e for e in entities if e.kind == "MS"]
    assert [(n.namespace, n.node) for n in nodes] == [("/robot1", "gatewayd")]
    assert sorted((p.topic, p.type, p.qos[:4] if p.qos else None) for p in pubs) == [
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", (1, 2, 1, 10)),  # reliable, volatile, depth 10
        ("/robot1/motor_state", "std_msgs/msg/Float64MultiArray", (1, 2, 1, 1))]
    assert [(s.topic, s.type) for s in subs] == [("/robot1/motor_cmd", "std_msgs/msg/Float64")]
    assert len({e.zid for e in entities}) == 1
    mp_token = next(t for t in ros.alive() if "/MP/" in t and "motor_state" in t)
    with ros.lock:
        got = list(heard)
    atts = [attachment.decode(a or b"", "compact") for _, a in got]
    assert all(a is not None and len(a) == 33 for _, a in got)
    assert [a.seq for a in atts] == list(range(1, len(atts) + 1))  # the publisher's own count, from 1
    assert {a.gid for a in atts} == {liveliness.gid(mp_token)}
    assert all(abs(a.stamp_ns - time.time_ns()) < 60e9 for a in atts)
    msgs = [ROS.deserialize_cdr(p, "std_msgs/msg/Float64MultiArray") for p, _ in got]
    ticks = [int(m.data[1]) for m in msgs]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)  # every sample new, in order
    values, _ = read(d.state)
    await until(lambda: int(ROS.deserialize_cdr(heard[-1][0], "std_msgs/msg/Float64MultiArray").data[1])
                >= values["ticks"])


async def test_device_and_bus_health_on_diagnostics_without_a_bridge_node(net: Net, daemon: Any) -> None:
    """/diagnostics over zenoh: a DiagnosticArray (rosbags decodes it) with one status per device and per bus from
    the health segment, under the rmw key of its type hash; the device's loss shows as ERROR with its reason."""
    ros = net.ros_side()
    ros.watch_graph()
    heard = ros.hear(f"0/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/{DIAG_HASH}")
    d = await daemon(settings_for(net))

    def statuses() -> dict[str, Any]:
        with ros.lock:
            last = heard[-1][0] if heard else None
        if last is None:
            return {}
        array = ROS.deserialize_cdr(last, "diagnostic_msgs/msg/DiagnosticArray")
        return {s.name: s for s in array.status}

    await until(lambda: statuses().get("gatewayd/motor") is not None
                and statuses()["gatewayd/motor"].message == "GOOD")
    motor, loop = statuses()["gatewayd/motor"], statuses()["gatewayd/bus/loop"]
    assert motor.level == health.OK and loop.level == health.OK and loop.message == "up"
    assert motor.hardware_id == "loopback on loop (/dev/null)" and loop.hardware_id == "/dev/null"
    values = {kv.key: kv.value for kv in motor.values}
    assert values["state"] == "GOOD" and values["poll_ms"] == "20" and int(values["polls"]) > 0
    att = attachment.decode(heard[-1][1] or b"", "compact")
    mp = next(t for t in ros.alive() if "/MP/" in t and "diagnostics" in t)
    assert att is not None and att.gid == liveliness.gid(mp)
    d.buses[0].unplugged = True
    await until(lambda: statuses()["gatewayd/motor"].level == health.ERROR)
    motor = statuses()["gatewayd/motor"]
    # The reason is the loss ("bus gone"), or, once a reconnect was tried before this picture, why it failed.
    reason = {kv.key: kv.value for kv in motor.values}["last_error"]
    assert reason in ("loopback: bus gone", "loopback: port not there"), reason
    assert motor.message == f"COMM_LOST: {reason}", motor.message
    await d.gateway.stop()  # the health segment says COMM_LOST: every entry STALE, "gatewayd stopped"
    await until(lambda: statuses()["gatewayd/bus/loop"].level == health.STALE)
    assert {s.message for s in statuses().values()} == {"gatewayd stopped"}


async def test_stopping_deletes_the_tokens(net: Net, daemon: Any) -> None:
    """The node leaves `ros2 node list` when gatewayd stops: its NN token is deleted, not left to a lease."""
    ros = net.ros_side()
    ros.watch_graph()
    d = await daemon(settings_for(net))
    await until(lambda: any("/NN/" in t for t in ros.alive()))
    await d.publisher.stop()
    await until(lambda: not ros.alive())
    assert any(kind == zenoh.SampleKind.DELETE and "/NN/" in key for key, kind in ros.tokens)


async def test_keyed_attachment_when_configured(net: Net, daemon: Any) -> None:
    """`attachment: keyed` (Jazzy 0.2.0-0.2.3) sends the 77-byte format, counting from 1 as well."""
    ros = net.ros_side()
    heard = ros.hear(f"0/robot1/motor_state/{F64MA}")
    await daemon(settings_for(net, attachment="keyed"))
    await until(lambda: len(heard) >= 2)
    first = attachment.decode(heard[0][1] or b"", "keyed")
    assert len(heard[0][1] or b"") == 77 and first.seq == 1


async def test_transient_local_topic_gives_a_late_joiner_the_last_sample(net: Net, daemon: Any) -> None:
    """A latched mapping is an AdvancedPublisher with a cache: a subscriber that joins later (as rmw_zenoh's
    TRANSIENT_LOCAL subscriber does) receives the last sample, attachment intact."""
    from zenoh import ext

    d = await daemon(settings_for(net), durability="transient_local")
    await until(lambda: d.publisher.stats.samples >= 3)
    ros = net.ros_side()
    got: list[zenoh.Sample] = []
    sub = ext.declare_advanced_subscriber(ros.session, f"0/robot1/motor_state/{F64MA}", got.append,
                                          history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1))
    ros.handles.append(sub)
    await until(lambda: len(got) >= 1)
    first = got[0]
    assert first.attachment is not None and attachment.decode(first.attachment.to_bytes()).seq >= 1
    ROS.deserialize_cdr(first.payload.to_bytes(), "std_msgs/msg/Float64MultiArray")


# ---------------------------------------------------------------------------------------------------------------
# ROS 2 in


def ros_command(ros: RosSide, value: float, *, key: str | None = None, fmt: str | None = "compact",
                seq: int = 1) -> bytes:
    """Publish a Float64 command as an rmw_zenoh node would (its MP token declared first); its GID."""
    token = (f"@ros2_lv/0/{ros.session.zid()}/0/1/MP/%/%robot1/teleop/%robot1%motor_cmd/{F64}/1:2:1,10:,:,:,,")
    if token not in ros.declared:
        ros.declared[token] = ros.session.liveliness().declare_token(token)
    gid = liveliness.gid(token)
    payload = bytes(ROS.serialize_cdr(ROS.types["std_msgs/msg/Float64"](data=value), "std_msgs/msg/Float64"))
    att = attachment.encode(attachment.Attachment(seq, time.time_ns(), gid), fmt) if fmt else None
    ros.session.put(key or f"0/robot1/motor_cmd/{F64}", payload, attachment=att)
    return gid


async def test_a_ros_command_reaches_the_device_as_any_writer(net: Net, daemon: Any) -> None:
    """A Float64 on /robot1/motor_cmd is written into the segment (writer seq advanced) and the motor's speed
    follows it; out of range it is clamped by the runtime, as for a shm writer."""
    d = await daemon(settings_for(net))
    await until(d.publisher.connected.is_set)
    ros = net.ros_side()
    _, before = read(d.cmd)
    await until(lambda: ros_command(ros, 1.5) is not None and read(d.state)[0]["speed"] == pytest.approx(1.5))
    _, after = read(d.cmd)
    assert after.writer_seq > before.writer_seq
    ros_command(ros, 9.0, seq=2)
    await until(lambda: read(d.state)[0]["speed"] == pytest.approx(2.0))  # clamped to maximum 2.0
    motor = d.buses[0].devices[0]
    assert motor.commands and motor.commands[-1][1]["setpoint"] == pytest.approx(2.0)


async def test_the_deadman_guards_zenoh_commands_as_any_writer(net: Net, daemon: Any) -> None:
    """Commands flowing keep the deadman satisfied; when the ROS publisher stops, the device is halted."""
    d = await daemon(settings_for(net), deadman=0.5)
    await until(d.publisher.connected.is_set)
    ros = net.ros_side()
    motor = None
    for seq in range(1, 200):  # a ROS node publishing at 50 Hz, bounded
        ros_command(ros, 1.0, seq=seq)
        await asyncio.sleep(0.02)
        motor = d.buses[0].devices[0] if d.buses and d.buses[0].devices else None
        if motor is not None and read(d.state)[0]["speed"] == pytest.approx(1.0) and seq > 30:
            break
    assert motor is not None and not motor.halts  # the 0.5 s deadman never fired while commands flowed
    await until(lambda: bool(motor.halts))  # the publisher stopped: the runtime halts the device
    await until(lambda: read(d.state)[0]["speed"] == pytest.approx(0.0))


async def test_bad_commands_are_refused_with_their_reason(net: Net, daemon: Any) -> None:
    """Another type hash, no attachment, the other attachment format, a short payload: each refused, none
    written, the reason counted."""
    d = await daemon(settings_for(net))
    await until(d.publisher.connected.is_set)
    ros = net.ros_side()
    _, before = read(d.cmd)
    other = f"0/robot1/motor_cmd/std_msgs::msg::dds_::Float64_/RIHS01_{'0' * 64}"
    intake = d.publisher._intake
    assert intake is not None
    stats = intake.stats[d.cmd.name]

    async def refused(n: int) -> None:
        await until(lambda: stats.refused >= n)

    ros_command(ros, 1.0, key=other)
    await refused(1)
    ros_command(ros, 1.0, fmt=None)
    await refused(2)
    ros_command(ros, 1.0, fmt="keyed")
    await refused(3)
    ros.session.put(f"0/robot1/motor_cmd/{F64}", b"\x00\x01\x00\x00\x01",
                    attachment=attachment.encode(attachment.Attachment(1, 1, bytes(16))))
    await refused(4)
    assert set(stats.by_reason) == {"type hash", "no attachment", "attachment", "message"}
    assert stats.accepted == 0
    assert read(d.cmd)[1].writer_seq == before.writer_seq


async def test_without_remote_write_a_sender_through_the_router_is_refused(net: Net, daemon: Any) -> None:
    """Through a router no sender is known to be on this board: only remote_write segments take its commands."""
    d = await daemon(settings_for(net), remote_write=False)
    await until(d.publisher.connected.is_set)
    ros = net.ros_side()
    intake = d.publisher._intake
    assert intake is not None
    stats = intake.stats[d.cmd.name]
    await until(lambda: ros_command(ros, 1.0) is not None and stats.refused >= 1)
    assert stats.last_refusal is not None and stats.last_refusal.startswith("not from this board")
    assert stats.accepted == 0


async def test_without_remote_write_a_peer_linked_over_loopback_may_write(net: Net, daemon: Any) -> None:
    """In peer mode a ROS node on this board links to gatewayd directly over loopback: it is local."""
    port = free_port()
    d = await daemon(settings_for(net, mode="peer", listen=(f"tcp/127.0.0.1:{port}",)), remote_write=False)
    await until(d.publisher.connected.is_set)
    ros = net.ros_side(connect=f"tcp/127.0.0.1:{port}")
    await until(lambda: ros_command(ros, -1.25) is not None and read(d.state)[0]["speed"] == pytest.approx(-1.25))
    intake = d.publisher._intake
    assert intake is not None and intake.stats[d.cmd.name].accepted >= 1


# ---------------------------------------------------------------------------------------------------------------
# A router that is not there, goes away and returns


async def test_a_router_that_goes_and_returns(net: Net, daemon: Any) -> None:
    """The devices poll on while the router is gone; when it returns the tokens are back and samples flow on,
    the publisher's sequence continuing (no restart from 1)."""
    ros = net.ros_side()
    heard = ros.hear(f"0/robot1/motor_state/{F64MA}")
    d = await daemon(settings_for(net))
    await until(lambda: len(heard) >= 3)
    net.stop_router()
    last_before = attachment.decode(heard[-1][1] or b"").seq
    _, meta = read(d.state)
    await until(lambda: read(d.state)[1].seq >= meta.seq + 10)  # the poll loop does not notice
    assert read(d.state)[1].quality is Quality.GOOD
    net.start_router()
    ros2 = net.ros_side()
    ros2.watch_graph()
    heard2 = ros2.hear(f"0/robot1/motor_state/{F64MA}")
    await until(lambda: len(heard2) >= 3 and any("/NN/" in t for t in ros2.alive()), timeout=30)
    assert attachment.decode(heard2[0][1] or b"").seq > last_before


async def test_no_router_at_start_is_retried_off_the_loop(net: Net, daemon: Any) -> None:
    """gatewayd starts and polls with no router; the publisher connects when one appears."""
    net.stop_router()
    d = await daemon(settings_for(net))
    await until(lambda: read(d.state)[1].quality is Quality.GOOD)
    await until(lambda: d.publisher.stats.open_failures >= 2)
    assert not d.publisher.connected.is_set()
    net.start_router()
    ros = net.ros_side()
    heard = ros.hear(f"0/robot1/motor_state/{F64MA}")
    await until(lambda: len(heard) >= 3, timeout=30)
    seqs = [attachment.decode(a or b"").seq for _, a in heard[:3]]
    assert seqs == list(range(seqs[0], seqs[0] + 3))  # counting on from what was sent before we listened


# ---------------------------------------------------------------------------------------------------------------
# The fleet


async def test_fleet_values_and_queries(net: Net, daemon: Any) -> None:
    """Every update as a dump-shaped value under gatewayd/robot1/motor/<segment>; the queryables answer
    dump and status, and `gatewayctl --remote` reads them."""
    ros = net.ros_side()
    d = await daemon(settings_for(net))
    values = ros.hear(f"gatewayd/robot1/motor/{d.state.name}")
    await until(lambda: len(values) >= 2)
    pushed = json.loads(values[-1][0])
    assert set(pushed) == set(segment_state(d.state))  # the same keys as `dump --json`
    assert pushed["quality"] == "GOOD" and set(pushed["fields"]) == {"speed", "ticks"}
    tool = replace(d.config.zenoh, listen=()) if d.config.zenoh else None
    assert tool is not None
    dumped = await asyncio.to_thread(remote.dump, tool, "robot1", "motor")
    assert dumped["device"] == "motor" and set(dumped["segments"]) == {d.state.name, d.cmd.name}
    assert dumped["segments"][d.cmd.name]["direction"] == "to_device"
    status = await asyncio.to_thread(remote.status, tool, "robot1")
    assert status["devices"]["motor"]["state"] == "GOOD"
    replies = [json.loads(r.ok.payload.to_bytes()) for r in ros.session.get("gatewayd/robot1/motor/*", timeout=3)
               if r.ok is not None]
    assert sorted(r["direction"] for r in replies) == ["to_device", "to_ros"]
    with pytest.raises(RemoteError):
        await asyncio.to_thread(remote.dump, tool, "robot1", "nosuch", 1.0)


def test_np_is_what_rosbags_wants() -> None:
    """rosbags' numeric sequences are numpy arrays (a list would fail): the decoder above relies on it."""
    msg = ROS.types["std_msgs/msg/Float64MultiArray"](
        layout=ROS.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.array([1.0]))
    assert ROS.deserialize_cdr(ROS.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__).data.tolist() == [1.0]


async def test_reload_republishes_under_the_new_map(net: Net, daemon: Any) -> None:
    """A reload with another topic: the old MP token goes, the new one comes, samples flow on the new key."""
    ros = net.ros_side()
    ros.watch_graph()
    d = await daemon(settings_for(net))
    await until(lambda: any("%robot1%motor_state/" in t for t in ros.alive()))
    state = replace(d.state, ros=RosMapping(topic="speed_and_ticks", type="std_msgs/Float64MultiArray"))
    device = replace(d.config.devices[0], segments=(state, d.cmd))
    new = replace(d.config, devices=(device,))
    heard = ros.hear(f"0/robot1/speed_and_ticks/{F64MA}")
    await d.publisher.reload(new)
    await d.gateway.reload(new)
    await until(lambda: len(heard) >= 2 and not any("%robot1%motor_state/" in t for t in ros.alive()))
    assert any("%robot1%speed_and_ticks/" in t for t in ros.alive())
    assert attachment.decode(heard[0][1] or b"").seq >= 1


async def test_nothing_is_made_for_nobody(net: Net, daemon: Any) -> None:
    """With no subscriber (zenoh's matching status) no sample is made or sent; one that comes gets samples."""
    d = await daemon(settings_for(net))
    await until(d.publisher.connected.is_set)
    _, meta = read(d.state)
    await until(lambda: read(d.state)[1].seq >= meta.seq + 10)
    assert d.publisher.stats.samples == 0 and d.publisher.stats.fleet_values == 0
    ros = net.ros_side()
    heard = ros.hear(f"0/robot1/motor_state/{F64MA}")
    await until(lambda: len(heard) >= 2)
    assert d.publisher.stats.fleet_values == 0  # still nobody on the fleet key
