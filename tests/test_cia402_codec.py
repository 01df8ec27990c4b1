"""CiA 402 statusword/controlword logic, unit conversions, kinematics, EMCY texts and precompiled PDO layouts."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gatewayd.codecs import cia402 as sw
from gatewayd.codecs.pdo import Layout, entry, unpack_word
from tools.sim.cia402_model import DriveModel


@pytest.mark.parametrize("state", list(sw.State))
def test_state_of_reads_back_every_state_with_extra_bits(state: sw.State) -> None:
    """The state bits of each state, plus voltage/warning/remote/target-reached bits, name that state."""
    for extra in (0, 0x0010, 0x0080, 0x0200, 0x0400, 0x0690):
        word = sw.STATUS_BITS[state] | extra
        if state in (sw.State.NOT_READY, sw.State.SWITCH_ON_DISABLED, sw.State.FAULT) and extra & 0x10:
            continue  # those states report voltage disabled
        assert sw.state_of(word) is state


def drive_to(model: DriveModel, goal: sw.Goal, steps: int = 8) -> list[int]:
    """Apply the controlwords gatewayd would send until nothing is left to send; the words sent."""
    sent = []
    for _ in range(steps):
        word = sw.next_controlword(model.state, goal)
        if word is None:
            break
        sent.append(word)
        model.command(word)
    return sent


def test_enable_sequence_is_shutdown_switch_on_enable() -> None:
    """From switch on disabled, enabling takes shutdown, switch on, enable operation, in that order."""
    model = DriveModel(mode=3)
    assert drive_to(model, sw.Goal.ENABLED) == [sw.CW_SHUTDOWN, sw.CW_SWITCH_ON, sw.CW_ENABLE_OPERATION]
    assert model.state is sw.State.ENABLED


@given(st.sampled_from(list(sw.State)), st.sampled_from(list(sw.Goal)))
def test_no_goal_ever_resets_a_fault(state: sw.State, goal: sw.Goal) -> None:
    """Whatever the goal, the controlwords gatewayd sends on its own never carry the fault reset bit."""
    word = sw.next_controlword(state, goal)
    assert word is None or not word & sw.CW_FAULT_RESET
    assert not sw.holding_controlword(state, goal) & sw.CW_FAULT_RESET
    if state in (sw.State.FAULT, sw.State.FAULT_REACTION):
        assert word is None


@given(st.sampled_from([s for s in sw.State if s not in (sw.State.FAULT, sw.State.FAULT_REACTION,
                                                         sw.State.NOT_READY, sw.State.QUICK_STOP)]),
       st.sampled_from([sw.Goal.OFF, sw.Goal.DISABLED, sw.Goal.ENABLED]))
def test_every_goal_is_reached_from_every_ordinary_state(start: sw.State, goal: sw.Goal) -> None:
    """The simulator's state machine, fed gatewayd's controlwords, reaches the goal's state."""
    model = DriveModel(mode=3, state=start)
    drive_to(model, goal)
    want = {sw.Goal.OFF: sw.State.SWITCH_ON_DISABLED, sw.Goal.DISABLED: sw.State.READY,
            sw.Goal.ENABLED: sw.State.ENABLED}[goal]
    assert model.state is want


def test_quick_stop_ramps_down_then_switches_off() -> None:
    """Quick stop from operation enabled: QUICK_STOP while decelerating, then switch on disabled at rest."""
    model = DriveModel(mode=3)
    drive_to(model, sw.Goal.ENABLED)
    model.target = 10_000
    for _ in range(100):
        model.step(0.01)
    model.command(sw.next_controlword(model.state, sw.Goal.QUICK_STOP) or 0)
    assert model.state is sw.State.QUICK_STOP
    model.command(sw.holding_controlword(model.state, sw.Goal.QUICK_STOP))  # repeated: still stopping
    assert model.state is sw.State.QUICK_STOP
    for _ in range(100):
        model.step(0.01)
    assert model.state is sw.State.SWITCH_ON_DISABLED and model.velocity == 0.0


