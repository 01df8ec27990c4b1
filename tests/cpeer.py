"""Build and drive the C ROBIN peer (tests/c/robin_peer.c) for a segment, from a header of render_header.

    binary = build_peer(tmp_path, header_path, layout)     # gcc, once per segment layout
    fields, raw = read_once(binary, name)                  # robin_peer --name NAME read  (then unlinks!)
    write_once(binary, name, {"speed_setpoint": 1.5})      # robin_peer --name NAME write P=V ...
    with start_peer(binary, name, "serve") as peer:        # a long-running reader/writer, like a ROS node
        fields, raw = peer.read()
        peer.write({"x": 1})
    # leaving the block sends "quit": the peer munmaps and unlinks data and semaphore, as robin_bridge does

The peer's command line (see the comment at the top of robin_peer.c):

    robin_peer [--keep] [--name NAME] read | write PATH=VALUE... | hold | serve

Every invocation opens exactly as robin_bridge does (sem_open O_CREAT 0700 1, shm_open O_CREAT|O_RDWR
0700, ftruncate, mmap) and, unless `--keep`, unlinks data and semaphore on exit as robin_bridge's
destructor does. PATH is a member's C access path from gatewayd.shm.layout.leaves (`pose.x`, `joints[2]`,
`stamp.secs`); values print as C prints them (%.9g for REAL, %.17g for LREAL, strings raw). `hold` takes the
semaphore and blocks until killed. Peers may run as another user (`user=`): the binary is then built into a
world-readable directory.
"""

from __future__ import annotations

import os
import pwd
import shutil
import signal
import subprocess
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType

from gatewayd.model import Prim, Scalar
from gatewayd.shm.layout import Layout, leaves

SOURCE = Path(__file__).parent / "c" / "robin_peer.c"
TIMEOUT = 10.0

_KINDS = {
    Prim.BOOL: "K_U8",
    Prim.BYTE: "K_I8",
    Prim.SINT: "K_I8",
    Prim.USINT: "K_U8",
    Prim.INT: "K_I16",
    Prim.UINT: "K_U16",
    Prim.DINT: "K_I32",
    Prim.UDINT: "K_U32",
    Prim.LINT: "K_I64",
    Prim.ULINT: "K_U64",
    Prim.REAL: "K_F32",
    Prim.LREAL: "K_F64",
    Prim.CHAR: "K_U8",
}


def gcc_available() -> bool:
    """Whether the C peers can be built here (tests skip cleanly otherwise)."""
    return shutil.which("gcc") is not None


def fields_header(header_path: Path, layout: Layout) -> str:
    """peer_fields.h for one segment: the struct from `header_path` and a table of its elementary members."""
    t = f"struct {layout.name}"
    rows = []
    for leaf in leaves(layout):
        kind = _KINDS[leaf.type.prim] if isinstance(leaf.type, Scalar) else "K_STR"
        rows.append(f'    {{"{leaf.path}", {kind}, offsetof({t}, {leaf.path}), sizeof((({t} *)0)->{leaf.path})}},')
    return "\n".join(
        [
            f'#include "{header_path.resolve()}"',
            "#include <stddef.h>",
            f"#define PEER_T {t}",
            f'#define PEER_DEFAULT_NAME "{layout.name}"',
            "static const struct peer_field peer_fields[] = {",
            *rows,
            "};",
            "#define PEER_FIELD_COUNT (sizeof peer_fields / sizeof peer_fields[0])",
            "",
        ]
    )


def build_peer(tmp_path: Path, header_path: Path, layout: Layout) -> Path:
    """Compile robin_peer for `layout`'s struct from `header_path`; the binary's path (in `tmp_path`)."""
    out = tmp_path / f"robin_peer_{layout.name}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "peer_fields.h").write_text(fields_header(header_path, layout))
    binary = out / "robin_peer"
    cmd = ["gcc", "-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{out}", str(SOURCE), "-o", str(binary)]
    result = subprocess.run([*cmd, "-pthread", "-lrt"], capture_output=True, text=True, timeout=60, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"gcc failed:\n{result.stderr}")
    return binary


def parse_read(stdout: str) -> tuple[dict[str, str], bytes]:
    """A `read`'s output: every member's printed value by path, and the struct's raw bytes."""
    fields: dict[str, str] = {}
    raw = b""
    for line in stdout.splitlines():
        path, sep, value = line.partition("=")
        if not sep:
            continue
        if path == "hex":
            raw = bytes.fromhex(value)
        else:
            fields[path] = value
    return fields, raw


