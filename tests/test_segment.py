"""Segments against a gcc-built peer that follows robin_bridge's sequence exactly, over real POSIX shm."""

from __future__ import annotations

import asyncio
import dataclasses
import grp
import itertools
import os
import pwd
import shutil
import stat
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import posix_ipc
import pytest
from structlog.testing import capture_logs

from gatewayd.codegen.header import render_header
from gatewayd.errors import SegmentError
from gatewayd.model import (
    Array,
    Config,
    Device,
    Direction,
    Field,
    GatewaySettings,
    Member,
    Prim,
    Quality,
    Result,
    Scalar,
    ShmSettings,
    String,
    StructType,
    Time,
)
from gatewayd.model import Segment as SegmentSpec
from gatewayd.shm import client
from gatewayd.shm import meta as sidecar
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.segment import Segment
from tests import cpeer

pytestmark = [
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX shm as /dev/shm files: Linux only"),
    pytest.mark.skipif(not cpeer.gcc_available(), reason="gcc is needed to build the C peer"),
    pytest.mark.timeout(30),
]

POINT = StructType("gwt_point", (Member("x", Scalar(Prim.LREAL)), Member("y", Scalar(Prim.LREAL))))
STATE = SegmentSpec(
    "gwt_state",
    Direction.TO_ROS,
    (
        Field("present", Scalar(Prim.BOOL)),
        Field("speed", Scalar(Prim.REAL)),
        Field("count", Scalar(Prim.UDINT)),
        Field("temperature", Scalar(Prim.LREAL)),
        Field("label", String(16)),
        Field("stamp", Time()),
        Field("joints", Array(Scalar(Prim.INT), 0, 2)),
        Field("pose", POINT),
    ),
)
CMD = SegmentSpec(
    "gwt_cmd",
    Direction.TO_DEVICE,
    (Field("done", Scalar(Prim.BOOL)), Field("setpoint", Scalar(Prim.REAL)), Field("mode", Scalar(Prim.DINT))),
)
VALUES = {
    "present": True,
    "speed": 1.25,
    "count": 4_000_000_000,
    "temperature": -12.345678901234,
    "label": "belt one",
    "stamp": (1_700_000_000, 123_456_789),
    "joints": (-3, 0, 32767),
    "pose": {"x": 0.5, "y": -2.0},
}
FAST = ShmSettings(mode=0o660, group=None, lock_timeout=0.05)
_counter = itertools.count()


# ---------------------------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def public_dir() -> Iterator[Path]:
    """A directory other users can read, for binaries run as `nobody`."""
    path = Path(tempfile.mkdtemp(prefix="gatewayd-test-"))
    os.chmod(path, 0o755)
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="module")
def peers(tmp_path_factory: pytest.TempPathFactory, public_dir: Path) -> dict[str, Path]:
    """robin_peer built against render_header's header, for the to_ros and the to_device struct."""
    tmp = tmp_path_factory.mktemp("peers")
    config = Config(Path("test.yaml"), GatewaySettings(), (), (Device("dev", "bus", 1, 0.1, (STATE, CMD)),))
    header = tmp / "segments.h"
    header.write_text(render_header(config))
    return {
        s.name: cpeer.world_readable_copy(cpeer.build_peer(tmp, header, layout_of(s)), public_dir / s.name)
        for s in (STATE, CMD)
    }


@pytest.fixture
def name() -> Iterator[str]:
    """A shm name unique to this test; its data, sidecar and semaphore are removed afterwards."""
    unique = f"gwt_{os.getpid()}_{next(_counter)}"
    yield unique
    client.unlink(unique)


def layout(spec: SegmentSpec, name: str) -> Layout:
    """The spec's layout under a unique shm name (the C peer's struct is the same; its name comes from --name)."""
    return dataclasses.replace(layout_of(spec), name=name)


def opened(spec: SegmentSpec, name: str, settings: ShmSettings = FAST) -> Segment:
    seg = Segment(layout(spec, name), spec.direction, settings)
    seg.open()
    return seg


