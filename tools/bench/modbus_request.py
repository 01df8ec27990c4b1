"""Modbus TCP per request: client CPU of one 100-register read, our MBAP master vs libmodbus and pymodbus.

    python -m tools.bench.modbus_request [--quick]

One server, a separate process so that its CPU is not counted: libmodbus's own TCP server (C, gcc -O2,
built here from the source below; one client at a time, as the clients run one after another), or, where
libmodbus cannot be built, the pymodbus simulator (`tools.sim.server.SimServer`). Against it, in the same
run, each client in a process of its own reads holding registers 0..99 of unit 1 in a loop, one request
at a time, and measures its own process CPU time (user + system, CLOCK_PROCESS_CPUTIME_ID, what
getrusage sums) over the measured requests only, after a warm-up:

- gatewayd's MBAP master (`gatewayd.drivers.mbap.MbapDriver.read`, the image included), on asyncio (the
  daemon's loop) and on uvloop;
- pymodbus's AsyncModbusTcpClient (`read_holding_registers`), on asyncio and on uvloop;
- a minimal asyncio Protocol that sends a fixed request and awaits a future per reply: the floor of any
  asyncio client, for reference;
- libmodbus's C client (`modbus_read_registers`), skipped with a message where libmodbus-dev is missing.

Repetitions interleave the clients (each repetition runs all of them, in a rotated order); figures are
medians with [min-max]. Targets (issue 11): ours <= 1.5x libmodbus and <= 0.4x pymodbus.

The children: `python -m tools.bench.modbus_request --client NAME --port P --n N [--loop uvloop]`
prints {"cpu_ns", "n", "wall_ns"}; `--serve` runs the pymodbus server and prints its port.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from tools.bench.common import Figure, Stat, ratios, read_line, stop

COUNT = 100  # registers per read

_C_COMMON = r"""
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <modbus.h>
"""

# libmodbus's server: listens on 127.0.0.1, an ephemeral port (printed), serves one client after another.
SERVER_C = _C_COMMON + r"""
#include <netinet/in.h>
#include <sys/socket.h>
int main(void) {
    modbus_t *ctx = modbus_new_tcp("127.0.0.1", 0);
    modbus_mapping_t *map = modbus_mapping_new(256, 256, 256, 256);
    if (ctx == NULL || map == NULL) return 1;
    for (int i = 0; i < 256; i++) map->tab_registers[i] = (uint16_t)i;
    int listener = modbus_tcp_listen(ctx, 4);
    if (listener < 0) { fprintf(stderr, "listen: %s\n", modbus_strerror(errno)); return 1; }
    struct sockaddr_in addr; socklen_t len = sizeof addr;
    getsockname(listener, (struct sockaddr *)&addr, &len);
    printf("%d\n", ntohs(addr.sin_port)); fflush(stdout);
    uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
    for (;;) {
        int s = listener;
        if (modbus_tcp_accept(ctx, &s) < 0) continue;
        for (;;) {
            int rc = modbus_receive(ctx, query);
            if (rc > 0) modbus_reply(ctx, query, rc, map);
            else if (rc < 0) break;  /* the client closed */
        }
        close(modbus_get_socket(ctx));
    }
}
"""

CLIENT_C = _C_COMMON + r"""
static long long ns(clockid_t clock) {
    struct timespec t; clock_gettime(clock, &t); return t.tv_sec * 1000000000LL + t.tv_nsec;
}
int main(int argc, char **argv) {
    if (argc != 5) return 2;
    int n = atoi(argv[3]), warmup = atoi(argv[4]);
    modbus_t *ctx = modbus_new_tcp(argv[1], atoi(argv[2]));
    if (ctx == NULL || modbus_set_slave(ctx, 1) < 0 || modbus_connect(ctx) < 0) {
        fprintf(stderr, "connect: %s\n", modbus_strerror(errno)); return 1;
    }
    uint16_t regs[MODBUS_MAX_READ_REGISTERS];
    for (int i = 0; i < warmup; i++) {
        if (modbus_read_registers(ctx, 0, 100, regs) != 100) { fprintf(stderr, "read failed\n"); return 1; }
    }
    long long cpu = ns(CLOCK_PROCESS_CPUTIME_ID), wall = ns(CLOCK_MONOTONIC);
    for (int i = 0; i < n; i++) {
        if (modbus_read_registers(ctx, 0, 100, regs) != 100) { fprintf(stderr, "read failed\n"); return 1; }
    }
    cpu = ns(CLOCK_PROCESS_CPUTIME_ID) - cpu; wall = ns(CLOCK_MONOTONIC) - wall;
    if (regs[99] != 99) { fprintf(stderr, "register 99 holds %u\n", regs[99]); return 1; }
    printf("{\"cpu_ns\": %lld, \"n\": %d, \"wall_ns\": %lld}\n", cpu, n, wall);
    modbus_close(ctx); modbus_free(ctx);
    return 0;
}
"""


@dataclass(frozen=True, slots=True)
class Plan:
    requests: int
    warmup: int
    reps: int


FULL = Plan(requests=10000, warmup=500, reps=5)
QUICK = Plan(requests=200, warmup=20, reps=1)

# name in the table -> (--client, --loop); "libmodbus" is the C binary.
PY_CLIENTS: dict[str, tuple[str, str]] = {
    "gatewayd MBAP master, asyncio": ("ours", "asyncio"),
    "pymodbus AsyncModbusTcpClient, asyncio": ("pymodbus", "asyncio"),
    "minimal asyncio Protocol, asyncio": ("protocol", "asyncio"),
    "gatewayd MBAP master, uvloop": ("ours", "uvloop"),
    "pymodbus AsyncModbusTcpClient, uvloop": ("pymodbus", "uvloop"),
}
LIBMODBUS = "libmodbus modbus_read_registers (C, gcc -O2)"
TARGET_C, TARGET_PY = 1.5, 0.4


# -- the clients (child processes) ------------------------------------------------------------------------


async def _ours(host: str, port: int) -> object:
    from gatewayd.codecs.modbus import ReadRequest
    from gatewayd.drivers.mbap import MbapDriver
    from gatewayd.model import ModbusTcpBus, Table

    driver = MbapDriver(ModbusTcpBus("bench", host, port, timeout=2.0))
    await driver.connect()
    plan = (ReadRequest(Table.HOLDING, 0, COUNT),)

    async def one() -> None:
        image = await driver.read(1, plan)
        assert image[(Table.HOLDING, COUNT - 1)] == COUNT - 1

    return one


async def _pymodbus(host: str, port: int) -> object:
    from pymodbus.client import AsyncModbusTcpClient

    client = AsyncModbusTcpClient(host, port=port, reconnect_delay=0, timeout=2.0, retries=0)
    if not await client.connect():
        raise RuntimeError(f"pymodbus cannot connect to {host}:{port}")

    async def one() -> None:
        response = await client.read_holding_registers(0, count=COUNT, device_id=1)
        assert response.registers[COUNT - 1] == COUNT - 1

    return one


class _Minimal(asyncio.Protocol):
    """Sends a fixed request, resolves one future per reply (assumed whole: 209 bytes on loopback)."""

    def __init__(self) -> None:
        self.transport: asyncio.Transport | None = None
        self.reply: asyncio.Future[bytes] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # uvloop's transports are not asyncio.Transport subclasses, but offer the same calls: cast, not assert.
        self.transport = cast(asyncio.Transport, transport)

    def data_received(self, data: bytes) -> None:
        if self.reply is not None and not self.reply.done():
            self.reply.set_result(data)


async def _protocol(host: str, port: int) -> object:
    import socket

    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_connection(_Minimal, host, port)
    transport.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    request = bytes.fromhex("0001 0000 0006 01 03 0000") + COUNT.to_bytes(2, "big")

    async def one() -> None:
        proto.reply = loop.create_future()
        transport.write(request)
        reply = await proto.reply
        assert len(reply) == 9 + 2 * COUNT

    return one


async def _client(kind: str, host: str, port: int, n: int, warmup: int) -> dict[str, int]:
    make = {"ours": _ours, "pymodbus": _pymodbus, "protocol": _protocol}[kind]
    one = await make(host, port)
    assert callable(one)
    for _ in range(warmup):
        await one()
    cpu, wall = time.process_time_ns(), time.monotonic_ns()
    for _ in range(n):
        await one()
    return {"cpu_ns": time.process_time_ns() - cpu, "n": n, "wall_ns": time.monotonic_ns() - wall}


async def _serve() -> None:
    from gatewayd.model import Table
    from tools.sim.server import SimServer

    async with SimServer(units=(1,), size=256) as sim:
        await sim.set_words(Table.HOLDING, 0, list(range(256)))
        print(sim.port, flush=True)
        await asyncio.Event().wait()


# -- the benchmark ------------------------------------------------------------------------------------------


def _build(tmp: Path) -> tuple[Path, Path] | str:
    """The C server and client, or why not."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return "no gcc"
    out = []
    for name, source in (("server", SERVER_C), ("client", CLIENT_C)):
        src, binary = tmp / f"{name}.c", tmp / name
        src.write_text(source)
        cmd = [gcc, "-O2", "-Wall", "-I/usr/include/modbus", str(src), "-o", str(binary), "-lmodbus"]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        if result.returncode != 0:
            return f"libmodbus did not build (libmodbus-dev missing? tools/deps.sh installs it): " \
                   f"{result.stderr.strip().splitlines()[0] if result.stderr.strip() else 'gcc failed'}"
        out.append(binary)
    return out[0], out[1]


