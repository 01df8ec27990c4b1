"""Hostile maps (issue 12 §3): whatever the file holds, reading it is a located error and exit 78, never a traceback.

The maps are data files under tests/maps/hostile/, each with its exact problems as `# expect: LINE:COL: ...`
comments (or a sidecar NAME.expect when the file must stay as it is), as in tests/test_config.py. Each goes
through validate() in-process and through `gatewayctl validate` and `gatewayd --check` as subprocesses. Cases a
data file cannot hold (over the size cap, a directory, an unreadable file) are made in tmp_path.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gatewayd.config import validate
from gatewayd.config.source import MAX_BYTES
from gatewayd.config.yamlmarks import MAX_ALIAS_NODES, compose
from gatewayd.defaults import EX_CONFIG
from gatewayd.errors import Problem

REPO = Path(__file__).parent.parent
HOSTILE = sorted((REPO / "tests" / "maps" / "hostile").glob("*.yaml"))
VALID = (REPO / "tests" / "maps" / "good" / "minimal.yaml").read_text()
pytestmark = pytest.mark.timeout(60)


def expected(path: Path) -> list[str]:
    """The `# expect:` lines of a map (read as bytes: some maps are not UTF-8), then its sidecar .expect file."""
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = [line[len("# expect: ") :] for line in text.splitlines() if line.startswith("# expect: ")]
    sidecar = path.with_suffix(".expect")
    return lines + ([line for line in sidecar.read_text().splitlines() if line] if sidecar.exists() else [])


def shown(problems: list[Problem], file: str) -> list[str]:
    """Problems as printed, without the leading `FILE:` (which every one must carry)."""
    assert all(str(p).startswith(f"{file}:") for p in problems)
    return [str(p)[len(file) + 1 :] for p in problems]


def run(*argv: str) -> subprocess.CompletedProcess[str]:
    """A gatewayd program as a subprocess, from the repository."""
    return subprocess.run([sys.executable, "-m", *argv], cwd=REPO, capture_output=True, text=True, timeout=50)


def ctl_validate(path: Path | str) -> subprocess.CompletedProcess[str]:
    """`gatewayctl validate PATH`."""
    return run("gatewayd.ctl.main", "validate", str(path))


def assert_refused(proc: subprocess.CompletedProcess[str], path: Path | str, want: list[str], stream: str) -> None:
    """Exit 78, no traceback, and exactly the expected located problems on `stream`."""
    assert proc.returncode == EX_CONFIG, proc.stderr
    assert "Traceback" not in proc.stderr
    printed = proc.stdout if stream == "stdout" else proc.stderr
    located = [line for line in printed.splitlines() if line.startswith(f"{path}:") and line[len(f"{path}:")].isdigit()]
    assert located == [f"{path}:{line}" for line in want]


# ---------------------------------------------------------------------------------------------------------------
# Data-file maps


@pytest.mark.parametrize("path", HOSTILE, ids=[p.stem for p in HOSTILE])
def test_hostile_map_is_refused_with_exactly_its_located_problems(path: Path) -> None:
    """validate() returns no Config and exactly the expected problems, each with its line:col, never raising."""
    want = expected(path)
    assert want, f"{path.name} declares no expected problems"
    config, problems = validate(path)
    assert config is None
    assert shown(problems, str(path)) == want


@pytest.mark.parametrize("path", HOSTILE, ids=[p.stem for p in HOSTILE])
def test_gatewayctl_validate_exits_78_with_the_located_problems(path: Path) -> None:
    """`gatewayctl validate` prints each expected problem at FILE:LINE:COL and exits 78, with no traceback."""
    relative = path.relative_to(REPO)
    assert_refused(ctl_validate(relative), relative, expected(path), "stdout")


@pytest.mark.parametrize("path", HOSTILE, ids=[p.stem for p in HOSTILE])
def test_gatewayd_check_exits_78_with_the_located_problems(path: Path) -> None:
    """`gatewayd --check` (what systemd starts) stops with 78 and the located problems, not a traceback (exit 1)."""
    relative = path.relative_to(REPO)
    proc = run("gatewayd.runtime.daemon", "--check", "--log", "console", "--config", str(relative))
    assert_refused(proc, relative, expected(path), "stderr")


# ---------------------------------------------------------------------------------------------------------------
# Files a data file cannot be


def oversized(tmp_path: Path) -> tuple[Path, int]:
    """A valid-looking map of x- keys just over the size cap, and the line where the cap falls."""
    line = "x-key-00000000: a value that is long enough\n"
    count = MAX_BYTES // len(line) + 2
    path = tmp_path / "huge.yaml"
    path.write_text(VALID + "".join(line.replace("00000000", f"{i:08d}") for i in range(count)))
    head = path.read_bytes()[:MAX_BYTES]
    return path, head.count(b"\n") + 1


def test_a_map_over_the_size_cap_is_refused_where_the_cap_falls(tmp_path: Path) -> None:
    """A map over the cap (2 MiB) is not parsed: one error where the cap falls, naming its size and the cap."""
    path, line = oversized(tmp_path)
    size = path.stat().st_size
    config, problems = validate(path)
    assert config is None
    assert [(p.line, p.path) for p in problems] == [(line, "")]
    assert problems[0].message == (
        f"the map is {size} bytes, over the size cap of {MAX_BYTES // 2**20} MiB ({MAX_BYTES} bytes); "
        "it is not read past here"
    )
    assert_refused(ctl_validate(path), path, [str(problems[0])[len(str(path)) + 1 :]], "stdout")


def test_a_map_of_exactly_the_cap_is_read(tmp_path: Path) -> None:
    """The cap is inclusive: a map of exactly the cap is parsed (here, to its one real mistake at the end)."""
    path = tmp_path / "cap.yaml"
    body = VALID + "x-pad: "
    path.write_text(body + "a" * (MAX_BYTES - len(body) - len("\nbogus: 1\n")) + "\nbogus: 1\n")
    assert path.stat().st_size == MAX_BYTES
    _, problems = validate(path)
    assert [p.message for p in problems] == ["unknown key 'bogus'"]


def test_a_directory_is_a_located_error(tmp_path: Path) -> None:
    """A directory given as the map is an error at the file, exit 78."""
    config, problems = validate(tmp_path)
    assert config is None
    assert shown(problems, str(tmp_path)) == ["1:1: cannot read the map: Is a directory"]
    assert_refused(ctl_validate(tmp_path), tmp_path, ["1:1: cannot read the map: Is a directory"], "stdout")


def test_a_missing_file_and_a_symlink_loop_are_located_errors(tmp_path: Path) -> None:
    """Files that cannot be opened (missing; a symlink loop, which root cannot read either) are errors, exit 78."""
    loop = tmp_path / "loop.yaml"
    loop.symlink_to(loop)
    cases = {tmp_path / "missing.yaml": "No such file or directory", loop: "Too many levels of symbolic links"}
    for path, reason in cases.items():
        want = [f"1:1: cannot read the map: {reason}"]
        assert shown(validate(path)[1], str(path)) == want
        assert_refused(ctl_validate(path), path, want, "stdout")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a mode-000 file")
def test_an_unreadable_file_is_a_located_error(tmp_path: Path) -> None:
    """A map without read permission is an error at the file, exit 78."""
    path = tmp_path / "secret.yaml"
    path.write_text(VALID)
    path.chmod(0)
    want = ["1:1: cannot read the map: Permission denied"]
    assert shown(validate(path)[1], str(path)) == want
    assert_refused(ctl_validate(path), path, want, "stdout")


# ---------------------------------------------------------------------------------------------------------------
# Never constructed, bounded, and the last line of defence


def test_python_tags_are_never_constructed(tmp_path: Path) -> None:
    """`!!python/object/apply:os.mkdir` is refused at its place; the directory it names is never made."""
    target = tmp_path / "made"
    text = f'x-evil: !!python/object/apply:os.mkdir ["{target}"]\nx-too: !!python/object/new:os.mkdir ["{target}"]\n'
    _, problems = compose(text + VALID, "evil.yaml")
    assert [(p.line, p.column, p.message) for p in problems] == [
        (1, 9, "unknown tag '!!python/object/apply:os.mkdir'"),
        (2, 8, "unknown tag '!!python/object/new:os.mkdir'"),
    ]
    assert not target.exists()


def test_billion_laughs_is_refused_once_without_expanding() -> None:
    """Ten aliases of ten aliases, 30 levels (10**30 nodes), is refused at the alias crossing the bound, once."""
    text = "x-l0: &l0 [lol]\n" + "".join(
        f"x-l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 10)}]\n" for i in range(1, 31)
    )
    _, problems = compose(text, "lol.yaml")
    assert [p.message for p in problems] == [f"aliases expand the map by more than {MAX_ALIAS_NODES} nodes"]
    # x-l1..x-l4 add 23,450 nodes through aliases, each alias of x-l5 another 21,111: the ninth crosses 200,000
    assert (problems[0].line, problems[0].path) == (6, "x-l5[8]")


def test_anchors_used_for_defaults_are_not_an_alias_bomb() -> None:
    """A realistic use of aliases, 2,000 fields merging one set of defaults, reads without any problem."""
    fields = "".join(f"    f{i}: {{<<: *d, from: {{input: {i}}}}}\n" for i in range(2000))
    text = "x-defaults: &d {type: REAL, scale: 0.1, offset: 0, unit: bar}\nfields:\n" + fields
    root, problems = compose(text, "ok.yaml")
    assert problems == []
    assert root is not None


def test_an_unexpected_exception_becomes_one_problem_and_is_logged(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    """validate() never raises: a bug in parsing is one Problem at the file naming the exception, logged with it."""
    path = tmp_path / "map.yaml"
    path.write_text(VALID)

    def broken(text: str, file: str) -> tuple[None, list[Problem]]:
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr("gatewayd.config.parse_map", broken)
    with caplog.at_level(logging.ERROR, logger="gatewayd.config"):
        config, problems = validate(path)
    assert config is None
    assert shown(problems, str(path)) == [
        "1:1: internal error while reading the map: RecursionError: maximum recursion depth exceeded"
    ]
    assert caplog.records[0].exc_info is not None
    assert caplog.records[0].exc_info[0] is RecursionError


def test_brackets_inside_plain_scalars_are_no_flow_nesting() -> None:
    """130 values like `a[b` are text, not open flow collections: the depth bound counts only what PyYAML's
    scanner opens (a text pre-scan before it refused such a map at line 129)."""
    from gatewayd.config.yamlmarks import compose

    root, problems = compose("".join(f"k{i}: a[b\n" for i in range(130)), "t.yaml")
    assert problems == [] and root is not None
