"""The benchmarks still run: `python -m tools.bench --quick` produces a number for every figure (no speed asserted)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests import cpeer
from tools.bench.__main__ import BENCHMARKS

REPO = Path(__file__).resolve().parent.parent
BENCHES = set(BENCHMARKS)  # every registered benchmark must report


@pytest.mark.timeout(150)
@pytest.mark.skipif(not cpeer.gcc_available(), reason="the publish benchmark builds its C baseline with gcc")
def test_quick_benchmarks_produce_numbers(tmp_path: Path) -> None:
    """Every benchmark runs in quick mode, exits 0 and reports finite positive medians (baselines included)."""
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.bench", "--quick", "--json", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=140,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(out.read_text())
    figures = result["figures"]
    assert {f["bench"] for f in figures} == BENCHES
    for f in figures:
        for key in ("value", "baseline", "ratio"):
            stat = f[key]
            if stat is None:
                continue
            assert math.isfinite(stat["median"]), f
            if "added" not in f["name"]:  # a difference (overhead's, rtu's idle beyond the silence) may be negative
                assert stat["median"] > 0, f
    assert "median [min-max]" in proc.stdout  # the table was printed
    assert result["machine"]["nproc"] >= 1
