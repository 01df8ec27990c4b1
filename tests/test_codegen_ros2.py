"""The ROS 2 side against the real daemon: segment samples become messages that survive CDR, commands reach devices.

ROS 2 (rclpy, colcon) is not installable on this machine, so the generated node's rclpy glue is only compiled
and imported; everything it relays is decided by gatewayd.ros.convert, which runs here against a real gatewayd
process polling a Modbus simulator. rosbags stands in for rclpy on the wire: the message dicts are built into
its ROS 2 (jazzy) type objects, serialised to CDR and deserialised unchanged; commands take the same route in
the other direction before they are written into the segment.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import pytest

from gatewayd.codegen.ros2 import binding
from gatewayd.model import Device, Direction, Encoding, Register, RosMapping, RosQos, Segment, Table
from gatewayd.ros.convert import ERROR, OK, Binding, Relay, diagnostic_array
from gatewayd.ros.genmsg import generated_types
from gatewayd.ros.mapping import camel, resolve
from gatewayd.ros.msgdefs import ROS2
from tests import test_codegen_ros2_cdr as ros2_cdr
from tests.rig import Rig, until
from tools.sim.server import SimServer

MSGS = "gatewayd_test_msgs"

MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    poll: 50ms
    segments:
      r2state_{sfx}:
        direction: to_ros
        fields:
          part_present: {{type: BOOL, from: {{coil: 0}}}}
          belt_speed:   {{type: REAL, from: {{holding: 10, encoding: float32}}}}
          parts_count:  {{type: UDINT, from: {{input: 4, encoding: uint32}}}}
          label:        {{type: "STRING[16]", from: {{holding: 30, count: 8}}}}
      r2pack_{sfx}:
        direction: to_ros
        fields:
          volts: {{type: REAL, from: {{holding: 60, encoding: float32}}}}
          amps:  {{type: REAL, from: {{holding: 62, encoding: float32}}}}
          soc:   {{type: REAL, from: {{holding: 64, encoding: float32}}, scale: 0.01}}
      r2cmd_{sfx}:
        direction: to_device
        deadman: 1s
        fields:
          speed_setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5, safe: 0}}
          mode:           {{type: UINT, to: {{holding: 50}}, safe: 0}}
"""

PART = Register(Table.COIL, 0, Encoding.BIT)
BELT = Register(Table.HOLDING, 10, Encoding.FLOAT32)
COUNT = Register(Table.INPUT, 4, Encoding.UINT32)
LABEL = Register(Table.HOLDING, 30, Encoding.STRING, count=8)
VOLTS = Register(Table.HOLDING, 60, Encoding.FLOAT32)
AMPS = Register(Table.HOLDING, 62, Encoding.FLOAT32)
SOC = Register(Table.HOLDING, 64, Encoding.FLOAT32)
SETPOINT = Register(Table.HOLDING, 40, Encoding.FLOAT32)
MODE = Register(Table.HOLDING, 50, Encoding.UINT16)


@pytest.fixture
async def plc():
    async with SimServer() as server:
        await server.set(PART, True)
        await server.set(BELT, 1.25)
        await server.set(COUNT, 7)
        await server.set(LABEL, "BELT-A")
        await server.set(VOLTS, 51.5)
        await server.set(AMPS, -3.25)
        await server.set(SOC, 87.0)
        yield server


def seg(rig: Rig, base: str) -> tuple[Device, Segment]:
    device = rig.config.device("conveyor")
    return device, next(s for s in device.segments if s.name == rig.name(base))


def bind(device: Device, segment: Segment, ros: RosMapping | None = None) -> tuple[Binding, Segment]:
    """The node's binding of a segment, optionally with another `ros:` mapping than the map's."""
    if ros is not None:
        segment = dataclasses.replace(segment, ros=ros)
    return binding(device, segment, resolve(device, segment, MSGS, ROS2), MSGS), segment


