"""The health segment (gatewayd/health.py): its layout from the map, values from the status picture, statuses."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import pytest

from gatewayd import health
from gatewayd.codegen.header import render_header
from gatewayd.config import load, loads
from gatewayd.model import Config, GatewaySettings, HealthSettings, Quality, ShmSettings, String, StructType
from gatewayd.ros.healthrelay import HealthRelay
from gatewayd.runtime.health import HealthWriter
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.shm.peer import Peer
from tests.rig import REPO, Rig, until
from tools.sim.server import SimServer

DEMO = load(REPO / "etc" / "gatewayd.yaml")

SAME_NAMES = """
buses:
  io: {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
devices:
  io:
    bus: io
    unit_id: 7
    poll: 100ms
    segments:
      io_state:
        direction: to_ros
        fields:
          x: {type: INT, from: {holding: 0}}
"""


def _plan(config: Config) -> health.HealthPlan:
    plan = health.plan_of(config)
    assert plan is not None
    return plan


def _by_name(statuses: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {s["name"]: s for s in statuses}


def _kv(status: dict[str, Any]) -> dict[str, str]:
    return {kv["key"]: kv["value"] for kv in status["values"]}


def test_one_member_per_device_and_bus_of_the_demo_map() -> None:
    """Every device and every used bus gets a member of its kind's struct, a status name and a hardware_id."""
    plan = _plan(DEMO)
    names = [e.name for e in plan.entries]
    assert names == [f"gatewayd/{d.name}" for d in DEMO.devices] + [
        f"gatewayd/bus/{b.name}" for b in DEMO.buses if any(d.bus == b.name for d in DEMO.devices)]
    by = {e.name: e for e in plan.entries}
    assert by["gatewayd/conveyor"].hardware_id == "unit 1 on plc (127.0.0.1:1502)"
    assert by["gatewayd/wheels"].hardware_id == "left node 2, right node 3 on can0 (slcan:/tmp/gatewayd-demo/can0)"
    assert by["gatewayd/wheels"].roles == ("left", "right")
    assert by["gatewayd/bms"].kind == "bms" and by["gatewayd/bus/rs485"].kind == "modbus"
    fields = {f.name: f.type for f in plan.segment.fields}
    assert isinstance(fields["device_wheels"], StructType) and fields["device_wheels"].name.endswith("_left_right")
    assert plan.segment.name == "gatewayd_health" and plan.period == 1.0


def test_a_device_and_a_bus_of_one_name_do_not_collide() -> None:
    """device_io and bus_io: both present, each its own struct."""
    plan = _plan(loads(SAME_NAMES, "same.yaml"))
    assert [f.name for f in plan.segment.fields] == ["device_io", "bus_io"]
    assert [e.name for e in plan.entries] == ["gatewayd/io", "gatewayd/bus/io"]


def test_off_means_no_plan_and_no_names() -> None:
    """gateway.health.enabled false: no health segment, nothing for gatewayctl clean to remove."""
    config = loads("gateway:\n  health: {enabled: false}\n" + SAME_NAMES, "off.yaml")
    assert health.plan_of(config) is None and health.segment_names(config) == ()
    assert health.segment_names(DEMO) == ("gatewayd_health",)


def test_the_header_carries_the_health_struct_and_its_hash() -> None:
    """gatewayctl header (and the ROS 1 package's structs.h) declares the health segment with its layout hash."""
    plan = _plan(DEMO)
    text = render_header(DEMO)
    assert "struct gatewayd_health {" in text and "struct gatewayd_health_modbus {" in text
    assert f"#define GATEWAYD_HEALTH_LAYOUT_HASH 0x{layout_of(plan.segment).hash:016x}ULL" in text


def test_layout_is_the_same_for_the_same_map_and_changes_with_it() -> None:
    """The layout hash follows the map's devices and buses (a node generated from another map refuses it)."""
    a, b = _plan(DEMO), _plan(load(REPO / "etc" / "gatewayd.yaml"))
    assert layout_of(a.segment).hash == layout_of(b.segment).hash
    assert layout_of(_plan(loads(SAME_NAMES, "x.yaml")).segment).hash != layout_of(a.segment).hash


STATUS: dict[str, Any] = {
    "uptime_s": 10.0,
    "buses": {
        "io": {"kind": "modbus_tcp", "up": False, "connects": 3, "reconnects": 2, "failures": 5,
               "traffic": {"utilisation": 0.25, "transactions": 99, "crc_errors": 4, "timeouts": {"7": 3, "8": 1},
                           "exceptions": {"7": 2}}},
    },
    "devices": {
        "io": {"bus": "io", "state": "COMM_LOST", "poll_ms": 100.0, "period_ms": 100.25, "latency_ms": 3.5,
               "polls": 40, "errors": 6, "timeouts": 3, "reconnects": 2, "last_error": "connection refused",
               "segments": {"io_state": {"error": None}, "io_cmd": {"deadman": "fired", "error": None}},
               "driver": {"unit": 7}},
    },
}


def test_values_and_statuses_of_a_lost_device_and_its_bus() -> None:
    """COMM_LOST is ERROR with the reason in the message; the counters, the unit's share of the bus's timeouts
    and the deadman appear as key-values spelled as the C++ spells them."""
    plan = _plan(loads(SAME_NAMES, "same.yaml"))
    layout = layout_of(plan.segment)
    values = layout.unpack(layout.pack(health.values(plan, STATUS)))
    statuses = _by_name(health.diagnostics(plan, values))
    dev, bus = statuses["gatewayd/io"], statuses["gatewayd/bus/io"]
    assert dev["level"] == health.ERROR
    assert dev["message"] == "COMM_LOST: connection refused; deadman fired, safe values held"
    assert dev["hardware_id"] == "unit 7 on io (127.0.0.1:1502)"
    kv = _kv(dev)
    assert kv["state"] == "COMM_LOST" and kv["deadman"] == "fired" and kv["period_ms"] == "100.25"
    assert kv["unit_timeouts"] == "3" and kv["unit_exceptions"] == "2" and kv["errors"] == "6"
    assert kv["last_error"] == "connection refused" and "level" not in kv and "message" not in kv
    assert bus["level"] == health.ERROR and bus["message"] == "down"
    bkv = _kv(bus)
    assert bkv["link"] == "down" and bkv["timeouts"] == "4" and bkv["utilisation"] == "0.25"
    assert bkv["crc_errors"] == "4" and bkv["reconnects"] == "2"


@pytest.mark.parametrize(("state", "level"), [("GOOD", health.OK), ("NOT_YET", health.WARN),
                                              ("STALE", health.STALE), ("DEVICE_ERROR", health.ERROR),
                                              ("nonsense", health.WARN)])
def test_level_follows_the_device_state(state: str, level: int) -> None:
    """OK, WARN, STALE, ERROR from GOOD, NOT_YET, STALE, DEVICE_ERROR; an unknown state reads as NOT_YET."""
    plan = _plan(loads(SAME_NAMES, "same.yaml"))
    status = {"devices": {"io": {"state": state}}, "buses": {"io": {"up": True}}}
    got = _by_name(health.diagnostics(plan, health.values(plan, status)))
    assert got["gatewayd/io"]["level"] == level
    assert got["gatewayd/bus/io"]["level"] == health.OK and got["gatewayd/bus/io"]["message"] == "up"


def test_a_failed_segment_warns_on_a_good_device() -> None:
    """GOOD with a segment that cannot be opened: WARN, and the segment and its error in the message."""
    plan = _plan(loads(SAME_NAMES, "same.yaml"))
    status = {"devices": {"io": {"state": "GOOD", "segments": {"io_state": {"error": "squatted"}}}}}
    dev = _by_name(health.diagnostics(plan, health.values(plan, status)))["gatewayd/io"]
    assert dev["level"] == health.WARN and dev["message"] == "GOOD; 1 segment(s) failed: io_state: squatted"
    assert _kv(dev)["segments_failed"] == "1"


@pytest.mark.parametrize("odd", [
    {}, {"devices": None, "buses": []}, {"devices": {"io": "x"}, "buses": {"io": 5}},
    {"uptime_s": math.nan, "devices": {"io": {"polls": -5, "errors": 2**70, "latency_ms": math.inf,
                                              "period_ms": 1e300, "poll_ms": "fast", "last_error": "é\x00\n" * 80,
                                              "timeouts": True, "driver": {"unit": "x", "drives": [1]},
                                              "segments": {"a": None, "b": {"deadman": "odd"}}}},
     "buses": {"io": {"up": "yes", "traffic": {"timeouts": {"7": "many"}, "utilisation": None}}}},
])
def test_odd_status_values_never_break_the_pack(odd: dict[str, Any]) -> None:
    """Missing, mistyped, negative, huge, infinite and non-ASCII values still pack: zeros, saturation, '?'."""
    plan = _plan(loads(SAME_NAMES, "same.yaml"))
    layout = layout_of(plan.segment)
    values = layout.unpack(layout.pack(health.values(plan, odd)))
    statuses = health.diagnostics(plan, values)
    assert len(statuses) == 2 and all(0 <= s["level"] <= health.STALE for s in statuses)
    dev = values["device_io"]
    assert isinstance(dev, dict)
    if odd.get("devices", {}) and isinstance(odd["devices"].get("io"), dict):
        assert dev["polls"] == 0 and dev["errors"] == 2**64 - 1 and dev["timeouts"] == 0
        assert dev["period_ms"] == math.inf and dev["poll_ms"] == 0.0
        assert str(dev["last_error"]).isascii() and len(str(dev["last_error"])) <= health.TEXT
    assert all(isinstance(f.type, StructType) for f in plan.segment.fields)


def test_bms_protection_and_drive_counters() -> None:
    """A BMS's protections as bits and names; each CiA 402 drive's node, EMCY count and state under its role."""
    plan = _plan(DEMO)
    status = {"devices": {
        "bms": {"state": "GOOD", "driver": {"protection": ["cell_overvoltage", "pack_overvoltage"],
                                            "protection_bits": 5, "bad_frames": 2}},
        "wheels": {"state": "GOOD", "driver": {"drives": {
            "left": {"node": 2, "state": "fault", "alive": True, "emcy": 3, "fault": 0x2310, "boots": 1},
            "right": {"node": 3, "state": "operation_enabled", "alive": False}}}}}}
    statuses = _by_name(health.diagnostics(plan, health.values(plan, status)))
    bms, wheels = _kv(statuses["gatewayd/bms"]), _kv(statuses["gatewayd/wheels"])
    assert bms["protection_bits"] == "0x0005" and bms["protection"] == "cell_overvoltage, pack_overvoltage"
    assert bms["bad_frames"] == "2"
    assert wheels["left.emcy"] == "3" and wheels["left.fault"] == "0x2310" and wheels["left.state"] == "fault"
    assert wheels["right.node"] == "3" and wheels["right.alive"] == "false"


def test_no_picture_or_a_problem_makes_every_entry_stale() -> None:
    """Without values every entry is STALE with the reason; with a problem, STALE but the last values kept."""
    plan = _plan(loads(SAME_NAMES, "same.yaml"))
    none = health.diagnostics(plan, None, "health segment: missing")
    want: tuple[int, str, list[Any]] = (health.STALE, "health segment: missing", [])
    assert [(s["level"], s["message"], s["values"]) for s in none] == [want] * 2
    values = health.values(plan, STATUS)
    stale = health.diagnostics(plan, values, health.problem_of(Quality.GOOD, True, 9.0, 4.0))
    assert {s["message"] for s in stale} == {"gatewayd silent for 9.0 s"} and all(s["values"] for s in stale)
    assert health.problem_of(Quality.COMM_LOST, True, 0.0, 4.0) == "gatewayd stopped"
    assert health.problem_of(Quality.GOOD, False, 0.0, 4.0) == "no health picture from gatewayd yet"


def test_spelling_is_c_like() -> None:
    """Floats as C's %g, hex with four digits, enums by name (UNKNOWN out of range), bools as words."""
    assert [health.spell(v, "float") for v in (100.0, 50.07, 1e-7, math.nan, 0.1 + 0.2)] == [
        "100", "50.07", "1e-07", "nan", "0.3"]
    assert health.spell(0x2310, "hex") == "0x2310" and health.spell(9, "deadman") == "UNKNOWN"
    assert health.spell(3, "quality") == "COMM_LOST" and health.spell(1, "bool") == "true"
    assert health.format_of("state", String(24)) == "string"


async def test_the_writer_survives_a_hostile_shm_and_marks_a_stop(tmp_path: Path) -> None:
    """The daemon's writer: a picture per period; a squatted name costs only the segment (retried), an unlinked
    one is re-created; stopping leaves it COMM_LOST, never unlinked."""
    name = f"t_health_{os.getpid()}"
    config = loads(SAME_NAMES, "same.yaml")
    config = Config(config.path, GatewaySettings(ShmSettings(), health=HealthSettings(name, 0.1)), config.buses,
                    config.devices)
    plan = _plan(config)
    layout = layout_of(plan.segment)
    squat = Path("/dev/shm") / name
    squat.mkdir()  # not a regular file: the segment cannot be opened
    writer = HealthWriter(plan, config.gateway.shm, lambda: STATUS)
    try:
        writer.start()
        await until(lambda: writer.slot.error is not None, 3.0, "the squatted name reported")
        assert writer.writes == 0
        squat.rmdir()
        await until(lambda: writer.writes >= 2, 5.0, "writes once the name is free")
        peer = Peer(name, layout)
        sample = peer.read()
        assert _by_name(health.diagnostics(plan, sample.values))["gatewayd/io"]["level"] == health.ERROR
        client.unlink(name)  # a peer removes it: the writer re-creates it at its next check
        await until(lambda: os.path.exists(f"/dev/shm/{name}"), 5.0, "the segment re-created")
        await until(lambda: Peer(name, layout).read().meta.seq > 0, 5.0, "a picture in the new segment")
    finally:
        await writer.stop()
        if squat.is_dir():
            squat.rmdir()
    meta = Peer(name, layout).read().meta
    assert meta.quality is Quality.COMM_LOST and os.path.exists(f"/dev/shm/{name}")
    client.unlink(name)


RELAY_MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 50ms
    segments:
      relay_{sfx}:
        direction: to_ros
        fields:
          speed: {{type: INT, from: {{holding: 0}}}}
"""


async def test_the_ros2_nodes_relay_reads_the_daemons_health_segment(tmp_path: Path) -> None:
    """gatewayd.ros.healthrelay (what the generated ROS 2 node runs), on a real daemon's health segment: every
    entry STALE before gatewayd writes one, OK with the running map's hardware_id while it runs, ERROR with the
    reason while the PLC is gone, and STALE "gatewayd stopped" after it stops; the first picture and each level
    change report `changed`, an unchanged one does not."""
    async with SimServer() as plc:
        rig = Rig(tmp_path, RELAY_MAP, plc=plc.port)
        relay = HealthRelay(_plan(rig.config))
        try:
            before = _by_name(relay.statuses())
            assert {s["level"] for s in before.values()} == {health.STALE}
            async with rig:
                def current() -> dict[str, dict[str, Any]]:
                    return _by_name(relay.statuses())

                await until(lambda: current()["gatewayd/conveyor"]["message"] == "GOOD", 10, "conveyor OK")
                now = current()
                assert now["gatewayd/conveyor"]["level"] == health.OK
                assert now["gatewayd/conveyor"]["hardware_id"] == f"unit 1 on plc (127.0.0.1:{plc.port})"
                assert now["gatewayd/bus/plc"]["message"] == "up"
                assert relay.changed(list(now.values())) and not relay.changed(list(now.values()))
                await plc.stop()
                await until(lambda: current()["gatewayd/conveyor"]["level"] == health.ERROR, 10, "conveyor ERROR")
                lost = current()["gatewayd/conveyor"]
                assert lost["message"].startswith("COMM_LOST: ") and relay.changed(list(current().values()))
                await plc.start()
                await until(lambda: current()["gatewayd/conveyor"]["level"] == health.OK, 10, "conveyor OK again")
                assert await rig.stop() == 0  # its segments stay (the rig removes them on leaving)
                after = current()
                assert {s["level"] for s in after.values()} == {health.STALE}
                assert {s["message"] for s in after.values()} == {"gatewayd stopped"}
        finally:
            relay.close()
