"""The unit's IP allow-list for a map: the drop-in `gatewayd.service.d/20-network.conf` that tools/install.sh writes.

The unit denies every IP address (`IPAddressDeny=any`) except loopback. This module names, from the map, the
other addresses gatewayd talks to: every Modbus TCP, Modbus UDP and RTU-over-TCP bus's host and every zenoh
endpoint it connects to (the endpoints the daemon's own zenoh config ends up with, a site file's included).
Each is allowed as a single address (/32, /128), not its subnet: a gateway has no business with the rest of the
cell's network, and a /24 would let a compromised daemon reach every PLC and HMI on it.

Host names are resolved now, when the drop-in is written; the daemon resolves them again at every connect, so
the resolvers of /etc/resolv.conf are allowed too. A name whose address changes later (DHCP) needs the drop-in
written again. Listen endpoints and zenoh peer mode accept links from addresses no map names: those are warned
about, and `--allow` adds them (a subnet is fine there).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import socket
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from gatewayd.model import Config, ModbusRtuOverTcpBus, ModbusTcpBus, ModbusUdpBus, ZenohSettings

DROPIN = "20-network.conf"
Resolver = Callable[[str], Sequence[str]]
IpNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network


@dataclass(frozen=True, slots=True)
class Peer:
    """One thing of the map that talks IP: what it is, the host as the map spells it, and its addresses."""

    what: str
    host: str
    addresses: tuple[str, ...]


@dataclass(slots=True)
class Plan:
    """What the drop-in allows (besides loopback), and what the operator should know about it."""

    peers: list[Peer] = field(default_factory=list)
    extra: list[IpNetwork] = field(default_factory=list)
    resolvers: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def resolve(host: str) -> Sequence[str]:
    """The addresses a host name has now (what getaddrinfo, hence the daemon, would connect to)."""
    infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    return [str(info[4][0]) for info in infos]


def locator_host(locator: str) -> str | None:
    """The host of a zenoh locator (`tcp/10.0.0.5:7447`, `tls/[fe80::1]:7447#iface=eth0`); None if it is not IP."""
    proto, _, rest = locator.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic", "ws") or not rest:
        return None  # unixsock-stream, serial, vsock...: not IP
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        return address[1:].split("]", 1)[0].split("%", 1)[0]
    return address.rsplit(":", 1)[0]


def zenoh_endpoints(settings: ZenohSettings) -> tuple[list[str], list[str]]:
    """The connect and listen endpoints of the daemon's zenoh session, built as the daemon builds it."""
    from gatewayd.zenoh.session import zenoh_config

    cfg = zenoh_config(settings)

    def endpoints(key: str) -> list[str]:
        value = cfg.get_json(key)
        got = json.loads(value) if isinstance(value, str) else value
        if isinstance(got, dict):  # zenoh's per-mode form: {router: [...], peer: [...], client: [...]}
            got = got.get(settings.mode, [])
        return [str(e) for e in got or []]

    return endpoints("connect/endpoints"), endpoints("listen/endpoints")


def _is_loopback(address: str) -> bool:
    return ipaddress.ip_address(address).is_loopback