async def first_message(relay: Relay) -> dict[str, Any]:
    box: list[dict[str, Any]] = []

    def poll() -> bool:
        message = relay.poll()
        if message is not None:
            box.append(message)
        return bool(box)

    await until(poll, 5.0, f"a sample of {relay.binding.segment}")
    return box[0]


async def test_generated_type_sample_survives_cdr(tmp_path, plc) -> None:
    """A to_ros segment's sample becomes its generated message, stamped with the sample's time; CDR keeps it."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        device, segment = seg(rig, "r2state")
        b, segment = bind(device, segment)
        assert b.stamped and b.type == f"{MSGS}/msg/{camel(rig.name('r2state'))}"
        relay = Relay(b, segment)
        try:
            message = await first_message(relay)
            assert relay.meta is not None
            assert message["header"]["stamp"] == {
                "sec": relay.meta.update_wall_ns // 10**9,
                "nanosec": relay.meta.update_wall_ns % 10**9,
            }
            assert abs(time.time() - relay.meta.update_wall_ns / 1e9) < 30
            assert {k: v for k, v in message.items() if k != "header"} == {
                "part_present": True, "belt_speed": 1.25, "parts_count": 7, "label": "BELT-A",
            }
            store = ros2_cdr.store(generated_types(rig.config, MSGS, ROS2), MSGS)
            built, back = ros2_cdr.round_trip(store, b.type, message)
            assert back == built and ros2_cdr.contains(back, message)
            assert back["header"]["frame_id"] == ""  # unmapped: the default
        finally:
            relay.close()


async def test_standard_types_multiarray_and_battery_state(tmp_path, plc) -> None:
    """Float64MultiArray takes the numeric fields in order (BOOL as 1.0); BatteryState maps fields by name."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        multi, state = bind(*seg(rig, "r2state"), RosMapping(type="std_msgs/Float64MultiArray"))
        battery, pack = bind(
            *seg(rig, "r2pack"),
            RosMapping(type="sensor_msgs/BatteryState", fields=(("voltage", "volts"), ("current", "amps"),
                                                                 ("percentage", "soc"))),
        )
        assert not multi.stamped and battery.stamped
        relays = [Relay(multi, state), Relay(battery, pack)]
        try:
            m = await first_message(relays[0])
            assert m == {"data": [1.0, 1.25, 7.0]}  # the label is not a number: left out
            p = await first_message(relays[1])
            assert p["voltage"] == 51.5 and p["current"] == -3.25 and p["percentage"] == pytest.approx(0.87)
            store = ros2_cdr.store()
            for b, message in ((multi, m), (battery, p)):
                built, back = ros2_cdr.round_trip(store, b.type, message)
                assert back == built and ros2_cdr.contains(back, message)
            assert back["cell_voltage"] == [] and back["present"] is False  # unmapped fields keep defaults
        finally:
            for r in relays:
                r.close()