async def _start_server(c_server: Path | None) -> tuple[asyncio.subprocess.Process, int]:
    if c_server is not None:
        proc = await asyncio.create_subprocess_exec(str(c_server), stdout=asyncio.subprocess.PIPE,
                                                    stdin=asyncio.subprocess.DEVNULL)
    else:
        from tools.bench.common import REPO, python_env

        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tools.bench.modbus_request", "--serve", stdout=asyncio.subprocess.PIPE,
            stdin=asyncio.subprocess.DEVNULL, cwd=REPO, env=python_env())
    try:
        port = int(await read_line(proc, 30.0, "the server's port"))
    except BaseException:
        await stop(proc)
        raise
    return proc, port


async def _run_client(name: str, port: int, plan: Plan, c_client: Path | None) -> float:
    """One client's run: CPU µs per request."""
    if name == LIBMODBUS:
        assert c_client is not None
        args = [str(c_client), "127.0.0.1", str(port), str(plan.requests), str(plan.warmup)]
    else:
        from tools.bench.common import python_env

        kind, loop = PY_CLIENTS[name]
        args = [sys.executable, "-m", "tools.bench.modbus_request", "--client", kind, "--loop", loop,
                "--port", str(port), "--n", str(plan.requests), "--warmup", str(plan.warmup)]
    env = None if name == LIBMODBUS else python_env()
    proc = await asyncio.create_subprocess_exec(*args, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE, env=env)
    out, err = await asyncio.wait_for(proc.communicate(), 300)
    if proc.returncode != 0:
        raise RuntimeError(f"{name} failed ({proc.returncode}): {err.decode(errors='replace')[-2000:]}")
    result = json.loads(out.decode().strip().splitlines()[-1])
    return float(result["cpu_ns"]) / float(result["n"]) / 1000.0


