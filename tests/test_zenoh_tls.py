"""docs/zenoh.md's TLS and access-control example works: mutual TLS, a deny-by-default policy, gatewayd's file.

The two JSON5 blocks of the doc are used as written, with the certificate directory replaced by a temporary
one (certificates made here by openssl, as the doc says) and the router's listen address by a free loopback
port. gatewayd's publisher connects through `config:`; a client with robot1's certificate hears its
segments, a put outside the allowed keys never arrives, a client without a certificate is refused.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gatewayd.model import Ros2Settings, ZenohSettings
from gatewayd.zenoh.session import open_session
from tests.test_zenoh_publisher import F64MA, free_port, until
from tests.test_zenoh_publisher import daemon as daemon_fixture  # noqa: F401 -- the `daemon` fixture, shared

DOC = Path(__file__).parent.parent / "docs" / "zenoh.md"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make certificates")


def make_certificates(where: Path) -> None:
    """The doc's openssl steps, for a CA, the router and robot1 (short-lived, loopback names)."""
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=where, check=True, capture_output=True, timeout=60)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=test CA")
    for name in ("router", "robot1"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj",
            f"/CN={name}")
        (where / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out",
            f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext")


def doc_configs(certs: Path, port: int) -> tuple[str, str]:
    """The router's and gatewayd's JSON5 from the doc, pointed at `certs` and a loopback port."""
    blocks = re.findall(r"```json5\n(.*?)```", DOC.read_text(), re.S)
    assert len(blocks) == 2, "docs/zenoh.md should hold the router's and gatewayd's example config"
    router, gateway = (b.replace("/etc/gatewayd/tls", str(certs)) for b in blocks)
    assert "tls/0.0.0.0:7447" in router
    return router.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}"), gateway


async def test_the_documented_tls_and_access_control_setup(tmp_path: Path, daemon_fixture: Any  # noqa: F811
                                                           ) -> None:
    """mTLS + deny-by-default ACL from the doc: robot1's keys flow, others are dropped, no certificate no link."""
    make_certificates(tmp_path)
    port = free_port()
    router_text, gateway_text = doc_configs(tmp_path, port)
    (tmp_path / "router.json5").write_text(router_text)
    (tmp_path / "gatewayd.json5").write_text(gateway_text)
    router = zenoh.open(zenoh.Config.from_file(str(tmp_path / "router.json5")))
    sessions: list[zenoh.Session] = [router]
    try:
        settings = ZenohSettings(connect=(f"tls/localhost:{port}",), ros2=Ros2Settings(namespace="/robot1"),
                                 robot="robot1", config=str(tmp_path / "gatewayd.json5"))
        other = open_session(settings, listen=False)  # robot1's certificate, as a dashboard on robot1 would
        sessions.append(other)
        heard: list[str] = []
        other.declare_subscriber(f"0/robot1/motor_state/{F64MA}", lambda s: heard.append(str(s.key_expr)))
        other.declare_subscriber("gatewayd/robot1/**", lambda s: heard.append(str(s.key_expr)))
        denied: list[str] = []
        other.declare_subscriber("elsewhere/**", lambda s: denied.append(str(s.key_expr)))
        d = await daemon_fixture(settings)
        await until(lambda: any(k.startswith("0/") for k in heard) and any(k.startswith("gatewayd/") for k in heard))
        assert d.publisher.connected.is_set()
        sender = open_session(settings, listen=False)  # another session: a session hears its own puts locally
        sessions.append(sender)
        sender.put("elsewhere/x", b"1")
        sender.put("gatewayd/robot1/probe/x", b"1")
        await until(lambda: "gatewayd/robot1/probe/x" in heard)  # sent after the denied one, same path
        assert denied == []
        bare = zenoh.Config()
        bare.insert_json5("mode", '"client"')
        bare.insert_json5("connect/endpoints", json.dumps([f"tls/localhost:{port}"]))
        bare.insert_json5("scouting/multicast/enabled", "false")
        bare.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tmp_path / "ca.pem")))
        bare.insert_json5("connect/timeout_ms", "1000")
        with pytest.raises(zenoh.ZError):
            sessions.append(zenoh.open(bare))
    finally:
        for s in sessions[::-1]:
            s.close()  # type: ignore[no-untyped-call]
