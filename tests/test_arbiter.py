"""The serial-line arbiter: one holder at a time, earliest deadline first, robust to cancellation."""

from __future__ import annotations

import asyncio

from gatewayd.runtime.arbiter import Arbiter


async def test_waiters_are_served_earliest_deadline_first() -> None:
    """While the line is held, later requests with nearer deadlines overtake earlier ones with far deadlines."""
    arb = Arbiter()
    order: list[str] = []
    gate = asyncio.Event()

    async def holder() -> None:
        async with arb.turn(0.0):
            await gate.wait()

    async def device(name: str, deadline: float) -> None:
        async with arb.turn(deadline):
            order.append(name)

    first = asyncio.create_task(holder())
    await asyncio.sleep(0)
    tasks = [asyncio.create_task(device(n, d)) for n, d in (("meter_1s", 10.0), ("io_10ms", 0.5), ("zones", 2.0))]
    await asyncio.sleep(0)
    assert arb.queued == 3 and order == []
    gate.set()
    await asyncio.gather(first, *tasks)
    assert order == ["io_10ms", "zones", "meter_1s"]
    assert arb.grants == 4 and arb.queued == 0


async def test_cancelled_waiter_does_not_block_the_line() -> None:
    """A device stopped while waiting leaves; the next one still gets the line."""
    arb = Arbiter()
    gate = asyncio.Event()
    got: list[str] = []

    async def holder() -> None:
        async with arb.turn(0.0):
            await gate.wait()

    async def device(name: str, deadline: float) -> None:
        async with arb.turn(deadline):
            got.append(name)

    h = asyncio.create_task(holder())
    await asyncio.sleep(0)
    a = asyncio.create_task(device("a", 1.0))
    b = asyncio.create_task(device("b", 2.0))
    await asyncio.sleep(0)
    a.cancel()
    gate.set()
    await asyncio.gather(h, b)
    assert got == ["b"]
    async with asyncio.timeout(1):
        async with arb.turn(0.0):
            got.append("after")
    assert got == ["b", "after"]


async def test_mutual_exclusion_under_load() -> None:
    """Many devices cycling concurrently never overlap on the line."""
    arb = Arbiter()
    inside = 0
    peak = 0

    async def device(i: int) -> None:
        nonlocal inside, peak
        for k in range(20):
            async with arb.turn(float(k * 10 + i)):
                inside += 1
                peak = max(peak, inside)
                await asyncio.sleep(0)
                inside -= 1

    await asyncio.gather(*(device(i) for i in range(8)))
    assert peak == 1 and arb.grants == 160
