"""Cross-version: an older eclipse-zenoh 1.x as the router and ROS side, gatewayd's publisher on ours.

rmw_zenoh's current releases pin zenoh 1.8.0; the nearest wheel, 1.7.2, stands in for it (1.4.0 for older
Jazzy snapshots). The old side runs in its own interpreter (a separate venv): `make test` builds
`.venv-zenoh-1.7.2` and sets `GATEWAYD_OLD_ZENOH_PYTHON` to its python (`make test OLD_ZENOH=1.4.0` for another
release). Skipped, saying so, when that venv could not be built. The old side is a router
(peers_failover_brokering off, as rmw_zenohd) that also
subscribes to the graph and to the data key, and prints what it got as JSON; this test checks that with the
ROS-side rules of test_zenoh_wire.py and rosbags.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from rosbags.typesys import Stores, get_typestore

from gatewayd.model import Ros2Settings, ZenohSettings
from gatewayd.zenoh import attachment, liveliness
from tests.test_zenoh_publisher import F64MA, free_port
from tests.test_zenoh_publisher import daemon as daemon_fixture  # noqa: F401 -- the `daemon` fixture, shared
from tests.test_zenoh_wire import parse_token

OLD = os.environ.get("GATEWAYD_OLD_ZENOH_PYTHON")
pytestmark = pytest.mark.skipif(not OLD, reason="set GATEWAYD_OLD_ZENOH_PYTHON to a python with an older eclipse-zenoh")

OLD_SIDE = r'''
import json, sys, threading, time, zenoh
port, key, want = sys.argv[1], sys.argv[2], int(sys.argv[3])
cfg = zenoh.Config()
cfg.insert_json5("mode", '"router"')
cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("scouting/gossip/enabled", "false")
cfg.insert_json5("routing/router/peers_failover_brokering", "false")
s = zenoh.open(cfg)
lock = threading.Lock()
tokens, samples = [], []
def on_token(x):
    with lock: tokens.append([str(x.key_expr), str(x.kind)])
def on_sample(x):
    with lock: samples.append([x.payload.to_bytes().hex(), x.attachment.to_bytes().hex() if x.attachment else None])
s.liveliness().declare_subscriber("@ros2_lv/0/**", on_token, history=True)
s.declare_subscriber(key, on_sample)
print("ready", flush=True)
deadline = time.time() + 30
while time.time() < deadline:
    with lock:
        if len(samples) >= want and len(tokens) >= 2: break
    time.sleep(0.05)
import importlib.metadata as m
with lock:
    print(json.dumps({"version": m.version("eclipse-zenoh"), "tokens": tokens, "samples": samples}), flush=True)
s.close()
'''


async def test_an_older_zenoh_router_and_ros_side_hear_gatewayd(
    tmp_path: Path, daemon_fixture: Any  # noqa: F811 -- pytest passes the imported fixture by its name
) -> None:
    """Tokens parse by rmw's rules, attachments count from 1 with the MP token's GID, CDR decodes."""
    assert OLD is not None
    script = tmp_path / "old_side.py"
    script.write_text(OLD_SIDE)
    port = free_port()
    key = f"0/robot1/motor_state/{F64MA}"
    proc = await asyncio.create_subprocess_exec(OLD, str(script), str(port), key, "5", stdout=subprocess.PIPE,
                                                stderr=subprocess.PIPE)
    try:
        assert proc.stdout is not None
        assert (await asyncio.wait_for(proc.stdout.readline(), 30)).strip() == b"ready"
        settings = ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",), ros2=Ros2Settings(namespace="/robot1"))
        await daemon_fixture(settings)
        out = json.loads(await asyncio.wait_for(proc.stdout.readline(), 40))
    finally:
        if proc.returncode is None:
            proc.kill()
        await proc.wait()
    assert not out["version"].startswith("1.10"), out["version"]
    print(f"old side: eclipse-zenoh {out['version']}", file=sys.stderr)
    tokens = [t for t, kind in out["tokens"] if kind.endswith("PUT")]
    kinds = sorted(parse_token(t).kind for t in tokens)
    assert kinds == ["MP", "MP", "MS", "NN"]  # the segment's publisher and /diagnostics' (the health segment)
    assert sum("/MP/" in t and "diagnostics" in t for t in tokens) == 1
    mp = next(t for t in tokens if "/MP/" in t and "motor_state" in t)
    atts = [attachment.decode(bytes.fromhex(a)) for _, a in out["samples"]]
    assert len(atts) >= 5 and [a.seq for a in atts] == list(range(atts[0].seq, atts[0].seq + len(atts)))
    assert {a.gid for a in atts} == {liveliness.gid(mp)}
    ros = get_typestore(Stores.ROS2_JAZZY)
    msgs = [ros.deserialize_cdr(bytes.fromhex(p), "std_msgs/msg/Float64MultiArray") for p, _ in out["samples"]]
    assert all(len(m.data) == 2 for m in msgs)