async def test_command_message_reaches_the_device_and_keeps_the_deadman_fed(tmp_path, plc) -> None:
    """A command from CDR is written whole, advancing writer_seq each time; gatewayd applies it; silence fires
    the deadman (the pauses pace the commands like a 10 Hz ROS publisher; nothing waits on them)."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        b, cmd = bind(*seg(rig, "r2cmd"))
        assert b.direction is Direction.TO_DEVICE and not b.stamped
        store = ros2_cdr.store(generated_types(rig.config, MSGS, ROS2), MSGS)
        relay = Relay(b, cmd)
        try:
            await until(lambda: relay.status()["message"].startswith("GOOD"), 5.0, "command segment GOOD")
            _, received = ros2_cdr.round_trip(store, b.type, {"speed_setpoint": 1.5, "mode": 2})
            first = relay.command(received)
            await until(lambda: _at(plc, SETPOINT, 1.5), 3.0, "setpoint on the device")
            assert await plc.get(MODE) == 2
            seqs = [first]
            for _ in range(8):  # commands every 0.1 s, ten times faster than the 1 s deadman: it must not fire
                seqs.append(relay.command(received))
                await _sleep_events(0.1)
            assert seqs == list(range(first, first + 9))
            await until(lambda: relay.status() and relay.meta and relay.meta.applied_seq == seqs[-1], 3.0, "result")
            status = relay.status()
            assert status["level"] == OK and {"key": "result", "value": "APPLIED"} in status["values"]
            assert (await rig.status())["devices"]["conveyor"]["segments"][rig.name("r2cmd")]["deadman"] == "armed"
            assert await plc.get(SETPOINT) == 1.5
            # Commands stop: after 1 s the deadman writes the safe value.
            await until(lambda: _at(plc, SETPOINT, 0.0), 3.0, "deadman safe value")
            assert (await rig.status())["devices"]["conveyor"]["segments"][rig.name("r2cmd")]["deadman"] == "fired"
            # The diagnostics say what the device has now: its safe values, not the last command.
            await until(lambda: relay.status() and {"key": "holding_safe", "value": "true"} in relay.status()["values"],
                        3.0, "holding_safe in the diagnostics")
            assert "the device holds the safe values" in relay.status()["message"]
        finally:
            relay.close()


async def test_twist_command_maps_linear_x(tmp_path, plc) -> None:
    """geometry_msgs/Twist (linear.x -> speed_setpoint) from CDR: only the mapped field is written."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        twist = RosMapping(type="geometry_msgs/Twist", fields=(("linear.x", "speed_setpoint"),))
        b, cmd = bind(*seg(rig, "r2cmd"), twist)
        relay = Relay(b, cmd)
        try:
            await until(lambda: relay.status()["message"].startswith("GOOD"), 5.0, "command segment GOOD")
            _, received = ros2_cdr.round_trip(ros2_cdr.store(), b.type, {"linear": {"x": 2.0}, "angular": {"z": 9.0}})
            relay.command(received)
            await until(lambda: _at(plc, SETPOINT, 2.0), 3.0, "setpoint from linear.x")
            assert await plc.get(MODE) == 0  # not mapped: the segment kept its (safe) bytes
        finally:
            relay.close()


async def test_diagnostics_follow_quality_and_survive_cdr(tmp_path, plc) -> None:
    """Quality becomes a DiagnosticStatus (GOOD: OK); gatewayd gone: ERROR or STALE; the array serialises."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        b, state = bind(*seg(rig, "r2state"))
        relay = Relay(b, state)
        try:
            await first_message(relay)
            good = relay.status()
            assert good["level"] == OK and good["hardware_id"] == "conveyor"
            assert relay.changed() and not relay.changed()  # once per change, for logs and event-driven publishes
            await plc.stop()
            await until(lambda: relay.poll() is None and relay.status()["level"] >= ERROR, 5.0, "COMM_LOST")
            lost = relay.status()
            assert lost["message"] == "COMM_LOST" and relay.changed()
            store = ros2_cdr.store()
            array = diagnostic_array([good, lost], time.time_ns())
            built, back = ros2_cdr.round_trip(store, "diagnostic_msgs/msg/DiagnosticArray", array)
            assert back == built and ros2_cdr.contains(back, array)
        finally:
            relay.close()


def test_qos_from_the_map_reaches_the_binding() -> None:
    """The map's QoS travels into the node's binding unchanged."""
    from gatewayd.config import loads

    config = loads(MAP.format(plc=1502, sfx="q"), "m.yaml")
    device = config.device("conveyor")
    qos = RosQos(depth=5, durability="transient_local", reliability="best_effort")
    b, _ = bind(device, device.segments[0], RosMapping(qos=qos))
    assert b.qos == qos


async def _at(server: SimServer, register: Register, value: object) -> bool:
    return await server.get(register) == value


async def _sleep_events(seconds: float) -> None:
    """Let the simulator's loop serve the daemon meanwhile (the pause paces commands; nothing is awaited on it)."""
    import asyncio

    await asyncio.sleep(seconds)
