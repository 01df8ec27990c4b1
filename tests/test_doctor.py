"""gatewayctl doctor and Debian's fs.protected_regular: real second users, a real gatewayd, a robin_bridge-like C peer.

User A runs gatewayd, user B plays robin_bridge; both are in the map's `shm.group`. The tests set
fs.protected_regular for their duration (restored afterwards) and skip where it cannot be written (a container).
"""

from __future__ import annotations

import contextlib
import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gatewayd.ctl.main import main
from gatewayd.shm import client
from tests.cpeer import gcc_available
from tests.rig import REPO, own_health, suffix

SYSCTL = Path("/proc/sys/fs/protected_regular")
SOURCE = Path(__file__).parent / "c" / "robin_open.c"
TIMEOUT = 20.0

# Runs gatewayd or gatewayctl as another user. The imports come before the privilege drop: the venv's
# interpreter and standard library may live where that user cannot read (a pyenv under /root).
LAUNCH = """
import os, pwd, sys
import gatewayd.ctl.doctor, gatewayd.ctl.main, gatewayd.drivers.modbus_tcp, gatewayd.runtime.daemon
import gatewayd.shm.client
user = pwd.getpwnam(sys.argv[1])
os.initgroups(user.pw_name, user.pw_gid)
os.setgid(user.pw_gid)
os.setuid(user.pw_uid)
entry = {"gatewayd": gatewayd.runtime.daemon.main, "gatewayctl": gatewayd.ctl.main.main}[sys.argv[2]]
sys.exit(entry(sys.argv[3:]))
"""

MAP = """
gateway:
  shm: {{group: {group}}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: 1}}
devices:
  conveyor:
    bus: plc
    poll: 100ms
    segments:
      gwtdoc_{sfx}:
        direction: to_ros
        fields:
          belt_speed: {{type: REAL, from: {{holding: 10}}}}
      gwtdoc2_{sfx}:
        direction: to_ros
        fields:
          running: {{type: BOOL, from: {{coil: 0}}}}
"""


@dataclass(frozen=True, slots=True)
class World:
    """Two throwaway system users in a shared group, a directory all of them can read, the built C peer."""

    daemon_user: str  # A: runs gatewayd
    ros_user: str  # B: runs the robin_bridge-like peer and doctor
    group: str
    root: Path
    peer: Path


@dataclass(frozen=True, slots=True)
class Setup:
    """One test's map and the names of its data objects."""

    map: Path
    names: tuple[str, str]
    run_dir: Path


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=TIMEOUT)


@pytest.fixture(scope="module")
def world() -> Iterator[World]:
    if os.geteuid() != 0:
        pytest.skip("needs root to create users and run processes as them")
    missing = [t for t in ("useradd", "userdel", "groupadd", "groupdel") if shutil.which(t) is None]
    if missing or not gcc_available():
        pytest.skip(f"needs {', '.join(missing) or 'gcc'}")
    tag = secrets.token_hex(3)
    group, a, b = f"gwtg{tag}", f"gwta{tag}", f"gwtb{tag}"
    root = Path(tempfile.mkdtemp(prefix="gwt-doctor-", dir="/tmp"))
    made: list[str] = []
    try:
        os.chmod(root, 0o755)
        _run("groupadd", "--system", group)
        for user in (a, b):
            _run("useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", "-G", group, user)
            made.append(user)
        peer = root / "robin_open"
        _run("gcc", "-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", str(SOURCE), "-o", str(peer), "-pthread", "-lrt")
        os.chmod(peer, 0o755)
        yield World(a, b, group, root, peer)
    finally:
        for user in made:
            subprocess.run(["userdel", user], check=False, capture_output=True, timeout=TIMEOUT)
        subprocess.run(["groupdel", group], check=False, capture_output=True, timeout=TIMEOUT)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture
def protected_regular() -> Iterator[Callable[[int], None]]:
    """Sets fs.protected_regular for this test; the old value is written back afterwards."""
    try:
        old = SYSCTL.read_text()
    except OSError as e:
        pytest.skip(f"cannot read {SYSCTL}: {e}")
    changed = False

    def set_value(value: int) -> None:
        nonlocal changed
        try:
            SYSCTL.write_text(f"{value}\n")
        except OSError as e:
            pytest.skip(f"cannot write {SYSCTL} (a container?): {e}")
        changed = True

    yield set_value
    if changed:
        SYSCTL.write_text(old)


@pytest.fixture
def setup(world: World) -> Iterator[Setup]:
    sfx = suffix()
    run_dir = world.root / sfx
    run_dir.mkdir()
    shutil.chown(run_dir, world.daemon_user)
    path = run_dir / "gatewayd.yaml"
    path.write_text(own_health(MAP.format(group=world.group, sfx=sfx), sfx))
    path.chmod(0o644)
    names = (f"gwtdoc_{sfx}", f"gwtdoc2_{sfx}")
    yield Setup(path, names, run_dir)
    for name in (*names, f"gatewayd_health_{sfx}"):
        client.unlink(name)


def as_user(user: str, program: str, *args: str) -> list[str]:
    """The command line that runs gatewayd or gatewayctl (`program`) as `user`."""
    return [sys.executable, "-c", LAUNCH, user, program, *args]


