"""SIGHUP with a map the parser cannot take: one structured event, READY=1 with a STATUS, the old map runs on."""

from __future__ import annotations

import json
import signal
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.rig import Rig, until
from tests.test_control import MAP
from tools.sim.server import SimServer

# An impossible date: PyYAML's timestamp constructor raises ValueError from inside the parser.
BAD_PREFIX = "x-note: 2024-02-30\n"


class NotifySocket:
    """The systemd side of sd_notify: a datagram socket the daemon finds in $NOTIFY_SOCKET."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setblocking(False)
        self.datagrams: list[str] = []

    def drain(self) -> list[str]:
        for _ in range(10_000):
            try:
                self.datagrams.append(self.sock.recv(65536).decode())
            except BlockingIOError:
                break
        return self.datagrams

    def after(self, index: int, text: str) -> int | None:
        """Index of the first datagram after `index` that contains `text`."""
        return next((i for i, d in enumerate(self.drain()) if i > index and text in d), None)


@pytest.fixture
def notify(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[NotifySocket]:
    sock = NotifySocket(tmp_path / "notify.sock")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify.sock"))
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    try:
        yield sock
    finally:
        sock.sock.close()


def _non_json(text: str) -> list[str]:
    bad = []
    for line in text.splitlines():
        try:
            json.loads(line)
        except ValueError:
            bad.append(line)
    return bad


async def _reload(rig: Rig, notify: NotifySocket) -> str:
    """SIGHUP; wait for RELOADING=1 and then READY=1; the READY datagram."""
    start = len(notify.drain()) - 1
    rig.signal(signal.SIGHUP)
    await until(lambda: notify.after(start, "RELOADING=1") is not None, what="RELOADING=1")
    reloading = notify.after(start, "RELOADING=1")
    assert reloading is not None
    await until(lambda: notify.after(reloading, "READY=1") is not None, 10.0, "READY=1 after RELOADING=1")
    ready = notify.after(reloading, "READY=1")
    assert ready is not None
    return notify.datagrams[ready]


@pytest.mark.timeout(60)
async def test_reload_refused_by_a_throwing_parser_ends_with_ready_and_status(tmp_path: Path,
                                                                              notify: NotifySocket) -> None:
    """A map the parser throws on: one `reload refused` event, no non-JSON line, READY=1 + STATUS, polling on."""
    async with SimServer() as plc, Rig(tmp_path, MAP, plc=plc.port) as rig:
        await until(lambda: "READY=1" in "".join(notify.drain()), what="READY=1 at start")
        await until(lambda: rig.segment("d", "n")["quality"] == "GOOD", what="polling")
        good = rig.map_path.read_text()
        rig.map_path.write_text(BAD_PREFIX + good)

        ready = await _reload(rig, notify)
        status = next(line for line in ready.splitlines() if line.startswith("STATUS="))
        assert status == f"STATUS=reload refused: 1 error(s) in {rig.map_path}; the old map runs on", ready
        refused = [e for e in rig.events() if e.get("event") == "reload refused"]
        assert len(refused) == 1, refused
        assert refused[0]["map"] == str(rig.map_path) and refused[0]["errors"] == 1
        assert all(isinstance(p, str) for p in refused[0]["problems"]) and refused[0]["problems"]
        assert refused[0]["level"] == "error"
        seq = rig.segment("d", "n")["seq"]
        await until(lambda: rig.segment("d", "n")["seq"] > seq + 3, what="the old map still polling")

        rig.map_path.write_text(good.replace("poll: 50ms", "poll: 40ms"))
        ready = await _reload(rig, notify)
        assert "reload refused" not in ready
        await until(lambda: any(e.get("event") == "map reloaded" for e in rig.events()), what="reloaded")
        assert (await rig.status())["devices"]["d"]["poll_ms"] == 40
        assert len([e for e in rig.events() if e.get("event") == "reload refused"]) == 1
        assert not _non_json(rig.log()), _non_json(rig.log())[:5]
