"""The command rules of a to_device segment: startup content, writer sequence, once fields, deadman."""

from __future__ import annotations

import os

import structlog

from gatewayd.model import (
    Device,
    Direction,
    Encoding,
    Field,
    Prim,
    Register,
    Result,
    Scalar,
    Segment,
    ShmSettings,
    Table,
)
from gatewayd.runtime.commands import CommandTracker, Deadman
from gatewayd.runtime.keeper import SegmentKeeper
from gatewayd.runtime.slots import Slot
from gatewayd.shm import client


def _segment(deadman: float | None = 0.5) -> Segment:
    pulse = Field("pulse", Scalar(Prim.BOOL), target=Register(Table.COIL, 5, Encoding.BIT), once=True, safe=False)
    speed = Field("speed", Scalar(Prim.REAL), target=Register(Table.HOLDING, 40, Encoding.FLOAT32), safe=0.0)
    note = Field("note", Scalar(Prim.UINT))  # no `to:`: never reaches a device
    return Segment("cmd", Direction.TO_DEVICE, (pulse, speed, note), deadman=deadman)


def test_startup_content_is_not_a_command() -> None:
    """Whatever the segment holds at startup is only a baseline."""
    t = CommandTracker(_segment())
    d = t.observe({"pulse": True, "speed": 1.5, "note": 7}, seq=4, now=0.0)
    assert d.writes == {}
    assert t.observe({"pulse": True, "speed": 1.5, "note": 7}, seq=4, now=0.1).writes == {}


def test_unadvancing_writer_commands_by_change_and_fields_without_to_never_go_out() -> None:
    """A ROBIN writer that never advances the sequence commands by changing content."""
    t = CommandTracker(_segment())
    t.observe({"pulse": False, "speed": 0.0, "note": 0}, seq=0, now=0.0)
    d = t.observe({"pulse": False, "speed": 2.0, "note": 9}, seq=0, now=1.0)
    assert d.writes == {"speed": 2.0}
    assert t.deadman is Deadman.UNARMED
    # Never advanced, so the deadman never fires however long it stays quiet.
    assert t.observe({"pulse": False, "speed": 2.0, "note": 9}, seq=0, now=100.0).writes == {}


def test_sequence_advance_commands_unchanged_level_value() -> None:
    """An advance of the writer sequence makes the held level value a command."""
    t = CommandTracker(_segment())
    t.observe({"pulse": False, "speed": 1.0}, seq=3, now=0.0)
    d = t.observe({"pulse": False, "speed": 1.0}, seq=4, now=0.1)
    assert d.writes == {"speed": 1.0} and d.seq == 4 and d.seq_advanced
    t.settle(d.writes, {"speed": Result.APPLIED})
    # Same value, sequence advancing again: the device acknowledged it, so it has it from us.
    assert t.observe({"pulse": False, "speed": 1.0}, seq=5, now=0.2).writes == {}


def test_once_field_written_only_on_change() -> None:
    """A pulse is written when its value changes, not on every sequence advance."""
    t = CommandTracker(_segment())
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    # The first advance also makes the held level value a command; the pulse goes out on its change.
    first = t.observe({"pulse": True, "speed": 0.0}, seq=1, now=0.1).writes
    assert first == {"pulse": True, "speed": 0.0}
    t.settle(first, {"pulse": Result.APPLIED, "speed": Result.APPLIED})
    assert t.observe({"pulse": True, "speed": 0.0}, seq=2, now=0.2).writes == {}
    assert t.observe({"pulse": False, "speed": 0.0}, seq=3, now=0.3).writes == {"pulse": False}
    assert "pulse" not in t.replay_values()


def test_replay_holds_level_values_only() -> None:
    """After a reconnect, level values of this run come back; pulses do not."""
    t = CommandTracker(_segment())
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    t.observe({"pulse": True, "speed": 2.0}, seq=1, now=0.1)
    assert t.replay_values() == {"speed": 2.0}
    assert t.safe_values() == {"pulse": False, "speed": 0.0}