async def run(quick: bool) -> list[Figure]:
    """Every figure of this benchmark (the interface of `python -m tools.bench`)."""
    plan = QUICK if quick else FULL
    with tempfile.TemporaryDirectory(prefix="bench-modbus-") as tmp:
        built = _build(Path(tmp))
        c_server, c_client = (built if isinstance(built, tuple) else (None, None))
        skipped = built if isinstance(built, str) else ""
        names = list(PY_CLIENTS) + ([LIBMODBUS] if c_client is not None else [])
        samples: dict[str, list[float]] = {n: [] for n in names}
        server, port = await _start_server(c_server)
        try:
            for rep in range(plan.reps):
                order = names[rep % len(names):] + names[: rep % len(names)]
                for name in order:
                    samples[name].append(await _run_client(name, port, plan, c_client))
        finally:
            await stop(server)
    served = "libmodbus's C server" if c_server is not None else "the pymodbus simulator (no libmodbus)"
    return _figures(samples, served, skipped)


def _figures(samples: dict[str, list[float]], served: str, skipped: str) -> list[Figure]:
    """Each client alone, then ours against each baseline on the same loop; the targets on both loops
    (gatewayd runs on uvloop where it is installed, `--loop auto`, else on asyncio)."""
    note = f"client CPU per {COUNT}-register read; server: {served}, its own process"
    figures = [Figure("modbus_request", name, "µs/request", Stat.of(values), note=note)
               for name, values in samples.items()]
    for loop in ("asyncio", "uvloop"):
        ours, py = samples[f"gatewayd MBAP master, {loop}"], samples[f"pymodbus AsyncModbusTcpClient, {loop}"]
        r_py = ratios(ours, py)
        figures.append(Figure("modbus_request", f"gatewayd MBAP master vs pymodbus, both on {loop}", "µs/request",
                              Stat.of(ours), Stat.of(py), f"pymodbus, {loop}", r_py, f"<= {TARGET_PY}x pymodbus",
                              r_py.median <= TARGET_PY, note))
        if LIBMODBUS in samples:
            c = samples[LIBMODBUS]
            r_c = ratios(ours, c)
            figures.append(Figure("modbus_request", f"gatewayd MBAP master on {loop} vs libmodbus", "µs/request",
                                  Stat.of(ours), Stat.of(c), LIBMODBUS, r_c, f"<= {TARGET_C}x libmodbus",
                                  r_c.median <= TARGET_C, note))
    if LIBMODBUS not in samples:
        figures.append(Figure("modbus_request", "libmodbus baseline", "µs/request",
                              Stat.of(samples["gatewayd MBAP master, asyncio"]), note=f"skipped: {skipped}"))
    return figures


def main(argv: list[str] | None = None) -> int:
    """A client or the fallback server (children of the benchmark), or the benchmark alone."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.modbus_request", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--client", choices=("ours", "pymodbus", "protocol"))
    parser.add_argument("--loop", choices=("asyncio", "uvloop"), default="asyncio")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--serve", action="store_true")
    args = parser.parse_args(argv)
    if args.serve:
        asyncio.run(_serve())
        return 0
    if args.client is None:
        from tools.bench.common import standalone

        return standalone(run, ["--quick"] if args.quick else [])
    coro = _client(args.client, args.host, args.port, args.n, args.warmup)
    # The loop gatewayd itself runs under this name (uvloop's with time.monotonic() as its clock).
    from gatewayd.runtime.daemon import loop_factory

    with asyncio.Runner(loop_factory=loop_factory(args.loop)) as runner:
        result = runner.run(coro)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
