"""The Debian package: built with dpkg-buildpackage, checked with dpkg-deb and lintian, installed into a
throwaway Debian 12 root made by debootstrap, run there against a simulator, purged, and nothing left.

Building and the root take minutes, root and the Debian mirror: they run with GATEWAYD_TEST_DEB=1
(`make test-deb`, which also downloads the PyPI wheels the root installs offline); `make test` runs only the
dependency table's check and says why the rest skips.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tools.deb import pydeps

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "build" / "deb-test"  # git-ignored (build/)
WHEELS = Path(os.environ.get("GATEWAYD_DEB_WHEELS", REPO / "build" / "deb" / "wheels"))
OPT_IN = os.environ.get("GATEWAYD_TEST_DEB") == "1"
WHY = ("builds the .deb and debootstraps a Debian 12 root (minutes; root, the Debian mirror): run `make test-deb` "
       "(GATEWAYD_TEST_DEB=1 after tools/deb/wheels.sh build/deb/wheels)")
needs_opt_in = pytest.mark.skipif(not OPT_IN, reason=WHY)
CLEAN_ENV = {"PATH": "/usr/sbin:/usr/bin:/sbin:/bin", "LC_ALL": "C.UTF-8", "HOME": "/root",
             "DEBIAN_FRONTEND": "noninteractive"}
# What a purge may leave in the root: apt's and dpkg's own records and logs, the test's scratch, and the backups
# of the user and group files that the shadow tools write at every change (useradd's, then userdel's).
VOLATILE = ("proc", "dev", "tmp", "run", "var/cache", "var/lib/apt", "var/lib/dpkg", "var/log",
            "etc/passwd-", "etc/group-", "etc/shadow-", "etc/gshadow-")

SIM_MAP = """\
gateway:
  shm: {mode: "0660", group: null, lock_timeout: 50ms}
  control_socket: /tmp/gw/control.sock
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: PORT, timeout: 500ms, backoff: {min: 100ms, max: 1s}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      conveyor_state:
        direction: to_ros
        fields:
          part_present: {type: BOOL, from: {coil: 0}}
          belt_speed:   {type: REAL, from: {holding: 10, encoding: float32, word_order: big}, unit: m/s}
"""


def run(cmd: list[str], timeout: float) -> str:
    """Run a command to completion in a clean environment; its output, or a failure that shows it."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=CLEAN_ENV)
    assert proc.returncode == 0, f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    out: str = proc.stdout
    return out


def test_every_dependency_has_a_place() -> None:
    """Each of pyproject's dependencies comes from exactly one of Debian 12 or PyPI (or is not installed)."""
    deps = pydeps.dependencies()
    assert pydeps.unplaced(deps) == []
    reqs = pydeps.requirements(deps).splitlines()
    assert "posix-ipc>=1.3,<2" in reqs and not any(r.startswith("pymodbus") for r in reqs)
    assert "gatewayd:Depends=" in pydeps.substvars(deps) and "python3-yaml" in pydeps.substvars(deps)


@pytest.fixture(scope="module")
def deb() -> Path:
    """The package, built by `make deb`'s script into the test's own folder (lintian clean at warning level)."""
    out = WORK / "out"
    shutil.rmtree(out, ignore_errors=True)
    proc = subprocess.run([str(REPO / "tools/deb/build.sh"), str(out)], capture_output=True, text=True,
                          timeout=600, cwd=REPO)
    assert proc.returncode == 0, f"tools/deb/build.sh exited {proc.returncode}:\n{proc.stdout[-4000:]}\n{proc.stderr}"
    (path,) = out.glob("gatewayd_*_all.deb")
    return path