def test_deadman_arms_fires_and_rearms() -> None:
    """Armed by the first advance, fired after `deadman` without one, released by the next advance."""
    t = CommandTracker(_segment(deadman=0.5))
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    assert t.deadman is Deadman.UNARMED
    t.observe({"pulse": False, "speed": 1.0}, seq=1, now=1.0)
    assert t.deadman is Deadman.ARMED
    assert t.observe({"pulse": False, "speed": 1.0}, seq=1, now=1.4).writes == {}
    fired = t.observe({"pulse": False, "speed": 1.0}, seq=1, now=1.6)
    assert fired.fired and fired.writes == {"pulse": False, "speed": 0.0}
    assert t.deadman is Deadman.FIRED and t.replay_values() == {}
    t.applied_safe(fired.writes)
    # Content changes without an advance do not pass while fired.
    assert t.observe({"pulse": False, "speed": 2.0}, seq=1, now=1.7).writes == {}
    back = t.observe({"pulse": False, "speed": 2.0}, seq=2, now=1.8)
    assert back.writes == {"speed": 2.0} and t.deadman is Deadman.ARMED


def test_no_deadman_configured() -> None:
    """Without `deadman`, an advancing writer going quiet changes nothing."""
    t = CommandTracker(_segment(deadman=None))
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    t.observe({"pulse": False, "speed": 1.0}, seq=1, now=0.1)
    assert t.deadman is Deadman.NONE
    assert t.observe({"pulse": False, "speed": 1.0}, seq=1, now=99.0).writes == {}


def test_deadman_keeps_time_while_offline_and_blocks_replay() -> None:
    """Looks taken while the device is unreachable fire the deadman; the old command is then never replayed."""
    t = CommandTracker(_segment(deadman=0.3))
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    t.observe({"pulse": False, "speed": 1.5}, seq=1, now=0.1)
    assert t.replay_values() == {"speed": 1.5}
    # Offline: the caller drops the writes, but the tracker keeps time.
    assert t.observe({"pulse": False, "speed": 1.5}, seq=1, now=0.2).writes == {}
    assert t.observe({"pulse": False, "speed": 1.5}, seq=1, now=0.5).fired
    assert t.replay_values() == {}
    # Even without a look during the outage, expire() at reconnect catches it.
    u = CommandTracker(_segment(deadman=0.3))
    u.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    u.observe({"pulse": False, "speed": 1.5}, seq=1, now=0.1)
    assert u.expire(5.0) and u.replay_values() == {}


def test_recreated_segment_zero_is_baseline_content_is_command() -> None:
    """After a peer re-creates the segment, zeros are a baseline; a restarted writer's latched message is a command."""
    t = CommandTracker(_segment(deadman=None))
    t.observe({"pulse": False, "speed": 1.0}, seq=0, now=0.0)
    t.rebaseline()
    assert t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.1).writes == {}
    t.rebaseline()
    assert t.observe({"pulse": False, "speed": 2.0}, seq=0, now=0.2).writes == {"speed": 2.0}


def test_constants_are_settings_not_commands() -> None:
    """A `value:` field is written on restore and never taken from what the writer puts in the segment."""
    watchdog = Field("watchdog_ms", Scalar(Prim.UINT), target=Register(Table.HOLDING, 16, Encoding.UINT16),
                     constant=500)
    seg = Segment("io", Direction.TO_DEVICE, (*_segment().fields, watchdog), deadman=None)
    t = CommandTracker(seg)
    assert t.constants() == {"watchdog_ms": 500}
    assert "watchdog_ms" not in t.safe_values()
    t.observe({"pulse": False, "speed": 0.0, "watchdog_ms": 0}, seq=0, now=0.0)
    d = t.observe({"pulse": False, "speed": 0.0, "watchdog_ms": 9999}, seq=1, now=0.1)
    assert "watchdog_ms" not in d.writes


def test_refused_or_failed_value_is_sent_again_at_the_next_advance() -> None:
    """A value is delivered only when the device acknowledged it: after REFUSED or DEVICE_ERROR the same value,
    re-sent with a new writer sequence, is written again (it used to be answered APPLIED without a write)."""
    for outcome in (Result.REFUSED, Result.DEVICE_ERROR):
        t = CommandTracker(_segment())
        t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
        first = t.observe({"pulse": False, "speed": 1.5}, seq=1, now=0.1)
        assert first.writes == {"speed": 1.5}
        t.settle(first.writes, {"speed": outcome})
        again = t.observe({"pulse": False, "speed": 1.5}, seq=2, now=0.2)
        assert again.writes == {"speed": 1.5}, outcome
        t.settle(again.writes, {"speed": Result.APPLIED})
        assert t.observe({"pulse": False, "speed": 1.5}, seq=3, now=0.3).writes == {}
        assert t.standing_result() is Result.APPLIED


