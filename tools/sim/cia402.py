"""CiA 402 velocity drives simulated on canopen's LocalNode with the same EDS gatewayd loads.

    python -m tools.sim.cia402 --slcan LINK --nodes 2,3 [--eds FILE]

hosts one drive per node id on a python-can virtual bus, behind one slcan pty pair whose slave end is the
symlink LINK (gatewayd's `interface: slcan, channel: LINK`). It prints `cia402 LINK`, then `ready`, and runs
until SIGTERM. SIGUSR1 injects a following-error fault (EMCY 0x8611) into the first node; SIGUSR2 reboots the
last node (boot-up message, configuration lost).

Each drive: canopen's SDO server over its object dictionary (the state machine's objects are read from and
written to the model), NMT (reset communication / reset node send a boot-up and fall back to
pre-operational), canopen's heartbeat producer (0x1017), a heartbeat consumer (0x1016: losing the master's
heartbeat is a fault, EMCY 0x8130), RPDOs and TPDOs as configured in its object dictionary (event timer,
inhibit time, every n-th SYNC), EMCY on injected faults. In tests (`SimDrives` on a virtual channel), the
drives share the test's event loop.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import struct
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError

from gatewayd.codecs import cia402 as sw
from tools.sim.cia402_model import DriveModel

EDS = Path(__file__).resolve().parents[2] / "gatewayd" / "data" / "drives" / "servo.eds"
TICK = 0.005
EMCY_HEARTBEAT = 0x8130
EMCY_PDO_LENGTH = 0x8210
EMCY_FOLLOWING = 0x8611
_FMT = {8: "<b", 16: "<h", 32: "<i"}


class SimDrive:
    """One drive: a LocalNode whose CiA 402 objects are a DriveModel, plus its PDO, heartbeat and EMCY engine.

    The network's receive thread calls in (SDO, RPDO, NMT, SYNC, heartbeats) while `tick` runs on the loop:
    one lock guards the model and the PDO state.
    """

    def __init__(self, network: canopen.Network, node_id: int, eds: Path = EDS) -> None:
        self.id = node_id
        self.model = DriveModel()
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(eds), node_id))
        self.lock = threading.RLock()
        self.sdo_mute = False
        self.overrides: dict[tuple[int, int], int] = {}  # objects that read back this, whatever was written
        self.silent = False  # a vanished drive: no heartbeat, no PDOs, no SDO answers
        self.rpdo_errors = 0
        self.syncs = 0
        self._last_sent: dict[int, tuple[float, bytes]] = {}
        self._sync_count: dict[int, int] = {}
        self._master_seen: float | None = None
        self._heartbeat_fault = False
        self.node.add_read_callback(self._read)
        self.node.add_write_callback(self._written)
        network.add_node(self.node)
        network.subscribe(0, self._nmt)
        network.subscribe(0x80, self._sync)
        for n in range(4):
            network.subscribe(0x200 + 0x100 * n + node_id, self._rpdo)

    # -- object dictionary <-> model ------------------------------------------------------------------------

    def _read(self, index: int, subindex: int, od: Any) -> int | None:
        if (index, subindex) in self.overrides:
            return self.overrides[(index, subindex)]
        m = self.model
        with self.lock:
            values = {
                sw.STATUSWORD: m.statusword,
                sw.VELOCITY_ACTUAL: m.velocity_actual,
                sw.POSITION_ACTUAL: m.position_actual,
                sw.MODE_DISPLAY: m.mode,
                sw.ERROR_CODE: m.error_code,
                sw.CONTROLWORD: m.controlword,
                sw.TARGET_VELOCITY: m.target,
                sw.MODE: m.mode,
            }
        return values.get(index)

    def _written(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        with self.lock:
            if index == sw.CONTROLWORD:
                self.model.command(int(value))
            elif index == sw.TARGET_VELOCITY:
                self.model.target = int(value)
            elif index == sw.MODE:
                self.model.mode = int(value)
            elif index == 0x1016:
                self._master_seen = None  # a new consumer time: armed by the next heartbeat

    def raw(self, index: int, subindex: int) -> int:
        """An object's value as the drive holds it (configured PDO parameters, heartbeat times)."""
        obj = self.node.object_dictionary[index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
        try:
            return int(var.decode_raw(self.node.get_data(index, subindex)))
        except SdoAbortedError:
            return 0

    # -- NMT, SYNC, heartbeats ------------------------------------------------------------------------------

    def _nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.id) or self.silent:
            return
        if data[0] == 129:
            self.reboot()
        elif data[0] == 130:
            with self.lock:
                for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
                    del self.node.data_store[index]
                self._last_sent.clear()
                self._master_seen = None
            self._boot_up()

    def _boot_up(self) -> None:
        self.node.nmt.send_command(129)  # state 0: sends the boot-up message
        self.node.nmt.send_command(128)  # pre-operational: canopen starts the 0x1017 heartbeat, if set

    def reboot(self) -> None:
        """Power-cycle the drive: the model and every object back to defaults, then boot-up."""
        with self.lock:
            self.node.nmt.stop_heartbeat()
            self.model.reset()
            self.node.data_store.clear()
            self._last_sent.clear()
            self._master_seen = None
            self._heartbeat_fault = False
        self._boot_up()

    def vanish(self) -> None:
        """Stop answering anything: no heartbeat, PDOs or SDO (a cut cable, a drive without power)."""
        self.silent = True
        self.node.nmt.stop_heartbeat()
        self.node.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)

    def mute_sdo(self) -> None:
        """Keep heartbeats and PDOs but never answer SDO requests."""
        self.sdo_mute = True
        self.node.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)

    def _sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            self.syncs += 1
            for n in range(4):
                ttype = self._tpdo_type(n)
                if ttype is not None and 1 <= ttype <= 240:
                    count = self._sync_count.get(n, 0) + 1
                    self._sync_count[n] = count
                    if count % ttype == 0:
                        self._send_tpdo(n, time.monotonic())

    def master_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        """A heartbeat of the node our 0x1016 watches (subscribed by SimDrives for every producer id)."""
        with self.lock:
            producer, _ = self._consumer()
            if producer == can_id - 0x700:
                self._master_seen = time.monotonic()

    @property
    def watching(self) -> bool:
        """The heartbeat consumer is armed: configured and a first heartbeat of its producer seen (CiA 301)."""
        return self._master_seen is not None and self._consumer()[1] > 0

    def _consumer(self) -> tuple[int, float]:
        entry = self.raw(0x1016, 1)
        return (entry >> 16) & 0x7F, (entry & 0xFFFF) / 1000.0

    def fault(self, code: int = EMCY_FOLLOWING) -> None:
        """Inject a fault: FAULT state and an EMCY with the code and error register bit 0 (generic)."""
        with self.lock:
            self.model.fault(code)
        self.node.emcy.send(code, 0x01, b"sim\x00\x00")

    # -- PDOs -----------------------------------------------------------------------------------------------

    def _tpdo_type(self, n: int) -> int | None:
        if 0x1800 + n not in self.node.object_dictionary:
            return None
        if self.raw(0x1800 + n, 1) & 0x80000000:
            return None
        return self.raw(0x1800 + n, 2)

    def _payload(self, mapping: int) -> bytes:
        out = b""
        for sub in range(1, self.raw(mapping, 0) + 1):
            word = self.raw(mapping, sub)
            index, subindex, bits = word >> 16, (word >> 8) & 0xFF, word & 0xFF
            value = self._read(index, subindex, None)
            if value is None:
                value = self.raw(index, subindex)
            fmt = _FMT[bits]
            if fmt[1].islower() and value >= 1 << (bits - 1):
                value -= 1 << bits
            out += struct.pack(fmt, value) if value < 0 else struct.pack(fmt.upper(), value)
        return out

    def _send_tpdo(self, n: int, now: float) -> None:
        data = self._payload(0x1A00 + n)
        cob = self.raw(0x1800 + n, 1) & 0x7FF
        self._last_sent[n] = (now, data)
        self.node.network.send_message(cob, data)

    def _rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            for n in range(4):
                if 0x1400 + n not in self.node.object_dictionary:
                    continue
                cob = self.raw(0x1400 + n, 1)
                if cob & 0x80000000 or cob & 0x7FF != can_id:
                    continue
                self._apply_rpdo(0x1600 + n, bytes(data))

    def _apply_rpdo(self, mapping: int, data: bytes) -> None:
        words = [self.raw(mapping, s) for s in range(1, self.raw(mapping, 0) + 1)]
        if sum(w & 0xFF for w in words) // 8 != len(data):
            self.rpdo_errors += 1
            self.node.emcy.send(EMCY_PDO_LENGTH, 0x10, b"")
            return
        offset = 0
        for word in words:
            size = (word & 0xFF) // 8
            self.node.set_data(word >> 16, (word >> 8) & 0xFF, data[offset : offset + size])
            offset += size

    def tick(self, now: float, dt: float) -> None:
        """Advance the model by dt and send what is due: event-timer or change-driven TPDOs, faults."""
        if self.silent:
            return
        with self.lock:
            self.model.step(dt)
            self._watch_master(now)
            if self.node.nmt.state != "OPERATIONAL":
                return
            for n in range(4):
                if self._tpdo_type(n) in (254, 255):
                    self._maybe_event_tpdo(n, now)

    def _maybe_event_tpdo(self, n: int, now: float) -> None:
        timer = self.raw(0x1800 + n, 5) / 1000.0
        inhibit = self.raw(0x1800 + n, 3) / 10_000.0
        last = self._last_sent.get(n)
        if last is not None and now - last[0] < inhibit:
            return
        data = self._payload(0x1A00 + n)
        due = last is None or (timer > 0 and now - last[0] >= timer) or data != last[1]
        if due:
            self._send_tpdo(n, now)

    def _watch_master(self, now: float) -> None:
        _, timeout = self._consumer()
        seen = self._master_seen
        if timeout <= 0 or seen is None or self._heartbeat_fault:
            return
        if now - seen > timeout:
            self._heartbeat_fault = True
            self.model.fault(EMCY_HEARTBEAT)
            self.node.emcy.send(EMCY_HEARTBEAT, 0x11, b"")


