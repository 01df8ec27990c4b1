"""The slcan edge: python-can's slcan interface against the simulator's slcan adapter on a real pty, and the
CAN edge (CanLink) noticing the adapter vanish."""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator
from pathlib import Path

import can
import pytest

from gatewayd.drivers.canio import CanLink
from gatewayd.errors import TransportError
from tests.rig import until
from tools.sim.slcan import SlcanBridge, decode, encode


def test_slcan_lines_round_trip() -> None:
    """Standard, extended and remote frames survive encode → decode; commands are not frames."""
    for msg in (can.Message(arbitration_id=0x182, data=b"\x27\x06\x01\x02\x03\x04", is_extended_id=False),
                can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True),
                can.Message(arbitration_id=0x702, is_remote_frame=True, dlc=1, is_extended_id=False)):
        back = decode(encode(msg)[:-1])
        assert back is not None
        assert (back.arbitration_id, bytes(back.data), back.is_extended_id, back.is_remote_frame) == (
            msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame)
    assert decode(b"O") is None
    with pytest.raises(ValueError):
        decode(b"t18239")  # dlc 9
    with pytest.raises(ValueError):
        decode(b"t1823AB")  # data shorter than the dlc


@pytest.fixture
def channel(tmp_path: Path) -> str:
    return f"t_slcan_{os.getpid()}_{tmp_path.name}"


@pytest.fixture
async def bridge(tmp_path: Path, channel: str) -> AsyncIterator[SlcanBridge]:
    b = SlcanBridge(tmp_path / "slcan0", can.Bus(interface="virtual", channel=channel))
    b.start()
    yield b
    b.stop()
    b.bus.shutdown()


async def test_frames_cross_the_pty_both_ways(bridge: SlcanBridge, channel: str) -> None:
    """A frame gatewayd sends reaches the virtual bus; one on the virtual bus reaches gatewayd, as slcan text."""
    link = CanLink("slcan", str(bridge.link), 1_000_000)
    got: list[can.Message] = []
    link.subscribe(got.append)
    await link.open()
    try:
        with can.Bus(interface="virtual", channel=channel) as peer:
            link.send(0x601, bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0]))
            msg = await asyncio.to_thread(peer.recv, 2.0)
            assert msg is not None and msg.arbitration_id == 0x601 and msg.data[1] == 0x41
            peer.send(can.Message(arbitration_id=0x182, data=b"\x27\x06\x10\x00\x00\x00", is_extended_id=False))
            await until(lambda: got, 3, "the TPDO through the pty")
        assert got[0].arbitration_id == 0x182 and bytes(got[0].data) == b"\x27\x06\x10\x00\x00\x00"
        assert link.frames_in == 1 and link.frames_out == 1 and bridge.is_open
    finally:
        await link.close()


async def test_the_adapter_vanishing_fails_the_link(bridge: SlcanBridge) -> None:
    """The pty's other end closing is a TransportError for whoever watches the link, and sends fail too."""
    link = CanLink("slcan", str(bridge.link), 1_000_000)
    lost: list[TransportError] = []
    link.on_lost(lost.append)
    await link.open()
    try:
        bridge.stop()
        await until(lambda: lost, 3, "the loss")
        assert not link.up and "receiving failed" in str(lost[0])
        with pytest.raises(TransportError):
            link.send(0x000, b"\x01\x00")
    finally:
        await link.close()


async def test_opening_a_missing_adapter_is_a_transport_error(tmp_path: Path) -> None:
    """No such serial device: open raises TransportError naming interface and channel."""
    with pytest.raises(TransportError, match="slcan"):
        await CanLink("slcan", str(tmp_path / "nothing"), 500_000).open()