def test_fault_reset_needs_a_rising_edge() -> None:
    """Bit 7 held high resets once; only a new edge resets again."""
    model = DriveModel()
    model.fault(0x8611)
    model.command(sw.CW_FAULT_RESET)
    assert model.state is sw.State.SWITCH_ON_DISABLED and model.error_code == 0
    model.fault(0x8611)
    model.command(sw.CW_FAULT_RESET)  # still high: no edge
    assert model.state is sw.State.FAULT
    model.command(0)
    model.command(sw.CW_FAULT_RESET)
    assert model.state is sw.State.SWITCH_ON_DISABLED


@given(st.floats(-200.0, 200.0), st.integers(1, 1 << 20), st.floats(0.01, 200.0), st.booleans())
def test_counts_round_trip_within_one_count(rad_s: float, cpr: int, gear: float, invert: bool) -> None:
    """rad/s → counts → rad/s is exact to one increment, and inversion flips the sign on the wire only."""
    counts = sw.to_counts(rad_s, cpr, gear, invert)
    back = sw.from_counts(counts, cpr, gear, invert)
    assert abs(back - rad_s) <= 1.0 / sw.counts_per_rad(cpr, gear) + 1e-9
    if invert and counts:
        assert math.copysign(1, counts) != math.copysign(1, rad_s) or rad_s == 0


def test_one_wheel_turn_is_cpr_times_gear_counts() -> None:
    """A wheel turning once a second is encoder_cpr * gear_ratio increments per second at the motor."""
    assert sw.to_counts(2 * math.pi, 4096, 20) == 4096 * 20
    assert sw.from_counts(4096 * 20, 4096, 20) == pytest.approx(2 * math.pi)


def test_diff_drive_kinematics() -> None:
    """Straight ahead both wheels turn alike; turning left the right wheel is faster; limits keep curvature."""
    assert sw.wheel_speeds(0.5, 0.0, 0.1, 0.5) == (5.0, 5.0)
    left, right = sw.wheel_speeds(0.0, 1.0, 0.1, 0.5)
    assert left == pytest.approx(-2.5) and right == pytest.approx(2.5)
    assert sw.limit_pair(10.0, 5.0, 4.0) == (4.0, 2.0)
    assert sw.limit_pair(1.0, -2.0, None) == (1.0, -2.0)


def test_emcy_texts_most_specific_first() -> None:
    """Exact codes have their own name, others their class, unknown ones their number."""
    assert sw.emcy_text(0x8611) == "following error (0x8611)"
    assert sw.emcy_text(0x3211) == "voltage (0x3211)"
    assert sw.emcy_text(0x8130).startswith("life guard or heartbeat error")
    assert "0x0123" in sw.emcy_text(0x0123)


def test_pdo_layout_words_and_payload() -> None:
    """The mapping words are 0xIIIISSLL and one struct call decodes the whole frame."""
    layout = Layout([entry(0x6041, 0, 0x06), entry(0x606C, 0, 0x04)])
    assert layout.words == (0x60410010, 0x606C0020)
    assert unpack_word(layout.words[1]) == (0x606C, 0, 32)
    data = struct.pack("<Hi", 0x0627, -123456)
    assert layout.decode(data) == (0x0627, -123456)
    assert layout.encode(0x0627, -123456) == data


@pytest.mark.parametrize("length", [0, 5, 7, 8])
def test_pdo_of_the_wrong_length_is_refused(length: int) -> None:
    """A frame shorter or longer than the mapping is a ValueError, never a partial decode."""
    layout = Layout([entry(0x6041, 0, 0x06), entry(0x606C, 0, 0x04)])
    with pytest.raises(ValueError):
        layout.decode(bytes(length))


def test_unmappable_types_and_oversized_pdos_are_refused() -> None:
    """VISIBLE_STRING cannot be mapped whole; more than 8 bytes do not fit a classic frame."""
    with pytest.raises(ValueError):
        entry(0x1008, 0, 0x09)
    with pytest.raises(ValueError):
        Layout([entry(0x6064, 0, 0x04)] * 3)
