"""tools/install.sh into temporary directories: venv, map, unit with rendered paths, User= and network drop-ins.

The package goes in as a wheel built once from this checkout, with `--no-deps --no-index`; its dependencies
come from the test venv's site-packages, put on the new venv's path by a .pth file. Resolving and downloading
the dependencies again (what made this test take 35-50 s) proves nothing `make venv` does not prove from the same
pyproject.toml; what stays proven is the script: a venv of its own with the package's entry points, the map, the
units, and an installed gatewayd that imports from that venv and validates the installed map.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from tests.rig import REPO


def _wheel(out: Path) -> Path:
    """gatewayd's wheel, built from this checkout as pip builds it for the installer (pyproject's build backend)."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(REPO)],
                   check=True, timeout=120, capture_output=True)
    (wheel,) = out.glob("gatewayd-*.whl")
    return wheel


def _prepared_venv(venv: Path) -> None:
    """An empty venv whose path also holds the test venv's site-packages (dependencies and pip), as a .pth line;
    the script's `python -m venv` then finds pip there and `python -m pip` runs it."""
    subprocess.run([str(Path(sys.base_prefix) / "bin" / "python3"), "-m", "venv", "--without-pip", str(venv)],
                   check=True, timeout=60)
    (site,) = (venv / "lib").glob("python3*/site-packages")
    (site / "zz_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")


@pytest.mark.timeout(200)
@pytest.mark.skipif(os.geteuid() != 0, reason="the installer runs as root")
def test_install_script(tmp_path: Path) -> None:
    """The scripted install lays out venv, map, unit and drop-ins; the installed unit verifies and runs the installed
    gatewayd, which imports from its own venv."""
    venv = tmp_path / "opt" / "venv"
    _prepared_venv(venv)
    env = {**os.environ, "PREFIX": str(tmp_path / "opt"), "ETC": str(tmp_path / "etc"),
           "UNIT_DIR": str(tmp_path / "units"), "LOGIND_DIR": str(tmp_path / "logind"),
           "GATEWAYD_USER": "root", "NO_SYSTEMCTL": "1", "PYTHON": str(Path(sys.base_prefix) / "bin" / "python3"),
           "PACKAGE": str(_wheel(tmp_path / "wheels")), "PIP_ARGS": "--no-deps --no-index",
           "IP_ALLOW": "192.0.2.0/24"}
    result = subprocess.run(["bash", str(REPO / "tools" / "install.sh")], env=env, capture_output=True, text=True,
                            timeout=150, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    gatewayd = venv / "bin" / "gatewayd"
    assert gatewayd.exists() and (venv / "bin" / "gatewayctl").exists()
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import gatewayd; print(gatewayd.__file__)"],
                           capture_output=True, text=True, timeout=60, check=True, cwd=tmp_path)
    assert where.stdout.startswith(str(venv)), where.stdout  # the wheel's copy, not this checkout
    assert (tmp_path / "etc" / "gatewayd.yaml").read_text() == (REPO / "etc" / "gatewayd.yaml").read_text()
    unit = (tmp_path / "units" / "gatewayd.service").read_text()
    assert f"ExecStart={gatewayd} --config {tmp_path / 'etc'}/gatewayd.yaml" in unit
    dropin = (tmp_path / "units" / "gatewayd.service.d" / "10-user.conf").read_text()
    assert "User=root" in dropin and "Group=root" in dropin
    network = (tmp_path / "units" / "gatewayd.service.d" / "20-network.conf").read_text()
    assert "IPAddressAllow=localhost" in network and "IPAddressAllow=192.0.2.0/24" in network
    assert "RemoveIPC=no" in (tmp_path / "logind" / "gatewayd.conf").read_text()
    from gatewayd.ctl.doctor import logind_findings

    assert logind_findings((tmp_path / "none.conf", tmp_path / "logind"))[0].level == "ok"
    assert logind_findings((tmp_path / "none.conf", tmp_path / "empty"))[0].level == "warn"
    if shutil.which("systemd-analyze"):  # the unit with both drop-ins next to it (gatewayd.service.d/)
        verify = subprocess.run(["systemd-analyze", "verify", str(tmp_path / "units" / "gatewayd.service")],
                                capture_output=True, text=True, timeout=60, check=False)
        assert verify.returncode == 0, verify.stderr
    # The installed daemon validates the installed map (same code path as a start).
    check = subprocess.run([str(gatewayd), "--config", str(tmp_path / "etc" / "gatewayd.yaml"), "--check"],
                           capture_output=True, text=True, timeout=60, check=False, cwd=tmp_path)
    assert check.returncode == 0, check.stderr
    # Re-running keeps the operator's edited map.
    edited = "# edited\n" + (REPO / "etc" / "gatewayd.yaml").read_text()
    (tmp_path / "etc" / "gatewayd.yaml").write_text(edited)
    assert subprocess.run(["bash", str(REPO / "tools" / "install.sh")], env=env, capture_output=True,
                          timeout=150, check=False).returncode == 0
    assert (tmp_path / "etc" / "gatewayd.yaml").read_text() == edited