def files(name: str) -> list[Path]:
    return [Path("/dev/shm") / name, Path("/dev/shm") / f"{name}.meta", Path("/dev/shm") / f"sem.{name}"]


def meta_of(name: str) -> sidecar.Meta:
    return sidecar.unpack((Path("/dev/shm") / f"{name}.meta").read_bytes())


def sem_value(name: str) -> int:
    sem = posix_ipc.Semaphore("/" + name)
    try:
        return int(sem.value)
    finally:
        sem.close()


def root_only() -> pytest.MarkDecorator:
    return pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run peers as other users")


# ---------------------------------------------------------------------------------------------------------------
# the ROBIN contract, both directions


async def test_publish_is_read_byte_exact_by_c_peer(peers: dict[str, Path], name: str) -> None:
    """A daemon-side publish is what a robin_bridge-style C reader copies out, byte for byte and field by field."""
    seg = opened(STATE, name)
    data = layout(STATE, name).pack(VALUES)
    await seg.publish(data, Quality.GOOD, stamp_ns=1_700_000_000_123_456_789)
    fields, raw = cpeer.read_once(peers["gwt_state"], name, keep=True)
    assert raw == data
    assert fields["present"] == "1" and fields["count"] == "4000000000" and fields["label"] == "belt one"
    assert float(fields["speed"]) == 1.25 and float(fields["temperature"]) == VALUES["temperature"]
    assert (fields["stamp.secs"], fields["stamp.nsecs"]) == ("1700000000", "123456789")
    assert [fields[f"joints[{i}]"] for i in range(3)] == ["-3", "0", "32767"]
    assert (float(fields["pose.x"]), float(fields["pose.y"])) == (0.5, -2.0)
    m = meta_of(name)
    assert m.valid and m.seq == 1 and m.quality is Quality.GOOD and m.daemon_pid == os.getpid()
    assert m.layout_hash == seg.layout.hash and m.struct_size == seg.layout.size
    assert m.update_wall_ns == 1_700_000_000_123_456_789 and m.direction is Direction.TO_ROS
    seg.close()


async def test_every_publish_advances_seq_and_update_time(name: str) -> None:
    """seq counts publishes; set_quality and heartbeat change quality/heartbeat but neither seq nor update time."""
    seg = opened(STATE, name)
    data = layout(STATE, name).pack(VALUES)
    for _ in range(3):
        await seg.publish(data, Quality.GOOD)
    after = meta_of(name)
    assert after.seq == 3 and after.update_mono_ns <= time.monotonic_ns()
    await seg.set_quality(Quality.COMM_LOST)
    await seg.heartbeat()
    later = meta_of(name)
    assert later.quality is Quality.COMM_LOST and later.seq == 3
    assert later.update_mono_ns == after.update_mono_ns and later.heartbeat_mono_ns > after.heartbeat_mono_ns
    seg.close()


async def test_c_peer_write_is_seen_by_segment_read(peers: dict[str, Path], name: str) -> None:
    """A robin_bridge-style writer's command arrives through Segment.read; it does not advance writer_seq."""
    seg = opened(CMD, name)
    cpeer.write_once(peers["gwt_cmd"], name, {"done": True, "setpoint": 2.25, "mode": -7}, keep=True)
    snap = await seg.read()
    assert snap.data == seg.layout.pack({"done": True, "setpoint": 2.25, "mode": -7})
    assert seg.layout.unpack(snap.data) == {"done": True, "setpoint": 2.25, "mode": -7}
    assert snap.writer_seq == 0
    seg.close()


async def test_client_write_advances_writer_seq_and_sees_report(name: str) -> None:
    """gatewayctl-style writes patch fields and advance writer_seq; the daemon's report lands in the sidecar."""
    seg = opened(CMD, name)
    lay = seg.layout
    assert client.write(name, lay, {"setpoint": 1.5}) == 1
    assert client.write(name, lay, {"mode": 3}) == 2
    snap = await seg.read()
    assert lay.unpack(snap.data) == {"done": False, "setpoint": 1.5, "mode": 3}
    assert snap.writer_seq == 2 and snap.writer_pid == os.getpid() and snap.writer_wall_ns > 0
    await seg.report(2, Result.CLAMPED, Quality.GOOD)
    m = client.read_meta(name)
    assert (m.applied_seq, m.result, m.seq, m.writer_seq) == (2, Result.CLAMPED, 1, 2)
    seg.close()


