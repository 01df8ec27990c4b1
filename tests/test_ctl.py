"""gatewayctl in-process: validate's exit code, header, dump --json's documented shape, write, clean, doctor."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from gatewayd import health
from gatewayd.config import load
from gatewayd.ctl.main import main
from gatewayd.model import Direction, Quality
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.shm.segment import Segment
from tests.rig import REPO, own_health, suffix

MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: 1502}}
devices:
  conveyor:
    bus: plc
    poll: 100ms
    segments:
      st_{sfx}:
        direction: to_ros
        fields:
          belt_speed: {{type: REAL, from: {{holding: 10}}, unit: m/s}}
          label: {{type: "STRING[16]", from: {{holding: 30, count: 8}}}}
          joints: {{type: "ARRAY[0..2] OF REAL", from: {{input: 0}}}}
      cmd_{sfx}:
        direction: to_device
        fields:
          speed: {{type: REAL, to: {{holding: 40}}, min: 0, max: 2.5}}
          on: {{type: BOOL, to: {{coil: 1}}}}
"""


@pytest.fixture
def map_file(tmp_path: Path):
    sfx = suffix()
    path = tmp_path / "map.yaml"
    path.write_text(own_health(MAP.format(sfx=sfx), sfx))
    config = load(path)
    yield path, config, sfx
    for _, segment in config.segments():
        client.unlink(segment.name)
    for name in health.segment_names(config):
        client.unlink(name)


def test_validate_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str], map_file) -> None:
    """validate: 0 and a summary for a good map; 78 and located errors for a bad one."""
    path, _, _ = map_file
    assert main(["validate", str(path)]) == 0
    assert "ok" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("buses: {}\ndevices:\n  d: {bus: x, poll: 5}\n")
    assert main(["validate", str(bad)]) == 78
    out = capsys.readouterr().out
    assert f"{bad}:3:" in out and "unknown bus" in out


def test_header_compiles(tmp_path: Path, map_file) -> None:
    """`gatewayctl header` writes a header gcc accepts, with the size macros of every segment."""
    path, _, sfx = map_file
    out = tmp_path / "structs.h"
    assert main(["header", str(path), "-o", str(out)]) == 0
    src = tmp_path / "t.c"
    src.write_text(f'#include "{out}"\nint main(void) {{ return sizeof(struct st_{sfx}) != ST_{sfx.upper()}_SIZE; }}\n')
    subprocess.run(["gcc", "-Wall", "-Werror", str(src), "-o", str(tmp_path / "t")], check=True)
    assert subprocess.run([str(tmp_path / "t")]).returncode == 0


def _serve(config, name: str, direction: Direction) -> Segment:
    plan = health.plan_of(config)
    seg = next(s for s in (*(s for _, s in config.segments()), plan.segment) if s.name == name)
    handle = Segment(layout_of(seg), direction, config.gateway.shm)
    handle.open()
    return handle


