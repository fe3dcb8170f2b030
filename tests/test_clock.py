"""The shared real-time tick clock (execution.clock): schedule, sleep and overrun flag."""

import time

import pytest

from remac_ft.execution.clock import TickClock


def test_ticks_fall_on_schedule_and_late_ticks_are_overruns():
    clock = TickClock(0.01)
    with pytest.raises(RuntimeError, match="before start"):
        clock.wait(0)
    start = clock.start()
    due, late = clock.wait(3)
    assert due == pytest.approx(start + 0.03) and not late
    assert time.perf_counter() >= due            # it slept until the tick was due
    time.sleep(0.03)                             # now ~2 periods behind tick 4
    due, late = clock.wait(4)
    assert due == pytest.approx(start + 0.04) and late
    # less than one period late is on time (no sleep, no overrun)
    clock.start_s = time.perf_counter() - 0.005
    assert clock.wait(0)[1] is False