@needs_opt_in
@pytest.mark.timeout(900)
def test_package_contents(deb: Path) -> None:
    """Paths, the conffile, the unit, the man pages, the maintainer scripts and Depends are what the docs say;
    lintian has nothing to say, not even at info level, beyond the explained overrides."""
    listing = run(["dpkg-deb", "-c", str(deb)], 30)
    paths = {line.split()[5].lstrip(".") for line in listing.splitlines()}
    for path in ("/usr/lib/python3/dist-packages/gatewayd/runtime/daemon.py", "/usr/sbin/gatewayd",
                 "/usr/bin/gatewayctl", "/lib/systemd/system/gatewayd.service", "/etc/gatewayd/gatewayd.yaml",
                 "/etc/gatewayd/profiles.d/", "/usr/share/man/man8/gatewayd.8.gz",
                 "/usr/share/man/man1/gatewayctl.1.gz", "/usr/share/gatewayd/requirements-pypi.txt"):
        assert path in paths, path
    assert not any(p.startswith("/opt") or p.endswith(".so") for p in paths)
    control = WORK / "control"
    shutil.rmtree(control, ignore_errors=True)
    run(["dpkg-deb", "-e", str(deb), str(control)], 30)
    assert (control / "conffiles").read_text().split() == ["/etc/gatewayd/gatewayd.yaml"]
    postinst, postrm = (control / "postinst").read_text(), (control / "postrm").read_text()
    assert "adduser --quiet --system --group" in postinst and "python3 -m venv --system-site-packages" in postinst
    assert "deluser --quiet --system gatewayd" in postrm and "rm -rf /opt/gatewayd/venv" in postrm
    fields = run(["dpkg-deb", "-f", str(deb), "Architecture", "Depends", "Recommends"], 30)
    assert "Architecture: all" in fields and "python3-structlog" in fields and "python3-uvloop" in fields
    assert "python3-can" not in fields  # cantools from PyPI needs a newer python-can than Debian 12's
    tree = WORK / "tree"
    shutil.rmtree(tree, ignore_errors=True)
    run(["dpkg-deb", "-x", str(deb), str(tree)], 30)
    service = (tree / "lib/systemd/system/gatewayd.service").read_text()
    assert "ExecStart=/usr/sbin/gatewayd --config /etc/gatewayd/gatewayd.yaml" in service
    assert "User=gatewayd" in service
    for page, options in (("man8/gatewayd.8.gz", ("--config", "--loop")),
                          ("man1/gatewayctl.1.gz", ("validate", "unit-network"))):
        text = re.sub(r".\x08", "", run(["man", "-l", "-Tutf8", str(tree / "usr/share/man" / page)], 30))  # overstrike
        assert "NAME" in text and all(o in text.replace("\u2010", "-") for o in options), text[:2000]
        whatis = run(["lexgrog", str(tree / "usr/share/man" / page)], 30)
        assert f': "{page.split("/")[1].split(".")[0]} - ' in whatis, whatis  # NAME as whatis reads it
    # Not --fail-on info: lintian 2.116 exits 2 for an overridden or masked info tag it does not print.
    tags = run(["lintian", "--info", "--display-info", "--pedantic", "--fail-on", "error,warning",
                str(deb)], 300)
    assert not [t for t in tags.splitlines() if re.match(r"[EWIPX]: ", t)], tags


def apt_mirror() -> list[str]:
    """The host's own Debian 12 mirror (its apt sources), for debootstrap; none: debootstrap's default."""
    for path in sorted(Path("/etc/apt/sources.list.d").glob("*.sources")):
        for block in path.read_text().split("\n\n"):
            fields = dict(re.findall(r"^(\w[\w-]*):\s*(.*)$", block, re.M))
            if "deb" in fields.get("Types", "").split() and "bookworm" in fields.get("Suites", "").split():
                return [fields["URIs"].split()[0]]
    listing = Path("/etc/apt/sources.list")
    for line in listing.read_text().splitlines() if listing.exists() else []:
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "deb" and parts[2] == "bookworm":
            return [parts[1]]
    return []


def mounted_under(root: Path) -> list[str]:
    """Mount points at or below root, deepest first."""
    points = [line.split()[1] for line in Path("/proc/self/mounts").read_text().splitlines()]
    return sorted((p for p in points if p == str(root) or p.startswith(f"{root}/")), key=len, reverse=True)


