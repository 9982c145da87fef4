"""The realtime tick grid: deadlines at the end of each period, no drift, restart after a stall."""

import pytest

from commgen_swarm.world.world_process import GRID_SLACK, next_grid_start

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


class _FakeClock:
    """Monotonic time the fake condition advances: each wait sleeps its timeout, the first wait
    that starts after ``stall_at`` returns ``stall_s`` late (the host froze), and an action
    arrives at ``act_at``."""

    def __init__(self, world, stall_at: float, stall_s: float, act_at: float | None) -> None:
        self.now, self.world = 0.0, world
        self.stall_at, self.stall_s, self.act_at = stall_at, stall_s, act_at
        self.waits: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def wait(self, timeout: float) -> None:
        self.waits.append(timeout)
        end = self.now + timeout
        if self.stall_s and self.now >= self.stall_at:
            end += self.stall_s
            self.stall_s = 0.0
        if self.act_at is not None and self.now < self.act_at <= end:
            self.world.actions[0] = (1.0, 0.0)
            end = max(self.act_at, self.now)
        self.now = end


def _collect(monkeypatch, stall_at, stall_s, act_at, grace_cap=0.03, deadline=0.1):
    import threading

    import numpy as np

    import commgen_swarm.world.world_process as wp

    world = wp.WorldProcess.__new__(wp.WorldProcess)  # only what _collect reads
    world.actions, world.stop = {}, threading.Event()
    world.alive = np.ones(1, dtype=bool)  # the agent lives: waited for
    clock = _FakeClock(world, stall_at, stall_s, act_at)
    world.cond = clock
    monkeypatch.setattr(wp.time, "monotonic", clock.monotonic)
    grace = world._collect(np.array([0]), deadline, grace_cap)
    return grace, clock, world


def test_a_host_stall_while_collecting_moves_the_deadline(monkeypatch):
    from commgen_swarm.world.world_process import STALL_TOLERANCE_S

    # frozen 20 ms at 60 ms; the action comes at 110 ms, after the deadline but within the grace
    grace, clock, world = _collect(monkeypatch, stall_at=0.06, stall_s=0.02, act_at=0.11)
    assert grace == pytest.approx(0.02 - STALL_TOLERANCE_S)
    assert 0 in world.actions and clock.now == pytest.approx(0.11)
    assert max(clock.waits) <= 0.01 + 1e-12  # timed waits short enough to see a stall


def test_the_grace_is_capped_and_off_without_a_stall(monkeypatch):
    grace, clock, world = _collect(monkeypatch, stall_at=0.06, stall_s=0.2, act_at=None)
    assert grace == pytest.approx(0.03)  # the cap; the tick closes as soon as the world runs again
    assert clock.now == pytest.approx(0.27)
    grace, clock, world = _collect(monkeypatch, stall_at=1.0, stall_s=0.0, act_at=0.105)
    assert grace == 0.0 and world.actions == {} and clock.now == pytest.approx(0.1)  # late: not taken
    grace, clock, world = _collect(monkeypatch, stall_at=0.0, stall_s=0.05, act_at=None, grace_cap=0.0)
    assert grace == 0.0 and clock.waits == [0.1]  # stall_grace off: one wait until the deadline


def test_the_outcome_table_says_when_stalls_moved_deadlines():
    from commgen_swarm.world.launcher import format_outcome

    outcome = {"status": ["arrived"], "policies": ["echo"], "success": [True], "collision": [False],
               "steps": 50, "time": 5.0, "late_actions": 1, "actions_expected": 50,
               "delivered_fraction": 1.0, "reason": "done",
               "metrics": {"time_to_goal": [4.0], "path_length": [3.0], "min_separation": [1.0]}}
    quiet = format_outcome(outcome)
    assert "late actions 1/50 (2.00%)" in quiet and "host stalls" not in quiet
    stalled = format_outcome({**outcome, "stall_ticks": 2, "stall_grace_s": 0.012, "late_without_grace": 3})
    assert "host stalls moved 2 ticks' deadlines (12 ms in all)" in stalled and "3 more actions" in stalled