@contextlib.contextmanager
def gatewayd_as(world: World, setup: Setup) -> Iterator[subprocess.Popen[bytes]]:
    """A real gatewayd as the daemon user, yielded once it told systemd's notify socket READY=1 (segments exist)."""
    notify_path = setup.run_dir / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify, open(setup.run_dir / "log", "wb") as log:
        notify.bind(str(notify_path))
        shutil.chown(notify_path, world.daemon_user)
        notify.settimeout(TIMEOUT)
        cmd = as_user(world.daemon_user, "gatewayd", "--config", str(setup.map),
                      "--control-socket", str(setup.run_dir / "control.sock"), "--log", "json")
        env = {**os.environ, "NOTIFY_SOCKET": str(notify_path), "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
        try:
            try:
                while b"READY=1" not in notify.recv(4096):
                    pass
            except TimeoutError:
                raise AssertionError(f"gatewayd sent no READY=1: {(setup.run_dir / 'log').read_text()}") from None
            yield proc
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            proc.wait(TIMEOUT)


def robin_open(world: World, name: str, user: str | None) -> dict[str, str]:
    """sem_open and shm_open with robin_bridge's O_CREAT flags, as `user` (None: root); what each returned."""
    primary = pwd.getpwnam(user).pw_gid if user is not None else None
    out = subprocess.run([str(world.peer), name], capture_output=True, text=True, timeout=TIMEOUT, check=True,
                         user=user, group=primary, extra_groups=[world.group] if user is not None else None).stdout
    return dict(line.split("=", 1) for line in out.splitlines())


def doctor_as(world: World, setup: Setup) -> subprocess.CompletedProcess[str]:
    """`gatewayctl doctor MAP` run as the ROS user."""
    return subprocess.run(as_user(world.ros_user, "gatewayctl", "doctor", str(setup.map)), capture_output=True,
                          text=True, timeout=TIMEOUT, check=False, cwd=REPO)


def assert_refused(out: str, world: World, name: str, ros: str, value: int = 2) -> None:
    """doctor's FAIL line for data object `name`, and the three ways out spelled out."""
    line = f"FAIL: /dev/shm/{name}: owner {world.daemon_user}:{world.group} mode 0660: robin_bridge running as {ros}"
    assert line in out, out
    assert "gets EACCES from shm_open(O_CREAT | O_RDWR)" in out and f"fs.protected_regular = {value} refuses" in out
    assert "its sem_open is not refused" in out
    assert f"`sudo GATEWAYD_USER={ros} tools/install.sh` (docs/install.md)" in out
    assert "`echo fs.protected_regular=0 | sudo tee /etc/sysctl.d/99-zz-gatewayd.conf && sudo sysctl --system`" in out
    assert "for the whole machine" in out
    assert "`gatewayctl codegen ros1|ros2`" in out and "without O_CREAT" in out


@pytest.mark.timeout(90)
@pytest.mark.parametrize("value", [1, 2])
def test_robin_open_refused_and_doctor_reports_it(
    world: World, setup: Setup, protected_regular: Callable[[int], None], capsys: pytest.CaptureFixture[str],
    value: int,
) -> None:
    """protected_regular 1 or 2: the ROS user's O_CREAT shm_open of a 0660 segment is EACCES and doctor FAILs."""
    protected_regular(value)
    first, second = setup.names
    with gatewayd_as(world, setup):
        assert robin_open(world, first, world.ros_user) == {"sem_open": "ok", "shm_open": "EACCES"}
        assert robin_open(world, first, None) == {"sem_open": "ok", "shm_open": "EACCES"}  # root too
        result = doctor_as(world, setup)
        assert result.returncode == 1, result.stdout + result.stderr
        out = result.stdout
        assert_refused(out, world, first, world.ros_user, value)
        assert f"fix: as for /dev/shm/{first} above" in out
        assert f"  ok: /dev/shm/{first}.meta: owner" in out and f"  ok: /dev/shm/sem.{first}: owner" in out
        assert "checked for you" in out and "doctor: 2 problem(s)" in out
        assert main(["doctor", "--ros-user", world.ros_user, str(setup.map)]) == 1  # root checking for B
        root_out = capsys.readouterr().out
        assert_refused(root_out, world, second, world.ros_user, value)
        assert "checked for you" not in root_out


@pytest.mark.timeout(90)
def test_protected_regular_0_the_same_check_is_ok(
    world: World, setup: Setup, protected_regular: Callable[[int], None], capsys: pytest.CaptureFixture[str]
) -> None:
    """protected_regular=0: the ROS user's O_CREAT opens succeed and doctor, as B or as root for B, finds no problem."""
    protected_regular(0)
    first, _ = setup.names
    with gatewayd_as(world, setup):
        assert robin_open(world, first, world.ros_user) == {"sem_open": "ok", "shm_open": "ok"}
        result = doctor_as(world, setup)
        assert result.returncode == 0, result.stdout + result.stderr
        assert f"  ok: /dev/shm/{first}: owner {world.daemon_user}:{world.group} mode 0660" in result.stdout
        assert "doctor: 0 problem(s)" in result.stdout
        assert main(["doctor", "--ros-user", world.ros_user, str(setup.map)]) == 0
        out = capsys.readouterr().out
        assert "fs.protected_regular = 0" in out and "0 problem(s)" in out


@pytest.mark.timeout(90)
def test_stale_segments_of_a_dead_daemon_still_get_the_owner_check(
    world: World, setup: Setup, protected_regular: Callable[[int], None]
) -> None:
    """Segments left by the daemon user's dead gatewayd: doctor says its pid is gone and still FAILs on the owner."""
    protected_regular(2)
    first, _ = setup.names
    with gatewayd_as(world, setup) as proc:
        pid = proc.pid
    assert proc.returncode == 0
    assert client.read_meta(first).daemon_pid == pid and not Path(f"/proc/{pid}").exists()
    assert robin_open(world, first, world.ros_user)["shm_open"] == "EACCES"
    result = doctor_as(world, setup)
    assert result.returncode == 1, result.stdout + result.stderr
    out = result.stdout
    assert f"names gatewayd pid {pid}, which is not running" in out
    assert f"left by a dead daemon (owner {world.daemon_user})" in out
    assert_refused(out, world, first, world.ros_user)


@pytest.mark.timeout(30)
def test_unknown_ros_user_is_a_finding(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """doctor --ros-user naming no user on this machine: a FAIL saying so (exit 1), not a traceback."""
    path = tmp_path / "map.yaml"
    path.write_text(MAP.format(group="null", sfx=suffix()))
    assert main(["doctor", "--ros-user", "nosuchuser_gwt", str(path)]) == 1
    assert "--ros-user nosuchuser_gwt: no such user on this machine" in capsys.readouterr().out
