"""The energy counter: integration of discharge power, local-midnight rollover, atomic state file, bad files."""

from __future__ import annotations

import json
import os
from datetime import datetime, timedelta
from pathlib import Path

import pytest
from structlog.testing import capture_logs

from gatewayd.drivers.energy import EnergyCounter, local_day, state_path


def _noon() -> float:
    return datetime.now().replace(hour=12, minute=0, second=0, microsecond=0).timestamp()


def test_discharge_power_is_integrated_and_charging_adds_nothing(tmp_path: Path) -> None:
    """50 V x 10 A discharge for 36 s is 5 Wh; charging and gaps longer than max_gap add nothing."""
    counter = EnergyCounter(tmp_path / "e.json", max_gap=30.0)
    wall = _noon()
    counter.load(wall)
    for t in range(0, 37, 6):
        counter.update(50.0, -10.0, float(t), wall + t)
    assert counter.today == pytest.approx(5.0) and counter.total == pytest.approx(5.0)
    counter.update(50.0, 20.0, 42.0, wall + 42)  # charging: the trapezoid ends at 0 W
    assert counter.total == pytest.approx(5.0 + 500 / 2 * 6 / 3600)
    before = counter.total
    counter.update(50.0, -10.0, 142.0, wall + 142)  # 100 s later: a gap, not bridged
    assert counter.total == before
    counter.update(float("nan"), -10.0, 143.0, wall + 143)
    counter.update(50.0, -10.0, 144.0, wall + 144)  # after an unusable sample: a new stretch
    assert counter.total == before


def test_today_restarts_at_local_midnight_and_the_total_goes_on(tmp_path: Path) -> None:
    """A sample after local midnight starts a new day at 0; the total keeps counting."""
    counter = EnergyCounter(tmp_path / "e.json")
    midnight = datetime.now().replace(hour=0, minute=0, second=0, microsecond=0) + timedelta(days=1)
    before = (midnight - timedelta(seconds=20)).timestamp()
    counter.load(before)
    counter.update(50.0, -10.0, 0.0, before)
    counter.update(50.0, -10.0, 10.0, before + 10)
    assert counter.day == local_day(before) and counter.today > 0
    total = counter.total
    counter.update(50.0, -10.0, 30.0, before + 30)
    assert counter.day == midnight.date().isoformat()
    assert counter.today == pytest.approx(500 * 20 / 3600)  # the interval across midnight counts for the new day
    assert counter.total == pytest.approx(total + 500 * 20 / 3600)


def test_state_is_saved_atomically_and_loaded_back(tmp_path: Path) -> None:
    """close() writes the JSON state (no temporary file left behind); a new counter starts from it."""
    path = tmp_path / "sub" / "energy_bms.json"
    counter = EnergyCounter(path)
    wall = _noon()
    counter.load(wall)
    counter.update(40.0, -5.0, 0.0, wall)
    counter.update(40.0, -5.0, 18.0, wall + 18)
    counter.close()
    saved = json.loads(path.read_text())
    assert saved == {"version": 1, "day": local_day(wall), "today_wh": pytest.approx(1.0),
                     "total_wh": pytest.approx(1.0)}
    assert os.listdir(path.parent) == [path.name]
    again = EnergyCounter(path)
    again.load(wall + 60)
    assert again.total == pytest.approx(1.0) and again.today == pytest.approx(1.0)
    tomorrow = EnergyCounter(path)
    tomorrow.load(wall + 86400)
    assert tomorrow.total == pytest.approx(1.0) and tomorrow.today == 0.0


def test_saves_at_most_every_save_every_seconds(tmp_path: Path) -> None:
    """Periodic saves bound what a power cut loses without writing the file every poll."""
    path = tmp_path / "e.json"
    counter = EnergyCounter(path, save_every=60.0)
    wall = _noon()
    counter.load(wall)
    for t in range(0, 59):
        counter.update(50.0, -10.0, float(t), wall + t)
    assert not path.exists()
    counter.update(50.0, -10.0, 61.0, wall + 61)
    assert json.loads(path.read_text())["total_wh"] == pytest.approx(counter.total)


@pytest.mark.parametrize("content", ['{"version": 1, "day": "2026-', "[]", '{"version": 2, "day": "x", '
                                     '"today_wh": 1, "total_wh": 2}', '{"version": 1, "day": "x", "today_wh": -1, '
                                     '"total_wh": 2}', "\xff\xfe"])
def test_corrupt_state_is_reported_and_counting_starts_afresh(tmp_path: Path, content: str) -> None:
    """A torn, foreign or nonsensical file: a warning naming the file, then 0; never an exception."""
    path = tmp_path / "e.json"
    path.write_text(content, errors="surrogateescape")
    counter = EnergyCounter(path)
    with capture_logs() as logs:
        counter.load(_noon())
    assert counter.total == 0 and counter.today == 0
    assert [e["event"] for e in logs] == ["energy state starts afresh"] and logs[0]["log_level"] == "warning"
    assert "unusable state file" in logs[0]["reason"]


def test_unwritable_state_is_logged_once_never_raised(tmp_path: Path) -> None:
    """A state directory that cannot be written (a file where the directory should be): one error, no raise."""
    (tmp_path / "blocked").write_text("")
    counter = EnergyCounter(tmp_path / "blocked" / "e.json")
    counter.load(_noon())
    with capture_logs() as logs:
        counter.save()
        counter.save()
    assert [e["event"] for e in logs] == ["energy state not saved"]


def test_state_path_prefers_the_option_then_systemd_state_directory() -> None:
    """state_file option, else $STATE_DIRECTORY (its first entry), else /var/lib/gatewayd."""
    assert state_path("bms", "/x/y.json", {}) == Path("/x/y.json")
    assert state_path("bms", None, {"STATE_DIRECTORY": "/var/lib/gatewayd:/other"}) == Path(
        "/var/lib/gatewayd/energy_bms.json")
    assert state_path("bms", None, {"STATE_DIRECTORY": "/srv/state"}) == Path("/srv/state/energy_bms.json")
    assert state_path("bms", None, {}) == Path("/var/lib/gatewayd/energy_bms.json")