@pytest.fixture
def root() -> Iterator[Path]:
    """A fresh Debian 12 minbase root with /proc and a /dev/shm of its own; unmounted and removed afterwards."""
    path = WORK / f"root-{os.getpid()}"
    shutil.rmtree(path, ignore_errors=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        run(["debootstrap", "--variant=minbase", "bookworm", str(path), *apt_mirror()], 600)
        run(["mount", "-t", "proc", "proc", str(path / "proc")], 10)
        run(["mount", "-t", "tmpfs", "-o", "mode=1777,size=64m", "shm", str(path / "dev/shm")], 10)
        # Maintainer scripts start nothing in here (deb-systemd-invoke, invoke-rc.d ask policy-rc.d).
        policy = path / "usr/sbin/policy-rc.d"
        policy.write_text("#!/bin/sh\nexit 101\n")
        policy.chmod(0o755)
        shutil.copy("/etc/resolv.conf", path / "etc/resolv.conf")
        yield path
    finally:
        for point in mounted_under(path):
            subprocess.run(["umount", point], timeout=30, check=False)
        left = mounted_under(path)
        if not left:
            shutil.rmtree(path, ignore_errors=True)
        assert not left, f"still mounted: {left}"


def in_root(root: Path, *cmd: str, timeout: float = 120, user: str | None = None) -> str:
    """A command inside the root (a chroot: the host's network namespace, loopback included)."""
    spec = [f"--userspec={user}"] if user else []
    return run(["chroot", *spec, str(root), *cmd], timeout)


def snapshot(root: Path) -> set[str]:
    """Every path in the root outside apt's and dpkg's records, logs and scratch."""
    found: set[str] = set()
    for dirpath, dirnames, filenames in os.walk(root):
        rel = os.path.relpath(dirpath, root)
        dirnames[:] = [d for d in dirnames if os.path.normpath(os.path.join(rel, d)) not in VOLATILE]
        paths = (os.path.normpath(os.path.join(rel, n)) for n in dirnames + filenames)
        found.update(p for p in paths if p not in VOLATILE)
    return found


def host_state() -> dict[str, str]:
    """What the test must not touch on the host: users, groups, systemd's unit folders."""
    state = {f: hashlib.sha256(Path(f).read_bytes()).hexdigest() for f in ("/etc/passwd", "/etc/group")}
    for folder in ("/etc/systemd/system", "/lib/systemd/system"):
        state[folder] = "\n".join(sorted(os.listdir(folder))) if os.path.isdir(folder) else ""
    return state


def field(deb: Path, name: str) -> list[str]:
    """The package names of a Depends-like field, versions and :any dropped."""
    value = run(["dpkg-deb", "-f", str(deb), name], 30)
    return [re.sub(r"[:\s(].*", "", alt.strip()) for alt in value.split(",") if alt.strip()]


def simulator() -> tuple[subprocess.Popen[str], int]:
    """The demo's conveyor PLC simulator on a free loopback port."""
    proc = subprocess.Popen([sys.executable, "-m", "tools.sim", "--conveyor-port", "0", "--hc10-port", "0",
                             "--host", "127.0.0.1"], cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    port = 0
    for line in proc.stdout:  # bounded: the simulator prints a few lines, then "ready" (or exits)
        if line.startswith("conveyor "):
            port = int(line.rsplit(":", 1)[1])
        if line.strip() == "ready":
            break
    assert port, "the simulator did not say where the conveyor listens"
    return proc, port


def wait_good(root: Path, daemon: subprocess.Popen[str], deadline: float) -> dict[str, object]:
    """gatewayctl dump in the root until conveyor_state is GOOD; fails when the daemon exits or time is up."""
    last = ""
    while time.monotonic() < deadline:
        assert daemon.poll() is None, f"gatewayd exited {daemon.returncode}"
        last = in_root(root, "gatewayctl", "--config", "/tmp/sim.yaml", "dump", "conveyor", "--json", timeout=30)
        state: dict[str, object] = json.loads(last)
        segments = state["segments"]
        assert isinstance(segments, dict)
        if segments.get("conveyor_state", {}).get("quality") == "GOOD":
            return state
        time.sleep(0.2)  # between two reads of shared memory; each read is a fresh gatewayctl (~0.3 s)
    raise AssertionError(f"conveyor_state never GOOD; last dump: {last}")


@needs_opt_in
@pytest.mark.timeout(1200)
def test_install_run_purge_in_a_debian_12_root(deb: Path, root: Path) -> None:
    """apt installs the package into a fresh Debian 12 root, gatewayctl validates the shipped map, the daemon
    runs there as the package's user and makes a segment GOOD from the simulator, and a purge leaves nothing."""
    if not (WHEELS / "requirements-pypi.txt").exists():
        pytest.skip(f"no wheels in {WHEELS}: `make test-deb` downloads them (tools/deb/wheels.sh)")
    host = host_state()
    in_root(root, "apt-get", "update", "-qq", timeout=300)
    # The dependencies first, so that what the package itself adds and a purge must remove stands out.
    deps = sorted(set(field(deb, "Depends") + field(deb, "Recommends")))
    in_root(root, "apt-get", "install", "-y", "-qq", *deps, timeout=600)
    before = snapshot(root)
    shutil.copy(deb, root / "tmp" / deb.name)
    shutil.copytree(WHEELS, root / "tmp/wheels")
    in_root(root, "apt-get", "install", "-y", "-qq", f"/tmp/{deb.name}", timeout=300)

    passwd = (root / "etc/passwd").read_text()
    entry = next(line.split(":") for line in passwd.splitlines() if line.startswith("gatewayd:"))
    uid, gid = entry[2], entry[3]
    assert int(uid) < 1000 and entry[6] == "/usr/sbin/nologin"
    assert (root / "etc/systemd/system/multi-user.target.wants/gatewayd.service").is_symlink()
    assert (root / "opt/gatewayd/venv/bin/python3").exists()
    in_root(root, "/opt/gatewayd/venv/bin/pip", "install", "-q", "--no-cache-dir", "--no-index", "--find-links",
            "/tmp/wheels", "-r", "/usr/share/gatewayd/requirements-pypi.txt", timeout=300)
    out = in_root(root, "gatewayctl", "validate", "/etc/gatewayd/gatewayd.yaml")
    assert "/etc/gatewayd/gatewayd.yaml: ok" in out, out

    sim, port = simulator()
    daemon: subprocess.Popen[str] | None = None
    try:
        (root / "tmp/sim.yaml").write_text(SIM_MAP.replace("PORT", str(port)))
        (root / "tmp/gw").mkdir()
        os.chown(root / "tmp/gw", int(uid), int(gid))
        daemon = subprocess.Popen(["chroot", f"--userspec={uid}:{gid}", str(root), "/usr/sbin/gatewayd",
                                   "--config", "/tmp/sim.yaml", "--log", "json"], env=CLEAN_ENV, text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        state = wait_good(root, daemon, time.monotonic() + 60)
        assert isinstance(state["segments"], dict) and "belt_speed" in str(state["segments"]["conveyor_state"])
        status = json.loads(in_root(root, "gatewayctl", "--config", "/tmp/sim.yaml", "status", "--json"))
        assert "conveyor" in json.dumps(status), status
        assert (root / "dev/shm/conveyor_state").stat().st_uid == int(uid)
        daemon.terminate()
        output, _ = daemon.communicate(timeout=20)
        assert daemon.returncode == 0, output
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
            daemon.communicate(timeout=10)
        sim.terminate()
        sim.communicate(timeout=10)

    in_root(root, "gatewayctl", "--config", "/tmp/sim.yaml", "clean")
    in_root(root, "apt-get", "purge", "-y", "-qq", "gatewayd", timeout=300)
    left = snapshot(root) - before
    assert not left, f"left after purge: {sorted(left)}"
    assert "gatewayd" not in (root / "etc/passwd").read_text() + (root / "etc/group").read_text()
    assert not list((root / "var/lib/dpkg/info").glob("gatewayd.*"))
    assert host_state() == host, "the test changed the host's users, groups or units"
