"""rmw_zenoh's wire, byte for byte: key expressions, liveliness tokens, GIDs, attachments, CDR and type hashes.

The golden vectors are those of the interop reference (rmw_zenoh's design.md, real `ros2 topic info` output,
rmw's own XXH3); the token parser here is a port of rmw_zenoh's `Entity::make` and `keyexpr_to_qos`
(liveliness_utils.cpp) that the integration tests (test_zenoh_publisher.py) use as their "ROS side".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from gatewayd.model import RosQos
from gatewayd.zenoh import attachment, keyexpr, liveliness
from gatewayd.zenoh.typehash import NO_HASH, TypeStore

ZID = "aaf1f3ec0533196b696c20d0d217856e"
BATTERY_HASH = "RIHS01_4bee5dfce981c98faa6828b868307a0a73f992ed0789f374ee96c8f840e69741"
BATTERY_TOKEN = (f"@ros2_lv/0/{ZID}/0/1/MP/%/%robot1/fieldbus_gateway/%robot1%battery/"
                 f"sensor_msgs::msg::dds_::BatteryState_/{BATTERY_HASH}/1:2:1,10:,:,:,,")
BATTERY_GID = bytes.fromhex("7052064eb3756f4642a94936ea7655f3")
DESIGN_TOKEN = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
                "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
ROSOUT_TOKEN = ("@ros2_lv/0/1a2b3c4d5e6f708192a3b4c5d6e7f801/0/3/MP/%/%/talker/%rosout/rcl_interfaces::msg::dds_::Log_/"
                "RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac/:1:,1000:,:10,0:,,")
KINDS = {"NN", "MP", "MS", "SS", "SC"}


# ---------------------------------------------------------------------------------------------------------------
# The ROS side's parser (rmw_zenoh liveliness_utils.cpp), for these tests and the integration tests


@dataclass(frozen=True)
class Entity:
    """A token as rmw_zenoh's graph cache reads it."""

    domain: int
    zid: str
    nid: str
    eid: str
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str | None = None
    type: str | None = None
    hash: str | None = None
    qos: tuple[int | None, ...] | None = None


def parse_qos(text: str) -> tuple[int | None, ...]:
    """keyexpr_to_qos: 6 `:` parts; `,` sub-parts 2/2/2/3 from the third; each value empty or decimal."""
    parts = text.split(":")
    if len(parts) < 6:
        raise ValueError(f"QoS {text!r}: {len(parts)} ':' parts")
    fields: list[str] = [parts[0], parts[1]]
    for part, want in zip(parts[2:6], (2, 2, 2, 3), strict=True):
        sub = part.split(",")
        if len(sub) < want:
            raise ValueError(f"QoS {text!r}: {part!r} has {len(sub)} ',' parts, {want} needed")
        fields += sub[:want]
    for f in fields:
        if f and not f.isdigit():
            raise ValueError(f"QoS {text!r}: {f!r} is not a number")
    return tuple(int(f) if f else None for f in fields)


def parse_token(token: str) -> Entity:
    """Entity::make: what rmw_zenoh accepts as a graph entity; ValueError for what it rejects."""
    parts = token.split("/")
    if len(parts) < 9:
        raise ValueError("fewer than 9 chunks")
    if any(not p for p in parts):
        raise ValueError("an empty chunk")
    if parts[0] != "@ros2_lv":
        raise ValueError("not in @ros2_lv")
    if parts[5] not in KINDS:
        raise ValueError(f"unknown kind {parts[5]}")
    int(parts[1])
    head = (int(parts[1]), parts[2], parts[3], parts[4], parts[5], keyexpr.demangle(parts[6]),
            keyexpr.demangle(parts[7]), parts[8])
    if parts[5] == "NN":
        return Entity(*head)
    if len(parts) < 13:
        raise ValueError("an endpoint with fewer than 13 chunks")
    return Entity(*head, keyexpr.demangle(parts[9]), keyexpr.ros_type_name(parts[10]), parts[11], parse_qos(parts[12]))


# ---------------------------------------------------------------------------------------------------------------
# Key expressions