async def test_client_write_wraps_the_writer_seq_at_2_64(name: str) -> None:
    """A writer_seq of 2**64 - 1 wraps to 0 on the next write, as a C uint64 does (it raised struct.error), and
    the daemon takes the wrapped sequence as an advance."""
    seg = opened(CMD, name)
    meta = os.open(f"/dev/shm/{sidecar.name_of(name)}", os.O_RDWR)
    try:
        os.pwrite(meta, sidecar.pack_writer(os.getpid(), 2**64 - 1, 1), sidecar.WRITER_OFFSET)
    finally:
        os.close(meta)
    assert (await seg.read()).writer_seq == 2**64 - 1
    assert client.write(name, seg.layout, {"setpoint": 1.5}) == 0
    snap = await seg.read()
    assert snap.writer_seq == 0 and seg.layout.unpack(snap.data)["setpoint"] == 1.5
    seg.close()


def test_a_truncated_semaphore_file_is_dropped_not_touched(name: str) -> None:
    """Its owner truncating a mapped semaphore file to 0 bytes would SIGBUS the daemon at its next sem_wait: the
    segment check drops the handle instead (run in a child: on the old code the child died of SIGBUS)."""
    script = f"""
import os, sys
from gatewayd.errors import SegmentError
from gatewayd.model import Direction, Quality
from tests.test_segment import FAST, STATE, layout
from gatewayd.shm.segment import Segment
seg = Segment(layout(STATE, {name!r}), Direction.TO_ROS, FAST)
seg.open()
os.truncate("/dev/shm/sem.{name}", 0)
try:
    seg.check()
except SegmentError as exc:
    print("dropped:", exc)
    seg.close()
    sys.exit(0)
seg.try_publish(bytes(seg.layout.size), Quality.GOOD)
print("touched it and lived")
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30,
                          cwd=Path(__file__).resolve().parent.parent, check=False)
    assert proc.returncode == 0 and "dropped: segment" in proc.stdout, (proc.returncode, proc.stdout, proc.stderr)


def test_client_refuses_a_layout_the_daemon_does_not_run(name: str) -> None:
    """Writing with a map whose struct differs from the running daemon's is refused before any byte changes."""
    seg = opened(CMD, name)
    other = dataclasses.replace(layout_of(dataclasses.replace(CMD, fields=CMD.fields[:2])), name=name)
    with pytest.raises(SegmentError, match="differs from the running daemon"):
        client.write(name, other, {"setpoint": 1.0})
    assert client.read(name, seg.layout).data == bytes(seg.layout.size)
    seg.close()


def test_client_attaches_only_to_existing_segments(name: str) -> None:
    """The peer side never creates anything: a missing segment is an error and no file appears."""
    with pytest.raises(SegmentError, match="does not exist"):
        client.read(name)
    assert not any(p.exists() for p in files(name))


# ---------------------------------------------------------------------------------------------------------------
# recovery


async def test_peer_exit_unlinks_then_check_recreates_and_republishes(peers: dict[str, Path], name: str) -> None:
    """robin_bridge unlinks on exit; check() re-creates data and semaphore with the last data and sequence."""
    seg = opened(STATE, name)
    data = seg.layout.pack(VALUES)
    with cpeer.start_peer(peers["gwt_state"], name) as peer:
        await seg.publish(data, Quality.GOOD)
        assert peer.read()[1] == data
        assert peer.quit() == 0
    assert not files(name)[0].exists() and not files(name)[2].exists()
    with capture_logs() as logs:
        assert seg.check() is True
        assert seg.check() is False
    assert seg.stats.recreations == 1
    assert [(e["event"], e["segment"]) for e in logs] == [("segment_recreated", name)]
    assert all(p.exists() for p in files(name))
    assert cpeer.read_once(peers["gwt_state"], name, keep=True)[1] == data
    assert meta_of(name).seq == 1
    seg.close()