class SimDrives:
    """The drives of one bus on a python-can virtual channel, ticked on the running event loop."""

    def __init__(self, channel: str, nodes: Sequence[int], eds: Path = EDS) -> None:
        self.channel = channel
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05  # a prompt stop: the receive thread wakes this often
        self.network.connect(interface="virtual", channel=channel, receive_own_messages=False)
        self.drives = {node: SimDrive(self.network, node, eds) for node in nodes}
        for producer in range(1, 128):
            self.network.subscribe(0x700 + producer, self._heartbeat)
        self._task: asyncio.Task[None] | None = None

    def _heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        for drive in self.drives.values():
            if can_id - 0x700 != drive.id:
                drive.master_heartbeat(can_id, data, timestamp)

    def __getitem__(self, node: int) -> SimDrive:
        return self.drives[node]

    def start(self) -> None:
        """Power on every drive (boot-up messages) and start ticking."""
        for drive in self.drives.values():
            drive.reboot()
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        last = time.monotonic()
        while True:
            await asyncio.sleep(TICK)
            now = time.monotonic()
            for drive in self.drives.values():
                drive.tick(now, now - last)
            last = now

    async def stop(self) -> None:
        """Stop ticking, stop heartbeats and leave the bus."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for drive in self.drives.values():
            drive.node.nmt.stop_heartbeat()
        self.network.disconnect()


async def _serve(link: Path, nodes: Sequence[int], eds: Path) -> None:
    from tools.sim.slcan import SlcanBridge

    channel = f"cia402-sim-{id(link)}"
    drives = SimDrives(channel, nodes, eds)
    bridge = SlcanBridge(link, can.Bus(interface="virtual", channel=channel, receive_own_messages=False))
    bridge.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    loop.add_signal_handler(signal.SIGUSR1, lambda: drives[nodes[0]].fault())
    loop.add_signal_handler(signal.SIGUSR2, lambda: drives[nodes[-1]].reboot())
    drives.start()
    print(f"cia402 {link}", flush=True)
    print("ready", flush=True)
    await stop.wait()
    bridge.stop()
    await drives.stop()
    bridge.bus.shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the drives behind an slcan pty until SIGTERM."""
    parser = argparse.ArgumentParser(prog="python -m tools.sim.cia402", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--slcan", type=Path, required=True, metavar="LINK", help="symlink to create for the pty")
    parser.add_argument("--nodes", default="2,3", help="node ids, comma-separated (default 2,3)")
    parser.add_argument("--eds", type=Path, default=EDS, help="object dictionary of every drive")
    args = parser.parse_args(argv)
    nodes = [int(n) for n in args.nodes.split(",") if n]
    asyncio.run(_serve(args.slcan, nodes, args.eds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
