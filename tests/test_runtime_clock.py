"""The realtime tick grid: deadlines at the end of each period, no drift, restart after a stall."""

import pytest

from world.world_process import GRID_SLACK, next_grid_start

PERIOD = 0.1


def test_stepping_after_the_deadline_keeps_the_grid_exact():
    """The world steps after each tick's deadline (the end of its period): the next tick starts
    a step's time late but on the same grid, so 10 Hz stays 10 Hz."""
    start = 5.0
    for k in range(1, 1001):
        deadline = start + PERIOD  # the tick's deadline: the end of its period
        stepped = deadline + 0.0025  # the world's step took 2.5 ms
        start = next_grid_start(start, stepped, PERIOD)
        assert start == pytest.approx(5.0 + k * PERIOD, abs=1e-9)
        assert stepped - start == pytest.approx(0.0025, abs=1e-9)  # the observations go out late by the step


def test_an_early_tick_waits_for_the_grid():
    """Every action was in after 30 ms: the next tick still starts on the grid."""
    assert next_grid_start(2.0, 2.03, PERIOD) == pytest.approx(2.1)


def test_a_stall_restarts_the_grid_from_now():
    """More than a tenth of a period behind: start now, do not rush later ticks to catch up."""
    late = 2.0 + PERIOD + (GRID_SLACK + 0.05) * PERIOD
    assert next_grid_start(2.0, late, PERIOD) == late
    just_in = 2.0 + PERIOD + (GRID_SLACK - 0.05) * PERIOD
    assert next_grid_start(2.0, just_in, PERIOD) == pytest.approx(2.0 + PERIOD)
