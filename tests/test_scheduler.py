"""The Gateway's one timer: due instants served together, slack entries riding along, grids aligned."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

import pytest

from gatewayd.runtime.keeper import Grid
from gatewayd.runtime.scheduler import Scheduler
from gatewayd.runtime.slots import DeviceStats


@pytest.mark.timeout(10)
async def test_entries_due_together_take_one_wakeup_and_slack_rides_along() -> None:
    """Three entries at one instant and one whose slack reaches past it are served by a single timer fire;
    an entry alone is served at its deadline at the latest."""
    scheduler = Scheduler()
    served: list[str] = []
    done = asyncio.Event()
    t0 = scheduler.time()
    for name in ("a", "b", "c"):
        scheduler.at(t0 + 0.05, lambda name=name: served.append(name))
    scheduler.at(t0 + 0.04, lambda: served.append("slack"), slack=0.2)  # due earlier, may wait for the others
    scheduler.at(t0 + 0.10, lambda: (served.append("late"), done.set()), slack=0.05)
    await asyncio.wait_for(done.wait(), 5)
    assert sorted(served[:4]) == ["a", "b", "c", "slack"]
    assert served[-1] == "late"
    # One fire for the four, one for the last (a single one only if the loop woke 50 ms late for the first).
    assert 1 <= scheduler.wakeups <= 2
    assert scheduler.time() - t0 <= 0.15 + 0.5  # the last by its deadline (generous for a loaded machine)


@pytest.mark.timeout(10)
async def test_grids_of_one_period_share_their_wakeups() -> None:
    """Three devices polled at 20 ms on one scheduler wake the loop once per slot, not three times; none drifts."""
    scheduler = Scheduler()
    counts = [0, 0, 0]
    grids = [Grid(0.02, DeviceStats(), scheduler) for _ in counts]

    def cycle(i: int) -> Callable[[float], Awaitable[None]]:
        async def one(_due: float) -> None:
            counts[i] += 1
            if counts[i] >= 15:
                grids[i].request_stop()

        return one

    await asyncio.wait_for(asyncio.gather(*(g.run(cycle(i)) for i, g in enumerate(grids))), 5)
    assert counts == [15, 15, 15]
    # 14 sleeps each; shared slots: well under the 42 a timer per device would take (a loaded machine may split a few)
    assert scheduler.wakeups <= 14 + 6, scheduler.wakeups


@pytest.mark.timeout(10)
async def test_a_failing_callback_does_not_stop_the_timer() -> None:
    """A callback that raises is logged; the others of its wake-up and every later entry still run."""
    scheduler = Scheduler()
    served: list[str] = []
    done = asyncio.Event()
    t0 = scheduler.time()

    def bad() -> None:
        raise RuntimeError("a bug in one callback")

    scheduler.at(t0 + 0.01, bad)
    scheduler.at(t0 + 0.01, lambda: served.append("same wake-up"))
    scheduler.at(t0 + 0.05, lambda: (served.append("later"), done.set()))
    await asyncio.wait_for(done.wait(), 5)
    assert served == ["same wake-up", "later"]