async def test_restarted_peer_first_then_check_reattaches(peers: dict[str, Path], name: str) -> None:
    """A ROS node restarted before check() creates fresh zeroed objects; check() attaches and republishes."""
    seg = opened(STATE, name)
    data = seg.layout.pack(VALUES)
    await seg.publish(data, Quality.GOOD)
    cpeer.read_once(peers["gwt_state"], name)  # reads, then unlinks on exit
    with cpeer.start_peer(peers["gwt_state"], name) as peer:
        assert peer.read()[1] == bytes(seg.layout.size)  # the restarted node's own fresh segment
        assert seg.check() is True
        assert peer.read()[1] == data
        await seg.publish(seg.layout.pack({**VALUES, "count": 5}), Quality.GOOD)
        assert peer.read()[0]["count"] == "5"
    seg.close()


async def test_to_device_data_a_peer_recreated_is_left_alone(peers: dict[str, Path], name: str) -> None:
    """After a writer re-created a to_device segment, check() does not overwrite the writer's command."""
    seg = opened(CMD, name)
    cpeer.write_once(peers["gwt_cmd"], name, {"setpoint": 1.0})  # writes, then unlinks on exit
    cpeer.write_once(peers["gwt_cmd"], name, {"setpoint": 2.0}, keep=True)  # a restarted writer
    assert seg.check() is True
    assert seg.layout.unpack((await seg.read()).data)["setpoint"] == 2.0
    seg.close()


async def test_dead_lock_holder_is_recovered_within_lock_timeout(peers: dict[str, Path], name: str) -> None:
    """A peer SIGKILLed holding the semaphore delays a publish by about lock_timeout, once, and is counted."""
    seg = opened(STATE, name)
    data = seg.layout.pack(VALUES)
    holder = cpeer.start_peer(peers["gwt_state"], name, "hold", keep=True)
    holder.kill()
    assert sem_value(name) == 0
    assert seg.try_publish(data, Quality.GOOD) is False
    with capture_logs() as logs:
        started = time.monotonic()
        await seg.publish(data, Quality.GOOD)
        took = time.monotonic() - started
    assert FAST.lock_timeout <= took < FAST.lock_timeout + 0.5
    assert seg.stats.lock_recoveries == 1 and seg.stats.lock_waits == 1
    assert [e["event"] for e in logs] == ["segment_lock_recovered"]
    assert sem_value(name) == 1
    assert cpeer.read_once(peers["gwt_state"], name, keep=True)[1] == data
    seg.close()


async def test_waiting_for_the_lock_never_blocks_the_loop(peers: dict[str, Path], name: str) -> None:
    """While a live peer holds the semaphore, other tasks keep running and publish completes once it is free."""
    seg = opened(STATE, name, dataclasses.replace(FAST, lock_timeout=5.0))
    with cpeer.start_peer(peers["gwt_state"], name, "hold", keep=True) as holder:
        publish = asyncio.create_task(seg.publish(seg.layout.pack(VALUES), Quality.GOOD))
        ticks = 0
        while ticks < 20:
            await asyncio.sleep(0.001)
            ticks += 1
        assert not publish.done()
        holder.kill()
        posix_ipc.Semaphore("/" + name).release()  # what a holder that lived would have done
        await asyncio.wait_for(publish, 2.0)
    assert seg.stats.lock_recoveries == 0 and meta_of(name).seq == 1
    seg.close()


async def test_overposted_semaphore_is_taken_back_to_one(name: str) -> None:
    """A semaphore posted twice too often (a 'dead' holder that was only slow) is back at 1 after a publish."""
    seg = opened(STATE, name)
    sem = posix_ipc.Semaphore("/" + name)
    sem.release()
    sem.release()
    assert sem.value == 3
    with capture_logs() as logs:
        await seg.publish(seg.layout.pack(VALUES), Quality.GOOD)
    assert sem.value == 1
    assert seg.stats.overposts_fixed == 1
    assert [(e["event"], e["extra_posts"]) for e in logs] == [("segment_overpost_fixed", 2)]
    sem.close()
    seg.close()


