"""gatewayd.shm.peer, the library the ROS 2 node reads and writes segments with, against gatewayd's own segment side.

The daemon side is `gatewayd.shm.segment.Segment` in this process (real shm objects, semaphore and sidecar);
the peer side is what the generated node runs. A subprocess shows the peer and the conversion core import
without any of the daemon's dependencies.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

from gatewayd.errors import LayoutMismatch, SegmentError
from gatewayd.model import Direction, Field, Prim, Quality, Scalar, Segment, ShmSettings, String, Time
from gatewayd.ros.convert import STALE, Binding, Carry, Relay
from gatewayd.shm import client
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.peer import Peer
from gatewayd.shm.segment import Segment as DaemonSegment
from tests.rig import REPO

FAST = ShmSettings(mode=0o660, group=None, lock_timeout=0.05)
STATE = Segment("state", Direction.TO_ROS, (Field("speed", Scalar(Prim.REAL)), Field("label", String(8))))
CMD = Segment("cmd", Direction.TO_DEVICE, (Field("setpoint", Scalar(Prim.REAL)), Field("mode", Scalar(Prim.UINT))))
_counter = itertools.count()


@pytest.fixture
def name() -> Iterator[str]:
    """A shm name unique to this test; its objects are removed afterwards."""
    unique = f"t_ros2_{os.getpid()}_{next(_counter)}"
    yield unique
    client.unlink(unique)


def layout(spec: Segment, name: str) -> Layout:
    return dataclasses.replace(layout_of(spec), name=name)


def daemon(spec: Segment, name: str) -> DaemonSegment:
    seg = DaemonSegment(layout(spec, name), spec.direction, FAST)
    seg.open()
    return seg


def test_missing_segment_is_waited_for_not_an_error(name: str) -> None:
    """Before gatewayd runs: attach says no, the relay reports the problem instead of raising, nothing is created."""
    peer = Peer(name, layout(STATE, name))
    assert not peer.attach()
    with pytest.raises(SegmentError, match="does not exist"):
        peer.poll()
    carry = Carry(("speed",), "speed", None, "float")
    binding = Binding(name, "dev", Direction.TO_ROS, name, "x/msg/Y", False, (carry,))
    relay = Relay(binding, dataclasses.replace(STATE, name=name))
    assert relay.poll() is None and relay.problem is not None and "does not exist" in relay.problem
    assert relay.status()["level"] == STALE
    assert not os.path.exists(f"/dev/shm/{name}")


def test_poll_returns_each_publish_once(name: str) -> None:
    """A sample per sequence advance, even with equal values; nothing between advances; stamp and quality kept."""
    seg = daemon(STATE, name)
    peer = Peer(name, layout(STATE, name))
    try:
        assert peer.poll() is None  # open, but nothing published yet (seq 0)
        data = seg.layout.pack({"speed": 1.5, "label": "belt"})
        assert seg.try_publish(data, Quality.GOOD, stamp_ns=1_234_000_000_005)
        first = peer.poll()
        assert first is not None and first.values == {"speed": 1.5, "label": "belt"}
        assert first.seq == 1 and first.quality is Quality.GOOD and first.stamp_ns == 1_234_000_000_005
        assert peer.poll() is None
        assert seg.try_publish(data, Quality.GOOD)  # the same values again: still a new sample
        second = peer.poll()
        assert second is not None and second.seq == 2 and second.values == first.values
        assert peer.poll() is None
    finally:
        peer.close()
        seg.close()


def test_layout_mismatch_is_refused(name: str) -> None:
    """A peer built for another struct under the same name reads nothing (LayoutMismatch), it does not misparse."""
    seg = daemon(STATE, name)
    other = Segment("state", Direction.TO_ROS, (Field("speed", Scalar(Prim.LREAL)), Field("label", String(8))))
    peer = Peer(name, layout(other, name))
    try:
        seg.try_publish(seg.layout.pack({"speed": 1.0}), Quality.GOOD)
        with pytest.raises(LayoutMismatch, match="regenerate"):
            peer.poll()
    finally:
        peer.close()
        seg.close()


def test_peer_reattaches_to_a_recreated_segment(name: str) -> None:
    """gatewayd re-created the objects (a peer unlinked them): the peer follows to the new ones (it looks every
    `reattach_check` seconds, 0.2 by default: at once here)."""
    seg = daemon(STATE, name)
    peer = Peer(name, layout(STATE, name), reattach_check=0.0)
    try:
        seg.try_publish(seg.layout.pack({"speed": 1.0}), Quality.GOOD)
        assert peer.poll() is not None
        seg.close()
        client.unlink(name)
        seg = daemon(STATE, name)  # fresh objects: a fresh sidecar starts again at seq 0
        seg.try_publish(seg.layout.pack({"speed": 2.0}), Quality.GOOD)
        sample = peer.poll()
        assert sample is not None and sample.values["speed"] == 2.0 and sample.seq == 1
    finally:
        peer.close()
        seg.close()


def test_write_advances_the_writer_sequence_every_time(name: str) -> None:
    """Every command advances writer_seq (equal commands too), with this pid; fields not given keep their bytes."""
    seg = daemon(CMD, name)
    peer = Peer(name, layout(CMD, name), write=True)
    try:
        assert peer.write({"setpoint": 0.5, "mode": 2}) == 1
        assert peer.write({"setpoint": 0.5, "mode": 2}) == 2
        assert peer.write({"setpoint": 0.75}) == 3
        reading = client.read(name, seg.layout)
        assert reading.meta.writer_seq == 3 and reading.meta.writer_pid == os.getpid()
        assert seg.layout.unpack(reading.data) == {"setpoint": 0.75, "mode": 2}
        with pytest.raises(SegmentError, match="opened for reading"):
            Peer(name, layout(CMD, name)).write({"mode": 1})
    finally:
        peer.close()
        seg.close()


BLOCKER = """
import importlib.abc, sys
BLOCKED = {"pymodbus", "structlog", "yaml", "can", "canopen", "cantools", "serial", "rosbags", "ruamel", "numpy"}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is a daemon dependency")
        return None
sys.meta_path.insert(0, Block())
import gatewayd.shm.peer, gatewayd.ros.convert
print("ok", sorted(m for m in BLOCKED if m in sys.modules))
"""


def test_peer_and_core_import_without_daemon_dependencies() -> None:
    """A ROS 2 Python with only posix_ipc besides gatewayd can import the peer and the conversion core."""
    done = subprocess.run(
        [sys.executable, "-c", BLOCKER], capture_output=True, text=True, cwd=REPO, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok []"


def test_a_sample_ros2_cannot_carry_is_reported_once(name: str) -> None:
    """A TIME beyond int32 seconds is not published; the problem stays (one change) until a sample goes out."""
    spec = Segment(name, Direction.TO_ROS, (Field("when", Time()),))
    seg = daemon(spec, name)
    carry = Carry(("when",), "when", None, "time")
    relay = Relay(Binding(name, "dev", Direction.TO_ROS, name, "x/msg/Y", False, (carry,)), spec)
    try:
        changes = []
        for secs in (2**31, 2**31 + 1, 2**31 + 2, 5):
            seg.try_publish(seg.layout.pack({"when": (secs, 0)}), Quality.GOOD)
            message = relay.poll()
            changes.append(relay.changed())
            assert relay.poll() is None  # nothing new in between: the problem is not cleared by an idle look
            assert not relay.changed()
        assert message == {"when": {"sec": 5, "nanosec": 0}}
        assert changes == [True, False, False, True] and relay.problem is None
    finally:
        relay.close()
        seg.close()