def plan(config: Config, *, allow: Iterable[str] = (), resolver: Resolver = resolve,
         resolv_conf: Path = Path("/etc/resolv.conf")) -> Plan:
    """The allow-list for `config`; names are resolved with `resolver`, unresolvable ones are warned about."""
    out = Plan(extra=[ipaddress.ip_network(a, strict=False) for a in allow])
    hosts: list[tuple[str, str]] = [(f"bus {b.name}", b.host) for b in config.buses
                                    if isinstance(b, ModbusTcpBus | ModbusUdpBus | ModbusRtuOverTcpBus)]
    for b in config.buses:
        if getattr(b, "interface", None) == "socketcand":
            out.warnings.append(f"bus {b.name}: socketcand reaches its server over TCP; add it with --allow ADDRESS")
    if config.zenoh is not None:
        connect, listen = zenoh_endpoints(config.zenoh)
        hosts += [(f"zenoh {e}", h) for e in connect if (h := locator_host(e)) is not None]
        for e in listen:
            h = locator_host(e)
            if h is not None and not (_literal(h) and _is_loopback(h)):
                out.warnings.append(f"zenoh listens on {e}: peers that connect in need --allow (their address or "
                                    "subnet)")
        if config.zenoh.mode == "peer":
            out.warnings.append("zenoh peer mode: peers found by gossip need --allow (their address or subnet)")
    named = False
    for what, host in hosts:
        if _literal(host):
            out.peers.append(Peer(what, host, (str(ipaddress.ip_address(host)),)))
            continue
        named = True
        try:
            addresses = tuple(dict.fromkeys(resolver(host)))
        except OSError as exc:
            out.warnings.append(f"{what}: {host} does not resolve ({exc}); it stays blocked until this is re-run")
            continue
        out.peers.append(Peer(what, host, addresses))
        out.warnings.append(f"{what}: {host} resolved now to {', '.join(addresses)}; if its address changes "
                            "(DHCP), run tools/install.sh again")
    if named:
        out.resolvers = [a for a in _nameservers(resolv_conf) if not _is_loopback(a)]
    return out


def _literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _nameservers(resolv_conf: Path) -> list[str]:
    """The `nameserver` addresses of resolv.conf (the daemon's getaddrinfo asks them)."""
    try:
        lines = resolv_conf.read_text().splitlines()
    except OSError:
        return []
    found = []
    for line in lines:
        words = line.split()
        if len(words) >= 2 and words[0] == "nameserver" and _literal(words[1].split("%", 1)[0]):
            found.append(words[1].split("%", 1)[0])
    return found


def _host_net(address: str) -> str:
    """One address as a host network: 10.0.0.5/32, fd00::5/128."""
    return str(ipaddress.ip_network(address))


def render(config: Config, p: Plan) -> str:
    """The drop-in: loopback, then one IPAddressAllow= per peer with what it is for as a comment."""
    lines = [f"# Written by tools/install.sh from {config.path} (gatewayctl unit-network): the IP addresses",
             "# gatewayd may talk to; the unit denies every other one (IPAddressDeny=any). Re-run after editing",
             "# the map's hosts or zenoh endpoints, then: systemctl daemon-reload && systemctl restart gatewayd",
             "[Service]", "IPAddressAllow=localhost"]
    seen = {"localhost"}
    for peer in p.peers:
        nets = [_host_net(a) for a in peer.addresses if not _is_loopback(a)]
        shown = peer.host if peer.addresses == (peer.host,) else f"{peer.host} -> {', '.join(peer.addresses)}"
        lines.append(f"# {peer.what}: {shown}" + ("" if nets else " (loopback)"))
        lines += [f"IPAddressAllow={n}" for n in nets if n not in seen]
        seen.update(nets)
    if p.resolvers:
        lines.append("# name resolution (the map names hosts): the resolvers of /etc/resolv.conf")
        lines += [f"IPAddressAllow={n}" for n in map(_host_net, p.resolvers) if n not in seen]
        seen.update(map(_host_net, p.resolvers))
    if p.extra:
        lines.append("# --allow")
        lines += [f"IPAddressAllow={n}" for n in map(str, p.extra) if n not in seen]
    return "\n".join(lines) + "\n"


def run(config: Config, args: argparse.Namespace) -> int:
    """`gatewayctl unit-network MAP [--allow NET] [-o FILE]`: the drop-in on stdout or in FILE, warnings on stderr."""
    try:
        p = plan(config, allow=args.allow or ())
    except ValueError as exc:
        print(f"gatewayctl: unit-network: {exc}", file=sys.stderr)
        return 64
    for w in p.warnings:
        print(f"warning: {w}", file=sys.stderr)
    text = render(config, p)
    if args.output:
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    return 0