async def test_truncated_segment_is_sized_back_and_restored(peers: dict[str, Path], name: str) -> None:
    """A peer ftruncating data or sidecar cannot crash the daemon; check() restores size and content."""
    seg = opened(STATE, name)
    data = seg.layout.pack(VALUES)
    await seg.publish(data, Quality.GOOD)
    os.truncate(files(name)[0], 3)
    os.truncate(files(name)[1], 0)
    await seg.publish(data, Quality.GOOD)  # pwrite on the fd: no SIGBUS, whatever the size
    assert seg.check() is True
    assert files(name)[0].stat().st_size == seg.layout.size and files(name)[1].stat().st_size == sidecar.SIZE
    assert cpeer.read_once(peers["gwt_state"], name, keep=True)[1] == data
    assert meta_of(name).seq == 2 and meta_of(name).valid
    seg.close()


async def test_read_of_a_truncated_to_device_segment_keeps_the_last_command(name: str) -> None:
    """A to_device object shrunk under the daemon yields the last good snapshot, not torn or zeroed bytes."""
    seg = opened(CMD, name)
    client.write(name, seg.layout, {"setpoint": 1.5})
    first = await seg.read()
    os.truncate(files(name)[0], 2)
    again = await seg.read()
    assert again.data == first.data and again.writer_seq == 1
    assert files(name)[0].stat().st_size == seg.layout.size
    seg.close()


async def test_daemon_restart_continues_the_sequence(name: str) -> None:
    """A new daemon attaching to its predecessor's sidecar continues seq and keeps the writer's part."""
    seg = opened(CMD, name)
    client.write(name, seg.layout, {"mode": 1})
    await seg.report(1, Result.APPLIED, Quality.GOOD)
    seg.close()
    assert all(p.exists() for p in files(name))  # close() never unlinks
    again = opened(CMD, name)
    m = meta_of(name)
    assert (m.seq, m.applied_seq, m.result, m.writer_seq, m.quality) == (1, 1, Result.APPLIED, 1, Quality.NOT_YET)
    await again.report(1, Result.APPLIED, Quality.GOOD)
    assert meta_of(name).seq == 2
    again.close()


def test_client_reads_without_the_lock_when_it_stays_taken(peers: dict[str, Path], name: str) -> None:
    """dump must work while a peer hangs holding the lock: the read is flagged unlocked, not refused."""
    seg = opened(STATE, name)
    with cpeer.start_peer(peers["gwt_state"], name, "hold", keep=True):
        reading = client.read(name, seg.layout, timeout=0.02)
        assert reading.locked is False and reading.meta.valid
        with pytest.raises(SegmentError, match="stayed taken"):
            client.write(name, seg.layout, {"count": 1}, timeout=0.02)
    seg.close()


def test_unlink_removes_data_sidecar_and_semaphore(name: str) -> None:
    """gatewayctl clean's unlink removes all three objects and says how many existed."""
    opened(STATE, name).close()
    assert client.unlink(name) == 3
    assert not any(p.exists() for p in files(name))
    assert client.unlink(name) == 0


# ---------------------------------------------------------------------------------------------------------------
# permissions


def test_mode_and_group_survive_a_restrictive_umask(name: str) -> None:
    """fchmod/fchown (chmod/chown for the semaphore) apply the map's mode and group whatever the umask."""
    group = grp.getgrgid(os.getgroups()[0] if os.getgroups() else os.getgid())
    if os.geteuid() == 0:
        group = grp.getgrnam("nogroup") if _group_exists("nogroup") else group
    old = os.umask(0o077)
    try:
        seg = opened(STATE, name, ShmSettings(mode=0o660, group=group.gr_name))
    finally:
        os.umask(old)
    for path in files(name):
        st = path.stat()
        assert (stat.S_IMODE(st.st_mode), st.st_gid) == (0o660, group.gr_gid), path
    seg.close()


