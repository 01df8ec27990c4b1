"""A `kind: canopen` bus: canopen's Network on the shared CAN edge, with gatewayd as NMT master and producer.

gatewayd on the bus (CiA 301):

    heartbeat   0x700 + bus.node_id, [0x05] (operational) every bus.heartbeat seconds; each drive's heartbeat
                consumer (0x1016) watches it, so a drive stops by itself when gatewayd dies or hangs
    SYNC        0x080, no data, every bus.sync seconds (optional); drivers hear of each one (`on_sync`)
    NMT         0x000 [command, node]: start, reset communication, ... of one node at a time

Both producers are loop timers, not python-can's periodic senders: if the event loop stalls, the heartbeat
stops with it, which is what the drives' consumers should see. Frames reach canopen (SDO replies, NMT,
heartbeats and EMCY) on the loop through canopen's own `notify`; SDO transfers block, so drivers run them in
`asyncio.to_thread` and the reply reaches the waiting worker through canopen's queue.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

import can
import canopen
import structlog

from gatewayd.drivers.canio import CanLink
from gatewayd.errors import TransportError
from gatewayd.model import CanopenBus, Device
from gatewayd.types import SampleDriver

log = structlog.get_logger()

NMT_START = 0x01
NMT_RESET_COMMUNICATION = 0x82
HEARTBEAT_OPERATIONAL = 0x05


class _Network(canopen.Network):
    """canopen's Network sending through the CanLink (one lock, one set of counters for every frame)."""

    def __init__(self, link: CanLink) -> None:
        super().__init__(None)  # no python-can bus of its own: every frame goes through the link
        self._link = link

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Called by canopen (SDO workers, NMT): the link raises TransportError when the bus is gone."""
        self._link.send(can_id, bytes(data), remote)

    def feed(self, msg: can.Message) -> None:
        """One received frame into canopen (on the loop)."""
        if not msg.is_remote_frame:
            self.notify(msg.arbitration_id, msg.data, msg.timestamp)


class _Periodic:
    """A frame sent every `period` seconds from the loop, on a drift-free schedule; `hook` runs after each."""

    def __init__(self, send: Callable[[], None], period: float, hook: Callable[[], None] | None = None) -> None:
        self._send = send
        self._period = period
        self._hook = hook
        self._handle: asyncio.TimerHandle | None = None
        self._next = 0.0

    def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._next = loop.time()
        self._fire(loop)

    def _fire(self, loop: asyncio.AbstractEventLoop) -> None:
        try:
            self._send()
        except TransportError:
            return  # the link reports its own loss; the bus owner stops and restarts us
        if self._hook is not None:
            self._hook()
        self._next += self._period
        now = loop.time()
        if self._next < now:  # the loop stalled: skip the missed frames rather than burst them
            self._next = now + self._period
        self._handle = loop.call_at(self._next, self._fire, loop)

    def stop(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None


class CanopenNetwork:
    """The SampleBus of a canopen bus: opens the interface, runs heartbeat and SYNC, makes the drivers."""

    reconnects_in_place = False  # a device's driver is started again after the bus returns

    def __init__(self, bus: CanopenBus, make_driver: Callable[[Device, CanopenNetwork], SampleDriver]) -> None:
        self.config = bus
        self._make_driver = make_driver  # the CiA 402 driver (gatewayd.drivers.cia402.DriveGroup)
        self.link = CanLink.of(bus)
        self.network: canopen.Network | None = None
        self.syncs_sent = 0
        self._heartbeat: _Periodic | None = None
        self._sync: _Periodic | None = None
        self._sync_listeners: list[Callable[[], None]] = []
        self._lost_listeners: list[Callable[[TransportError], None]] = []
        self._opening: asyncio.Lock | None = None
        self._feed: Callable[[can.Message], None] | None = None
        self.link.on_lost(self._lost)

    @property
    def up(self) -> bool:
        """The interface is open and has not failed."""
        return self.network is not None and self.link.up

    async def open(self) -> None:
        """Open the interface (idempotent: drivers call it too, when they restart after a loss)."""
        if self._opening is None:
            self._opening = asyncio.Lock()
        async with self._opening:
            if self.up:
                return
            self._stop_producers()
            await self.link.open()
            self._detach_network()
            network = _Network(self.link)
            self._feed = network.feed
            self.link.subscribe(network.feed)
            self.network = network
            self._heartbeat = _Periodic(self._send_heartbeat, self.config.heartbeat)
            self._heartbeat.start()
            if self.config.sync is not None:
                self._sync = _Periodic(self._send_sync, self.config.sync, self._synced)
                self._sync.start()

    def _send_heartbeat(self) -> None:
        self.link.send(0x700 + self.config.node_id, bytes([HEARTBEAT_OPERATIONAL]))

    def _send_sync(self) -> None:
        self.link.send(0x080, b"")
        self.syncs_sent += 1

    def _synced(self) -> None:
        for listener in self._sync_listeners:
            listener()

    def on_sync(self, listener: Callable[[], None]) -> None:
        """Call `listener()` on the loop right after each SYNC is sent."""
        self._sync_listeners.append(listener)

    def on_lost(self, listener: Callable[[TransportError], None]) -> None:
        """Call `listener(error)` on the loop when the interface fails."""
        self._lost_listeners.append(listener)

    def forget(self, listener: Callable[..., None]) -> None:
        """Stop calling `listener` on SYNC or loss (a driver that closes)."""
        for listeners in (self._sync_listeners, self._lost_listeners):
            while listener in listeners:
                listeners.remove(listener)

    def _lost(self, error: TransportError) -> None:
        self._stop_producers()
        for listener in self._lost_listeners:
            listener(error)

    def _stop_producers(self) -> None:
        for producer in (self._heartbeat, self._sync):
            if producer is not None:
                producer.stop()
        self._heartbeat = self._sync = None

    def nmt(self, command: int, node_id: int) -> None:
        """Send one NMT command to one node (never to all: a reboot is handled node by node)."""
        self.link.send(0x000, bytes([command, node_id]))

    def node(self, node_id: int, od: canopen.ObjectDictionary) -> canopen.RemoteNode:
        """The RemoteNode for SDO transfers with `node_id` on the open network (replacing an older one)."""
        if self.network is None:
            raise TransportError(f"CANopen bus {self.config.name} is not open")
        if node_id in self.network:
            del self.network[node_id]
        remote = canopen.RemoteNode(node_id, od)
        remote.sdo.RESPONSE_TIMEOUT = self.config.timeout
        self.network.add_node(remote)
        return remote

    def subscribe(self, cob_id: int, callback: Callable[[int, bytearray, float], None]) -> None:
        """Call `callback(cob_id, data, timestamp)` on the loop for every frame with that id."""
        if self.network is None:
            raise TransportError(f"CANopen bus {self.config.name} is not open")
        self.network.subscribe(cob_id, callback)

    def unsubscribe(self, cob_id: int, callback: Callable[[int, bytearray, float], None]) -> None:
        """Undo `subscribe` (no error when the network is gone)."""
        if self.network is not None:
            with contextlib.suppress(KeyError, ValueError):
                self.network.unsubscribe(cob_id, callback)

    def attach(self, device: Device) -> SampleDriver:
        """The driver of a CiA 402 device (diff_drive or cia402_drive) on this bus; no IO yet."""
        return self._make_driver(device, self)

    def _detach_network(self) -> None:
        if self._feed is not None:
            self.link.unsubscribe(self._feed)
        self._feed = None
        self.network = None

    async def close(self) -> None:
        """Stop the producers and close the interface."""
        self._stop_producers()
        self._detach_network()
        await self.link.close()

    def status(self) -> dict[str, Any]:
        """Traffic counters of the interface plus SYNCs sent."""
        return {**self.link.status(), "syncs_sent": self.syncs_sent}