async def test_dump_json_shape_and_write(map_file, capsys: pytest.CaptureFixture[str]) -> None:
    """dump --json has the documented keys; write changes only the named fields and advances writer_seq."""
    path, config, sfx = map_file
    st = _serve(config, f"st_{sfx}", Direction.TO_ROS)
    cmd = _serve(config, f"cmd_{sfx}", Direction.TO_DEVICE)
    try:
        layout = layout_of(config.device("conveyor").segments[0])
        await st.publish(layout.pack({"belt_speed": 1.5, "label": "A", "joints": (1.0, 2.0, 3.0)}), Quality.GOOD)
        assert main(["--config", str(path), "dump", "conveyor", "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["device"] == "conveyor"
        seg = doc["segments"][f"st_{sfx}"]
        assert {"direction", "quality", "age_ms", "seq", "fields"} <= set(seg)
        assert seg["quality"] == "GOOD" and seg["seq"] == 1 and seg["direction"] == "to_ros"
        assert seg["fields"]["belt_speed"] == {"value": 1.5, "unit": "m/s"}
        assert seg["fields"]["joints"]["value"] == [1.0, 2.0, 3.0]
        assert seg["fields"]["label"]["value"] == "A"
        # No daemon reports: write says so and exits EX_TEMPFAIL, but the write happened.
        from gatewayd.ctl import write

        rc = write.run(config, f"cmd_{sfx}", ["speed=1.25"], wait=0.1)
        assert rc == 75
        snap = await cmd.read()
        assert snap.writer_seq == 1
        values = layout_of(config.device("conveyor").segments[1]).unpack(snap.data)
        assert values["speed"] == 1.25 and values["on"] is False
        assert write.run(config, f"cmd_{sfx}", ["on=yes"], wait=0.1) == 75
        values = layout_of(config.device("conveyor").segments[1]).unpack((await cmd.read()).data)
        assert values == {"speed": 1.25, "on": True}
        assert main(["--config", str(path), "write", f"cmd_{sfx}", "speed=fast"]) == 64
        assert main(["--config", str(path), "write", f"st_{sfx}", "belt_speed=1"]) == 64
    finally:
        st.close()
        cmd.close()


def test_dump_without_segments_says_unavailable(map_file, capsys: pytest.CaptureFixture[str]) -> None:
    """dump works with no daemon and no segments: each segment says why it is unavailable."""
    path, _, sfx = map_file
    assert main(["--config", str(path), "dump", "conveyor"]) == 0
    assert f"st_{sfx} (to_ros): UNAVAILABLE" in capsys.readouterr().out
    assert main(["--config", str(path), "dump", "nosuch"]) == 64


def test_clean_removes_all_objects(map_file, capsys: pytest.CaptureFixture[str]) -> None:
    """clean unlinks data, sidecar and semaphore of every segment of the map and of its health segment."""
    path, config, sfx = map_file
    _serve(config, f"st_{sfx}", Direction.TO_ROS).close()
    _serve(config, f"gatewayd_health_{sfx}", Direction.TO_ROS).close()  # stands in for the daemon's health writer
    assert os.path.exists(f"/dev/shm/st_{sfx}")
    assert main(["clean", str(path)]) == 0
    assert "removed 6 object(s) of 3 segment(s)" in capsys.readouterr().out  # st, cmd (never made), health
    for p in (f"st_{sfx}", f"st_{sfx}.meta", f"sem.st_{sfx}", f"gatewayd_health_{sfx}",
              f"gatewayd_health_{sfx}.meta", f"sem.gatewayd_health_{sfx}"):
        assert not os.path.exists(f"/dev/shm/{p}")


def test_doctor_flags_a_robin_created_segment(map_file, capsys: pytest.CaptureFixture[str]) -> None:
    """doctor: a segment left at 0700 (as robin_bridge creates it) is a FAIL with the fix spelled out."""
    path, config, sfx = map_file
    _serve(config, f"st_{sfx}", Direction.TO_ROS).close()
    assert main(["doctor", str(path)]) == 0
    out = capsys.readouterr().out
    assert "protected_regular" in out and f"/dev/shm/st_{sfx}: owner" in out
    os.chmod(f"/dev/shm/st_{sfx}", 0o700)
    assert main(["doctor", str(path)]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "start gatewayd first" in out


def test_status_without_daemon(map_file, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """status with no daemon: a clear message and EX_UNAVAILABLE, pointing at dump."""
    path, _, _ = map_file
    assert main(["--config", str(path), "status", "--socket", str(tmp_path / "none.sock")]) == 69
    assert "gatewayctl dump" in capsys.readouterr().err


def test_cli_entry_points_installed() -> None:
    """The console scripts exist in the venv that `make` builds."""
    bindir = Path(REPO / ".venv" / "bin")
    if not bindir.exists():
        pytest.skip("not run from the project's venv")
    for name in ("gatewayd", "gatewayctl"):
        assert (bindir / name).exists()


def test_doctor_unknown_group_is_a_finding_not_a_crash(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A map naming a group this machine lacks: doctor says so and what to do (exit 1), no traceback."""
    path = tmp_path / "map.yaml"
    path.write_text(MAP.format(sfx=suffix()).replace("buses:", 'gateway:\n  shm: {group: nosuchgroup_gwt}\nbuses:', 1))
    assert main(["doctor", str(path)]) == 1
    out = capsys.readouterr().out
    assert "nosuchgroup_gwt" in out and "groupadd" in out