@pytest.mark.parametrize(("fqn", "msgtype", "key"), [
    ("/robot1/battery", "sensor_msgs/msg/BatteryState", f"0/robot1/battery/sensor_msgs::msg::dds_::BatteryState_/"
     f"{BATTERY_HASH}"),
    ("/robot1/plc/registers", "std_msgs/msg/Float64MultiArray", "0/robot1/plc/registers/std_msgs::msg::dds_::"
     "Float64MultiArray_/RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"),
    ("/robot1/cmd_vel", "geometry_msgs/msg/Twist", "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
     "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"),
    ("/chatter", "std_msgs/msg/String", "0/chatter/std_msgs::msg::dds_::String_/"
     "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"),
])
def test_data_keys_are_rmw_zenohs(fqn: str, msgtype: str, key: str) -> None:
    """The data key: domain, topic without its outer slashes (inner ones kept), DDS type name, RIHS01 hash."""
    store = TypeStore("jazzy")
    assert keyexpr.data_key(0, fqn, msgtype, store.hash(msgtype)) == key


def test_humble_keys_carry_no_hash() -> None:
    """Humble's rmw_zenoh writes TypeHashNotSupported where later releases put RIHS01."""
    store = TypeStore("humble")
    key = keyexpr.data_key(0, "/robot1/battery", "sensor_msgs/msg/BatteryState", store.hash("sensor_msgs/msg/"
                                                                                              "BatteryState"))
    assert key == "0/robot1/battery/sensor_msgs::msg::dds_::BatteryState_/TypeHashNotSupported"
    assert store.hash("std_msgs/msg/String") == NO_HASH


@pytest.mark.parametrize(("ns", "topic", "fqn"), [
    ("/robot1", "battery", "/robot1/battery"), ("/", "battery", "/battery"), ("/robot1", "/abs/x", "/abs/x"),
    ("/robot1", "~/diag", "/robot1/gatewayd/diag"), ("/", "~/diag", "/gatewayd/diag"), ("/a/b/", "c/", "/a/b/c"),
])
def test_topics_expand_as_rcl_does(ns: str, topic: str, fqn: str) -> None:
    """Relative names go under the namespace, `~/` under the node; absolute ones stay."""
    assert keyexpr.topic_fqn(ns, topic, "gatewayd") == fqn


@pytest.mark.parametrize("topic", ["", "/", "~", "~x", "a/~/b"])
def test_names_that_cannot_expand_are_refused(topic: str) -> None:
    """A name rmw could not turn into a key is an error, never a guessed key."""
    with pytest.raises(ValueError):
        keyexpr.topic_fqn("/robot1", topic, "gatewayd")


def test_dds_type_names_round_trip() -> None:
    """`pkg/msg/Name` ↔ `pkg::msg::dds_::Name_` (rmw's _demangle_if_ros_type)."""
    assert keyexpr.dds_type_name("sensor_msgs/msg/BatteryState") == "sensor_msgs::msg::dds_::BatteryState_"
    assert keyexpr.ros_type_name("sensor_msgs::msg::dds_::BatteryState_") == "sensor_msgs/msg/BatteryState"
    with pytest.raises(ValueError):
        keyexpr.dds_type_name("sensor_msgs/BatteryState")


def test_fleet_keys() -> None:
    """Fleet values under gatewayd/<robot>/<device>/<segment>; dump and status in verbatim `@` chunks."""
    assert keyexpr.fleet_key("robot1", "bms", "battery") == "gatewayd/robot1/bms/battery"
    assert keyexpr.status_key("robot1") == "gatewayd/robot1/@status"
    assert keyexpr.dump_key("robot1", "bms") == "gatewayd/robot1/@dump/bms"


# ---------------------------------------------------------------------------------------------------------------
# Tokens, QoS, GIDs


def test_the_reference_tokens_are_produced_exactly() -> None:
    """NN and MP tokens of the reference (§4.5) from the gateway's identity, and the MP token's GID."""
    ident = liveliness.NodeIdentity(0, ZID, 0, "/robot1", "fieldbus_gateway")
    assert ident.node_token() == f"@ros2_lv/0/{ZID}/0/0/NN/%/%robot1/fieldbus_gateway"
    token = ident.endpoint_token("MP", 1, "/robot1/battery", "sensor_msgs/msg/BatteryState", BATTERY_HASH,
                                 RosQos(depth=10, durability="volatile", reliability="reliable"))
    assert token == BATTERY_TOKEN
    assert liveliness.gid(token) == BATTERY_GID


def test_gid_of_the_design_md_token() -> None:
    """XXH3-128 of the token, low 64 bits then high 64 bits, little-endian: rmw's own value."""
    assert liveliness.gid(DESIGN_TOKEN).hex() == "ac170f31eadcd9ff0cd86d7a17907d1c"