def test_unknown_group_is_a_segment_error(name: str) -> None:
    """A group the system does not know fails the segment with a message naming it."""
    seg = Segment(layout(STATE, name), Direction.TO_ROS, ShmSettings(group="gwt-no-such-group"))
    with pytest.raises(SegmentError, match="gwt-no-such-group"):
        seg.open()
    assert not any(p.exists() for p in files(name))


_DAEMON_AS = """
import os, pwd, sys
from gatewayd.errors import PermissionProblem
from gatewayd.model import Direction, Field, Prim, Scalar, Segment as Spec, ShmSettings
from gatewayd.shm.layout import layout_of
from gatewayd.shm.segment import Segment
user = pwd.getpwnam(sys.argv[1])
spec = Spec(sys.argv[2], Direction.TO_ROS, (Field("x", Scalar(Prim.UDINT)),))
seg = Segment(layout_of(spec), Direction.TO_ROS, ShmSettings())
os.setgroups([])
os.setgid(user.pw_gid)
os.setuid(user.pw_uid)
try:
    seg.open()
except PermissionProblem as e:
    print("PermissionProblem:", e)
    sys.exit(3)
print("opened")
"""


def daemon_as(user: str, name: str) -> subprocess.CompletedProcess[str]:
    """Segment.open() in a process that drops to `user` (after its imports: the venv may be unreadable)."""
    return subprocess.run(
        [sys.executable, "-c", _DAEMON_AS, user, name],
        capture_output=True,
        text=True,
        timeout=20,
        check=False,
        cwd=Path(__file__).parent.parent,
    )


@root_only()
def test_other_users_0700_segment_is_a_permission_problem(peers: dict[str, Path], name: str) -> None:
    """A 0700 segment another user's robin_bridge created fails the open with what to do, not a bare EACCES."""
    cpeer.run_peer(peers["gwt_state"], name, "read", keep=True)  # root's peer creates it, mode 0700
    assert stat.S_IMODE(files(name)[0].stat().st_mode) == 0o700
    result = daemon_as("nobody", name)
    assert result.returncode == 3, result.stderr
    message = result.stdout
    assert "owned by root with mode 0700" in message
    assert "Start gatewayd before the ROS nodes" in message and "as one user" in message
    assert "fs.protected_regular" in message


@root_only()
def test_peer_first_creates_0700_then_daemon_opens(peers: dict[str, Path], name: str) -> None:
    """robin_bridge first: a root daemon takes the objects over with the map's mode; another user is refused."""
    seg_spec_layout = layout(STATE, name)
    cpeer.run_peer(peers["gwt_state"], name, "read", keep=True, user="nobody")
    owner = pwd.getpwuid(files(name)[0].stat().st_uid).pw_name
    assert owner == "nobody" and stat.S_IMODE(files(name)[0].stat().st_mode) == 0o700
    refused = daemon_as("daemon", name)
    assert refused.returncode == 3 and "owned by nobody with mode 0700" in refused.stdout
    # Root could open anything, but a semaphore whose owner shares no group with the segments is refused: its
    # owner could truncate it under glibc's mapping and kill the daemon with SIGBUS.
    with pytest.raises(SegmentError, match="could truncate it"):
        Segment(seg_spec_layout, Direction.TO_ROS, FAST).open()
    nogroup = grp.getgrgid(pwd.getpwnam("nobody").pw_gid).gr_name
    seg = Segment(seg_spec_layout, Direction.TO_ROS, dataclasses.replace(FAST, group=nogroup))
    seg.open()  # the peer's group is the segments' group: root fchmods to the map's mode; the owner stays
    assert stat.S_IMODE(files(name)[0].stat().st_mode) == 0o660
    assert stat.S_IMODE(files(name)[2].stat().st_mode) == 0o660
    data = seg_spec_layout.pack(VALUES)
    assert seg.try_publish(data, Quality.GOOD)
    fields, raw = cpeer.parse_read(cpeer.run_peer(peers["gwt_state"], name, "read", keep=True, user="nobody").stdout)
    assert raw == data and fields["label"] == "belt one"
    seg.close()


