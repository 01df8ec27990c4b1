"""`gatewayctl validate --expand` writes every good map of the tests exactly as it did when these files were
recorded (tests/data/expand/, the map's path with / as __): a refactoring of the config code that changes the
expansion of any of them, by one byte, fails here. A deliberate change of the output re-records the file
(`GATEWAYD_RECORD_EXPAND=1`), and the diff shows it in review."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gatewayd.config import load
from gatewayd.config.render import render_map

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "data" / "expand"
RECORDED = sorted(GOLDEN.glob("*.yaml"))


def test_every_good_map_has_a_recorded_expansion() -> None:
    """The good maps of the tests and the shipped map are all recorded (a new good map gets its file)."""
    maps = [*ROOT.glob("tests/maps/**/good/*.yaml"), *ROOT.glob("tests/maps/profiles/shadow/*.yaml"),
            ROOT / "etc" / "gatewayd.yaml"]
    names = {str(p.relative_to(ROOT)).replace("/", "__") for p in maps}
    assert names <= {p.name for p in RECORDED}
    assert len(RECORDED) >= 14


@pytest.mark.parametrize("golden", RECORDED, ids=[p.name for p in RECORDED])
def test_expansion_is_byte_identical(golden: Path) -> None:
    source = ROOT / golden.name.replace("__", "/")
    text = render_map(load(source)).replace(str(ROOT), "<ROOT>")
    if os.environ.get("GATEWAYD_RECORD_EXPAND") == "1":
        golden.write_text(text)
    assert text == golden.read_text()
