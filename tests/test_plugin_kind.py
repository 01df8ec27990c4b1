"""A third party's bus kind, installed like one: tests/data/plugin (a package with a `gatewayd.kinds` entry
point) is installed with pip into a throwaway venv that sees gatewayd, and a map naming its kind validates,
expands and runs there, the daemon publishing its device's segment GOOD; without the package the same map is
an unknown bus kind, located."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from gatewayd.config import validate
from gatewayd.model import Quality
from gatewayd.shm.client import read_meta, unlink
from tests.rig import suffix

PLUGIN = Path(__file__).resolve().parent / "data" / "plugin"
REPO = Path(__file__).resolve().parent.parent

MAP = """\
gateway:
  health: {{segment: plugin_health_{sfx}}}
buses:
  counters: {{kind: acme_counter, step: 5}}
devices:
  tally:
    bus: counters
    poll: 50ms
    start: 100
    segment: tally_{sfx}
"""


@pytest.fixture(scope="module")
def plugin_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A venv with the plugin installed by pip, seeing this venv's packages (gatewayd among them)."""
    root = tmp_path_factory.mktemp("plugin")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    python = venv / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          check=True, capture_output=True, text=True, timeout=30).stdout.strip()
    ours = sysconfig.get_path("purelib")
    Path(site, "gatewayd_under_test.pth").write_text(f"import site; site.addsitedir({ours!r})\n")
    source = shutil.copytree(PLUGIN, root / "src")  # pip builds in the source tree: not in the repo's
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                    str(source)], check=True, timeout=120, env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"})
    return python


def _ctl(python: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(python), "-m", "gatewayd.ctl.main", *args], capture_output=True, text=True,
                          timeout=60)


def test_without_the_plugin_the_kind_is_unknown(tmp_path: Path) -> None:
    path = tmp_path / "map.yaml"
    path.write_text(MAP.format(sfx="x"))
    config, problems = validate(str(path))
    assert config is None
    assert next(p.message for p in problems if not p.warning).startswith("unknown bus kind 'acme_counter'")
    assert (problems[0].line, problems[0].column, problems[0].path) == (4, 20, "buses.counters.kind")


def test_an_installed_plugin_kind_validates_expands_and_runs(plugin_python: Path, tmp_path: Path) -> None:
    sfx = suffix()
    segment = f"tally_{sfx}"
    path = tmp_path / "map.yaml"
    path.write_text(MAP.format(sfx=sfx))
    checked = _ctl(plugin_python, "validate", str(path))
    assert checked.returncode == 0, checked.stderr
    expanded = _ctl(plugin_python, "validate", "--expand", str(path))
    assert expanded.returncode == 0, expanded.stderr
    assert "kind: acme_counter" in expanded.stdout and "step: 5" in expanded.stdout and "start: 100" in expanded.stdout
    again = tmp_path / "expanded.yaml"
    again.write_text(expanded.stdout)
    assert _ctl(plugin_python, "validate", str(again)).returncode == 0
    log = (tmp_path / "daemon.log").open("wb")
    proc = subprocess.Popen([str(plugin_python), "-m", "gatewayd.runtime.daemon", "--config", str(path),
                             "--control-socket", str(tmp_path / "control.sock")], stdout=log, stderr=log,
                            cwd=REPO)
    try:
        seen: list[int] = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and len(seen) < 2:
            dump = _ctl(plugin_python, "--config", str(path), "dump", "tally", "--json")
            if dump.returncode == 0:
                state = json.loads(dump.stdout)["segments"][segment]
                count = state["fields"].get("count", {}).get("value")  # no fields before the first sample
                if state["quality"] == "GOOD" and isinstance(count, int) and (not seen or count > seen[-1]):
                    seen.append(count)
            assert proc.poll() is None, (tmp_path / "daemon.log").read_text()
        assert len(seen) == 2, (tmp_path / "daemon.log").read_text()
        assert all(c > 100 and (c - 100) % 5 == 0 for c in seen)  # counts from `start` by the bus's `step`
        health = read_meta(f"plugin_health_{sfx}")  # the health segment covers a plugin's kind too
        assert health.quality is Quality.GOOD and health.seq >= 1
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
        log.close()
        unlink(segment)
        unlink(f"plugin_health_{sfx}")
    assert proc.returncode == 0