@pytest.mark.parametrize(("qos", "text"), [
    (RosQos(10, "volatile", "reliable"), "1:2:1,10:,:,:,,"),
    (RosQos(5, "volatile", "best_effort"), "2:2:1,5:,:,:,,"),
    (RosQos(1, "transient_local", "reliable"), "1:1:1,1:,:,:,,"),
])
def test_qos_strings_are_explicit(qos: RosQos, text: str) -> None:
    """Reliability, durability, history and depth always written (rmw's defaults changed between releases)."""
    assert liveliness.qos_string(qos) == text
    rel, dur, hist, depth, *rest = parse_qos(text)
    assert (rel, dur, hist, depth) == (liveliness.RELIABILITY[qos.reliability],
                                       liveliness.DURABILITY[qos.durability], 1, qos.depth)
    assert rest == [None] * 7  # durations and liveliness: rmw's defaults (infinite, AUTOMATIC) in every release


@pytest.mark.parametrize("token", [BATTERY_TOKEN, DESIGN_TOKEN, ROSOUT_TOKEN,
                                   f"@ros2_lv/0/{ZID}/0/0/NN/%/%robot1/fieldbus_gateway"])
def test_rmws_parser_accepts_the_positive_controls(token: str) -> None:
    """The ported parser accepts our tokens and real ones (design.md, issue #643's /rosout)."""
    entity = parse_token(token)
    assert entity.domain in (0, 2)


@pytest.mark.parametrize("token", [
    f"@ros2_lv/0/{ZID}/0/0/NN/%/%robot1",  # 8 chunks
    f"@ros2_lv/0/{ZID}/0/0/NN//%robot1/gw",  # empty enclave
    f"@ros2_lv/0/{ZID}/0/1/XX/%/%/gw/%t/std_msgs::msg::dds_::String_/RIHS01_0/1:2:1,10:,:,:,,",  # kind
    f"@ros2_lv/0/{ZID}/0/1/MP/%/%/gw/%t/std_msgs::msg::dds_::String_",  # endpoint of 11 chunks
    f"@ros2_lv/0/{ZID}/0/1/MP/%/%/gw/%t/std_msgs::msg::dds_::String_/RIHS01_0/1:2:1,10:,:,",  # QoS parts
    f"@ros2_lv/0/{ZID}/0/1/MP/%/%/gw/%t/std_msgs::msg::dds_::String_/RIHS01_0/x:2:1,10:,:,:,,",  # QoS number
])
def test_rmws_parser_rejects_malformed_tokens(token: str) -> None:
    """Negative controls: the ported parser is strict where rmw is, so the positive results mean something."""
    with pytest.raises(ValueError):
        parse_token(token)


def test_endpoint_tokens_parse_back_to_what_was_declared() -> None:
    """Every field of an MS token survives rmw's parser: namespace, node, topic, type, hash, QoS."""
    ident = liveliness.NodeIdentity(7, ZID, 3, "/site/robot1", "gw")
    token = ident.endpoint_token("MS", 9, "/site/robot1/cmd", "geometry_msgs/msg/Twist", "RIHS01_ab",
                                 RosQos(1, "transient_local", "best_effort"))
    e = parse_token(token)
    assert (e.domain, e.zid, e.nid, e.eid, e.kind, e.enclave, e.namespace, e.node) == (
        7, ZID, "3", "9", "MS", "/", "/site/robot1", "gw")
    assert (e.topic, e.type, e.hash) == ("/site/robot1/cmd", "geometry_msgs/msg/Twist", "RIHS01_ab")
    assert e.qos is not None and e.qos[:4] == (2, 1, 1, 1)


# ---------------------------------------------------------------------------------------------------------------
# Attachments

ATT = attachment.Attachment(1, 1700000000123456789, BATTERY_GID)
COMPACT = bytes.fromhex("0100000000000000 15cd853dfe9c9717 10 7052064eb3756f4642a94936ea7655f3")
KEYED = bytes.fromhex(
    "0f73657175656e63655f6e756d626572 0100000000000000 10736f757263655f74696d657374616d70 15cd853dfe9c9717"
    " 0a736f757263655f676964 10 7052064eb3756f4642a94936ea7655f3")


def test_compact_attachment_is_the_reference_hexdump() -> None:
    """33 bytes: seq, source time, 0x10, GID (Jazzy >= 0.2.4, Kilted, Lyrical, Rolling >= 0.6.0)."""
    assert attachment.encode(ATT, "compact") == COMPACT
    assert len(COMPACT) == attachment.COMPACT_SIZE
    assert attachment.decode(COMPACT, "compact") == ATT