def run_peer(
    binary: Path, name: str, *args: str, keep: bool = False, user: str | None = None
) -> subprocess.CompletedProcess[str]:
    """One invocation to completion (raises on a non-zero exit)."""
    cmd = [str(binary), *(["--keep"] if keep else []), "--name", name, *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT, check=True, **_as_user(user))


def read_once(binary: Path, name: str, *, keep: bool = False) -> tuple[dict[str, str], bytes]:
    """`read` in a fresh process; without `keep` it unlinks the segment on exit, as robin_bridge would."""
    return parse_read(run_peer(binary, name, "read", keep=keep).stdout)


def write_once(binary: Path, name: str, values: Mapping[str, object], *, keep: bool = False) -> None:
    """`write` in a fresh process: the whole struct, zero but for `values` (by leaf path)."""
    run_peer(binary, name, "write", *assignments(values), keep=keep)


def assignments(values: Mapping[str, object]) -> list[str]:
    """PATH=VALUE arguments (booleans as 0/1)."""
    return [f"{k}={int(v) if isinstance(v, bool) else v}" for k, v in values.items()]


class Peer:
    """A running robin_peer (`serve` or `hold`), started by `start_peer`."""

    def __init__(self, process: subprocess.Popen[str], mode: str) -> None:
        self.process = process
        self.mode = mode

    @property
    def pid(self) -> int:
        return self.process.pid

    def line(self) -> str:
        """The next line of its output (raises if it exited)."""
        assert self.process.stdout is not None
        text = self.process.stdout.readline()
        if not text:
            raise RuntimeError(f"robin_peer exited ({self.process.wait(TIMEOUT)})")
        return text.rstrip("\n")

    def command(self, text: str) -> None:
        assert self.process.stdin is not None
        self.process.stdin.write(text + "\n")
        self.process.stdin.flush()

    def read(self) -> tuple[dict[str, str], bytes]:
        """`read` in the serving peer: a sem_wait/memcpy/sem_post of the whole struct."""
        self.command("read")
        lines = []
        while not (line := self.line()).startswith("hex="):
            lines.append(line)
        return parse_read("\n".join([*lines, line]))

    def write(self, values: Mapping[str, object]) -> None:
        self.command("write " + " ".join(assignments(values)))
        reply = self.line()
        if reply != "ok":
            raise RuntimeError(f"robin_peer: {reply}")

    def quit(self) -> int:
        """Leave as robin_bridge does (unlinking unless --keep) and wait for the exit status.

        A `hold` peer cannot leave: it is killed, still holding the semaphore.
        """
        if self.mode == "hold":
            self.kill()
        elif self.process.poll() is None:
            self.command("quit")
        return self.process.wait(TIMEOUT)

    def kill(self) -> None:
        """SIGKILL: no cleanup at all, a held semaphore stays taken."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
        self.process.wait(TIMEOUT)

    def __enter__(self) -> Peer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            if self.process.poll() is None and self.process.stdin is not None and not self.process.stdin.closed:
                self.quit()
        finally:
            self.kill()
            for stream in (self.process.stdin, self.process.stdout):
                if stream is not None:
                    stream.close()


def start_peer(binary: Path, name: str, mode: str = "serve", *, keep: bool = False, user: str | None = None) -> Peer:
    """Start `serve` (answers commands) or `hold` (takes the semaphore); returns once it says ready/held."""
    cmd = [str(binary), *(["--keep"] if keep else []), "--name", name, mode]
    process = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1, **_as_user(user)
    )
    peer = Peer(process, mode)
    expected = {"serve": "ready", "hold": "held"}[mode]
    first = peer.line()
    if first != expected:
        peer.kill()
        raise RuntimeError(f"robin_peer {mode}: expected {expected!r}, got {first!r}")
    return peer


def world_readable_copy(binary: Path, directory: Path) -> Path:
    """A copy of `binary` another user can run: in `directory`, made 0755 (its parents must be searchable)."""
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o755)
    target = directory / binary.name
    shutil.copy2(binary, target)
    os.chmod(target, 0o755)
    return target


def _as_user(user: str | None) -> dict[str, object]:
    if user is None:
        return {}
    return {"user": user, "group": _primary_group(user), "extra_groups": []}


def _primary_group(user: str) -> int:
    return pwd.getpwnam(user).pw_gid