# ---------------------------------------------------------------------------------------------------------------
# the sidecar's C header


def test_sidecar_bytes_match_the_c_header(tmp_path: Path) -> None:
    """meta.pack and struct gatewayd_meta agree on every field's offset (the C compiler reads what we pack)."""
    header = Path(sidecar.__file__).with_name("gatewayd_meta.h")
    m = sidecar.Meta(
        layout_hash=0x0123456789ABCDEF,
        struct_size=48,
        direction=Direction.TO_DEVICE,
        quality=Quality.STALE,
        daemon_pid=4242,
        seq=7,
        update_mono_ns=11,
        update_wall_ns=12,
        heartbeat_mono_ns=13,
        applied_seq=5,
        result=Result.REFUSED,
        flags=sidecar.FLAG_HOLDING_SAFE,
        writer_pid=99,
        writer_seq=6,
        writer_wall_ns=14,
    )
    blob = sidecar.pack(m)
    fields = [
        "magic", "version", "direction", "quality", "layout_hash", "struct_size", "daemon_pid", "seq",
        "update_mono_ns", "update_wall_ns", "heartbeat_mono_ns", "applied_seq", "result", "flags", "writer_pid",
        "writer_seq", "writer_wall_ns",
    ]  # fmt: skip
    prints = "\n".join(f'    printf("{f}=%llu\\n", (unsigned long long)m.{f});' for f in fields)
    source = tmp_path / "meta.c"
    source.write_text(
        f'#include "{header}"\n#include <stdio.h>\n#include <string.h>\n'
        f"static const unsigned char blob[] = {{{', '.join(str(b) for b in blob)}}};\n"
        "int main(void) {\n    struct gatewayd_meta m;\n    memcpy(&m, blob, sizeof m);\n"
        f"{prints}\n    return 0;\n}}\n"
    )
    subprocess.run(["gcc", "-std=c11", "-Wall", "-Werror", "-pedantic", str(source), "-o", str(tmp_path / "m")],
                   check=True, capture_output=True)  # fmt: skip
    out = subprocess.run([str(tmp_path / "m")], check=True, capture_output=True, text=True).stdout
    got = dict(line.split("=") for line in out.split())
    want = {f: int(getattr(m, f)) if f != "direction" else 2 for f in fields}
    assert {k: int(v) for k, v in got.items()} == want
    assert struct.unpack_from("<4s", blob)[0] == b"GWMD"


def _group_exists(name: str) -> bool:
    try:
        grp.getgrnam(name)
    except KeyError:
        return False
    return True


async def test_docs_c_example_reads_a_live_sidecar(tmp_path: Path, name: str) -> None:
    """The C sidecar reader shown in docs/segments.md compiles and reads what the daemon published."""
    source = Path(__file__).parent / "c" / "read_meta.c"
    docs = (Path(__file__).parent.parent / "docs" / "segments.md").read_text()
    assert source.read_text().split("\n#include", 1)[1] in docs  # the docs show this very program
    shm_dir = Path(sidecar.__file__).parent
    exe = tmp_path / "read_meta"
    cc = ["gcc", "-std=c11", "-Wall", "-Wextra", "-Werror", f"-I{shm_dir}", str(source), "-o", str(exe)]
    subprocess.run([*cc, "-pthread"], check=True, capture_output=True)
    seg = opened(STATE, name)
    for _ in range(2):
        await seg.publish(seg.layout.pack(VALUES), Quality.STALE)
    out = subprocess.run([str(exe), name], capture_output=True, text=True, check=True, timeout=10).stdout
    fields = dict(item.split("=") for item in out.split())
    assert (fields["seq"], fields["quality"], fields["pid"]) == ("2", str(int(Quality.STALE)), str(os.getpid()))
    assert int(fields["hash"], 16) == seg.layout.hash and int(fields["heartbeat"]) > 0
    seg.close()