def test_clamped_value_keeps_answering_clamped() -> None:
    """A clamped value re-sent unchanged is not written again, and every advance is still answered CLAMPED."""
    t = CommandTracker(_segment())
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    d = t.observe({"pulse": False, "speed": 3.0}, seq=1, now=0.1)
    t.settle(d.writes, {"speed": Result.CLAMPED})
    for seq in range(2, 5):
        assert t.observe({"pulse": False, "speed": 3.0}, seq=seq, now=0.1 * seq).writes == {}
        assert t.standing_result() is Result.CLAMPED


def test_invalidate_sends_level_values_again_but_never_replays_pulses() -> None:
    """After the device dropped its outputs (reconnect, drive re-enabled) the next advance re-sends the level
    value; a once field still needs an edge."""
    t = CommandTracker(_segment())
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    d = t.observe({"pulse": True, "speed": 2.0}, seq=1, now=0.1)
    t.settle(d.writes, {"pulse": Result.APPLIED, "speed": Result.APPLIED})
    assert t.observe({"pulse": True, "speed": 2.0}, seq=2, now=0.2).writes == {}
    t.invalidate()
    assert t.observe({"pulse": True, "speed": 2.0}, seq=3, now=0.3).writes == {"speed": 2.0}


def test_holding_safe_until_a_command_is_delivered() -> None:
    """Safe values written (deadman, startup) are what the device holds until a command is delivered."""
    t = CommandTracker(_segment(deadman=0.5))
    t.observe({"pulse": False, "speed": 0.0}, seq=0, now=0.0)
    d = t.observe({"pulse": False, "speed": 1.0}, seq=1, now=0.1)
    t.settle(d.writes, {"speed": Result.APPLIED})
    assert not t.holding_safe
    fired = t.observe({"pulse": False, "speed": 1.0}, seq=1, now=1.0)
    assert fired.fired
    t.applied_safe(fired.writes)
    assert t.holding_safe
    back = t.observe({"pulse": False, "speed": 1.0}, seq=2, now=1.1)
    assert back.writes == {"speed": 1.0}  # the device has 0.0 now: the same 1.0 is a new command
    t.settle(back.writes, {"speed": Result.REFUSED})
    assert t.holding_safe  # refused: the device still holds the safe value
    again = t.observe({"pulse": False, "speed": 1.0}, seq=3, now=1.2)
    t.settle(again.writes, {"speed": Result.APPLIED})
    assert not t.holding_safe


def test_a_writer_first_into_a_segment_this_process_created_is_commanding() -> None:
    """A fresh segment's baseline is its seed (the safe values at writer sequence 0), not what the first look
    finds: a ROS node already running when gatewayd starts may write before that look, and that is a command."""
    t = CommandTracker(_segment())
    t.fresh({"pulse": False, "speed": 0.0, "note": 0}, seq=0, now=0.0)
    d = t.observe({"pulse": False, "speed": 1.5, "note": 0}, seq=1, now=0.1)
    assert d.writes == {"speed": 1.5} and d.seq_advanced and d.seq == 1


async def test_the_seed_of_a_fresh_segment_leaves_a_writer_first_alone_and_its_command_goes_out() -> None:
    """Real shm objects: the keeper creates a command segment; a writer (gatewayctl write's client) writes and
    advances before the keeper seeds it: the seed does not overwrite the command, and the first look sends it.
    Without a writer first, the seed is written and the first look sends nothing."""
    for writer_first in (True, False):
        segment = Segment(f"cmd_fresh_{os.getpid()}_{int(writer_first)}", Direction.TO_DEVICE, _segment().fields)
        slot = Slot.of(segment)
        keeper = SegmentKeeper(Device("d", "b", 1, 0.1, (segment,)), [slot], ShmSettings(), None,
                               structlog.get_logger())
        try:
            keeper.open_all()
            assert slot.shm is not None and slot.shm.created and slot.tracker is not None
            if writer_first:
                assert client.write(segment.name, slot.layout, {"speed": 1.5}) == 1
            await keeper.maintain()  # seeds a fresh segment, unless a writer was first
            snap = await slot.shm.read()
            values = slot.layout.unpack(snap.data)
            assert values["speed"] == (1.5 if writer_first else 0.0)
            decision = slot.tracker.observe(values, snap.writer_seq, 0.1)
            assert decision.writes == ({"speed": 1.5} if writer_first else {})
        finally:
            if slot.shm is not None:
                slot.shm.close()
            client.unlink(segment.name)