def test_keyed_attachment_is_the_reference_hexdump() -> None:
    """77 bytes with the field names (Jazzy 0.2.0-0.2.3, Rolling 0.3.0-0.5.0, Humble 0.1.0-0.1.1)."""
    assert attachment.encode(ATT, "keyed") == KEYED
    assert len(KEYED) == attachment.KEYED_SIZE
    assert attachment.decode(KEYED, "keyed") == ATT


def test_compact_equals_zenoh_ext_serialization() -> None:
    """The compact layout is exactly zenoh-ext's serialization of (int64, int64, 16 bytes), as rmw writes it."""
    from zenoh.ext import Int64, z_serialize

    assert z_serialize((Int64(ATT.seq), Int64(ATT.stamp_ns), ATT.gid)).to_bytes() == COMPACT


@pytest.mark.parametrize(("raw", "fmt"), [(KEYED, "compact"), (COMPACT, "keyed"), (COMPACT[:20], "compact"),
                                          (COMPACT[:16] + b"\x18" + COMPACT[17:], "compact"), (b"", "keyed")])
def test_the_wrong_format_is_refused_not_guessed(raw: bytes, fmt: str) -> None:
    """A reader of one format never silently takes the other (rmw would crash; we refuse the sample)."""
    with pytest.raises(ValueError):
        attachment.decode(raw, fmt)


# ---------------------------------------------------------------------------------------------------------------
# CDR and hashes

STAMP = {"sec": 1700000000, "nanosec": 123456789}
CDR: list[tuple[str, dict[str, Any], str]] = [  # the reference's hexdumps, row by row
    ("geometry_msgs/msg/Twist", {"linear": {"x": 0.5}, "angular": {"z": -0.25}},
     "00 01 00 00 00 00 00 00 00 00 e0 3f 00 00 00 00"
     "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
     "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
     "00 00 d0 bf"),
    ("std_msgs/msg/Float64MultiArray", {"layout": {"dim": [{"label": "regs", "size": 3, "stride": 3}]},
                                        "data": [1.0, 2.5, -3.0]},
     "00 01 00 00 01 00 00 00 05 00 00 00 72 65 67 73"
     "00 00 00 00 03 00 00 00 03 00 00 00 00 00 00 00"
     "03 00 00 00 00 00 00 00 00 00 f0 3f 00 00 00 00"
     "00 00 04 40 00 00 00 00 00 00 08 c0"),
    ("sensor_msgs/msg/JointState", {"header": {"stamp": STAMP}, "name": ["axis1", "axis2"], "position": [0.1, 0.2],
                                    "velocity": [0.0, 0.0]},
     "00 01 00 00 00 f1 53 65 15 cd 5b 07 01 00 00 00"
     "00 00 00 00 02 00 00 00 06 00 00 00 61 78 69 73"
     "31 00 00 00 06 00 00 00 61 78 69 73 32 00 00 00"
     "02 00 00 00 9a 99 99 99 99 99 b9 3f 9a 99 99 99"
     "99 99 c9 3f 02 00 00 00 00 00 00 00 00 00 00 00"
     "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"),
    ("sensor_msgs/msg/BatteryState", {"header": {"stamp": STAMP, "frame_id": "battery"}, "voltage": 24.0,
                                      "temperature": math.nan, "current": -1.5, "charge": math.nan,
                                      "capacity": math.nan, "design_capacity": math.nan, "percentage": 0.75,
                                      "power_supply_status": 2, "power_supply_health": 1,
                                      "power_supply_technology": 3, "present": True},
     "00 01 00 00 00 f1 53 65 15 cd 5b 07 08 00 00 00"
     "62 61 74 74 65 72 79 00 00 00 c0 41 00 00 c0 7f"
     "00 00 c0 bf 00 00 c0 7f 00 00 c0 7f 00 00 c0 7f"
     "00 00 40 3f 02 01 03 01 00 00 00 00 00 00 00 00"
     "01 00 00 00 00 00 00 00 01 00 00 00 00"),
]


