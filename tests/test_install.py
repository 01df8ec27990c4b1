"""tools/install.sh into temporary directories: venv, map, unit with rendered paths, User= drop-in."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.rig import REPO


@pytest.mark.timeout(300)
@pytest.mark.skipif(os.geteuid() != 0, reason="the installer runs as root")
def test_install_script(tmp_path: Path) -> None:
    """The scripted install lays out venv, map and unit; the installed unit verifies and runs the installed gatewayd."""
    env = {**os.environ, "PREFIX": str(tmp_path / "opt"), "ETC": str(tmp_path / "etc"),
           "UNIT_DIR": str(tmp_path / "units"), "LOGIND_DIR": str(tmp_path / "logind"),
           "GATEWAYD_USER": "root", "NO_SYSTEMCTL": "1"}
    result = subprocess.run(["bash", str(REPO / "tools" / "install.sh")], env=env, capture_output=True, text=True,
                            timeout=280, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    gatewayd = tmp_path / "opt" / "venv" / "bin" / "gatewayd"
    assert gatewayd.exists() and (tmp_path / "opt" / "venv" / "bin" / "gatewayctl").exists()
    assert (tmp_path / "etc" / "gatewayd.yaml").read_text() == (REPO / "etc" / "gatewayd.yaml").read_text()
    unit = (tmp_path / "units" / "gatewayd.service").read_text()
    assert f"ExecStart={gatewayd} --config {tmp_path / 'etc'}/gatewayd.yaml" in unit
    dropin = (tmp_path / "units" / "gatewayd.service.d" / "10-user.conf").read_text()
    assert "User=root" in dropin and "Group=root" in dropin
    assert "RemoveIPC=no" in (tmp_path / "logind" / "gatewayd.conf").read_text()
    from gatewayd.ctl.doctor import logind_findings

    assert logind_findings((tmp_path / "none.conf", tmp_path / "logind"))[0].level == "ok"
    assert logind_findings((tmp_path / "none.conf", tmp_path / "empty"))[0].level == "warn"
    if shutil.which("systemd-analyze"):
        verify = subprocess.run(["systemd-analyze", "verify", str(tmp_path / "units" / "gatewayd.service")],
                                capture_output=True, text=True, timeout=60, check=False)
        assert verify.returncode == 0, verify.stderr
    # The installed daemon validates the installed map (same code path as a start).
    check = subprocess.run([str(gatewayd), "--config", str(tmp_path / "etc" / "gatewayd.yaml"), "--check"],
                           capture_output=True, text=True, timeout=60, check=False)
    assert check.returncode == 0, check.stderr
    # Re-running keeps the operator's edited map.
    edited = "# edited\n" + (REPO / "etc" / "gatewayd.yaml").read_text()
    (tmp_path / "etc" / "gatewayd.yaml").write_text(edited)
    assert subprocess.run(["bash", str(REPO / "tools" / "install.sh")], env=env, capture_output=True,
                          timeout=280, check=False).returncode == 0
    assert (tmp_path / "etc" / "gatewayd.yaml").read_text() == edited