@pytest.mark.parametrize(("msgtype", "msg", "hexdump"), CDR, ids=[c[0] for c in CDR])
def test_cdr_is_the_reference_bytes(msgtype: str, msg: dict[str, Any], hexdump: str) -> None:
    """Little-endian CDR with the 00 01 00 00 header, aligned from byte 4; absent fields at their defaults."""
    store = TypeStore("jazzy")
    data = store.serialize(msgtype, msg)
    assert data == bytes.fromhex(hexdump)
    back = store.deserialize(msgtype, data)
    assert store.serialize(msgtype, back) == data


@pytest.mark.parametrize(("msgtype", "digest"), [
    ("std_msgs/msg/String", "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"),
    ("sensor_msgs/msg/BatteryState", "4bee5dfce981c98faa6828b868307a0a73f992ed0789f374ee96c8f840e69741"),
    ("std_msgs/msg/Float64MultiArray", "1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"),
    ("geometry_msgs/msg/Twist", "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"),
    ("sensor_msgs/msg/JointState", "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"),
    ("rcl_interfaces/msg/Log", "e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac"),
    ("std_msgs/msg/Header", "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"),
])
@pytest.mark.parametrize("distro", ["jazzy", "kilted", "lyrical", "rolling"])
def test_rihs01_hashes(distro: str, msgtype: str, digest: str) -> None:
    """RIHS01 from rosbags' store for each distro equals the hash real ROS 2 nodes publish."""
    assert TypeStore(distro).hash(msgtype) == f"RIHS01_{digest}"


def test_bad_cdr_is_a_value_error() -> None:
    """Truncated bytes are refused with a reason (the command path counts and logs it)."""
    store = TypeStore("jazzy")
    data = store.serialize("std_msgs/msg/String", {"data": "hello"})
    with pytest.raises(ValueError):
        store.deserialize("std_msgs/msg/String", data[:7])


# ---------------------------------------------------------------------------------------------------------------
# A map's topics (gatewayd.zenoh.topics): mapping, namespace, hash, and what the ROS side decodes


def test_the_good_maps_topics_and_their_messages() -> None:
    """tests/maps/good/zenoh.yaml: BatteryState with mapped fields and a stamped header, decoded by rosbags'
    own store; the command segment as a Float64 subscription."""
    import time as _time

    from rosbags.typesys import Stores, get_typestore

    from gatewayd.config import load
    from gatewayd.ros.convert import to_message
    from gatewayd.zenoh.topics import plan

    config = load(Path(__file__).parent / "maps" / "good" / "zenoh.yaml")
    assert config.zenoh is not None and config.zenoh.ros2 is not None
    store, topics, skipped = plan(config, config.zenoh.ros2)
    assert skipped == []
    battery, cmd = topics
    assert battery.key == f"0/robot1/battery/sensor_msgs::msg::dds_::BatteryState_/{BATTERY_HASH}"
    assert battery.qos.durability == "transient_local"
    assert cmd.key.startswith("0/robot1/charge_cmd/std_msgs::msg::dds_::Float64_/RIHS01_")
    stamp = _time.time_ns()
    data = battery.layout.pack({"volts": 24.5, "amps": -1.25})
    cdr = store.serialize(battery.type, to_message(battery.binding, battery.layout.unpack(data), stamp))
    msg = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(cdr, "sensor_msgs/msg/BatteryState")
    assert (msg.voltage, msg.current) == (24.5, -1.25)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(stamp, 1_000_000_000)


def test_generated_types_get_a_hash_and_round_trip() -> None:
    """A segment without `type:` travels as gatewayd_msgs/msg/<Camel> with the hash of its generated .msg."""
    from gatewayd.config import loads
    from gatewayd.model import Ros2Settings
    from gatewayd.ros.convert import to_message
    from gatewayd.zenoh.topics import plan

    config = loads("""\
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      conveyor_state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 0}}
          running: {type: BOOL, from: {coil: 0}}
        ros: {}
""")
    store, (topic,), _ = plan(config, Ros2Settings(namespace="/line"))  # "<string>": codegen's default package
    assert topic.type == "gatewayd_string_msgs/msg/ConveyorState"
    assert topic.key.startswith("0/line/conveyor_state/gatewayd_string_msgs::msg::dds_::ConveyorState_/RIHS01_")
    assert plan(config, Ros2Settings(), "site_msgs")[1][0].type == "site_msgs/msg/ConveyorState"
    cdr = store.serialize(topic.type, to_message(topic.binding, {"speed": 1.5, "running": True}, 10**9))
    back = store.deserialize(topic.type, cdr)
    assert back["speed"] == 1.5 and back["running"] is True and back["header"]["stamp"]["sec"] == 1
