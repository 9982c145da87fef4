import math

import numpy as np
import pytest

from commgen_swarm.agent_model import wrap_angle
from commgen_swarm.evaluation import run_episodes
from commgen_swarm.executor import (
    ExecutedPolicy,
    ExecutorConfig,
    NoiseConfig,
    propagate_plan,
    track_waypoint,
)
from commgen_swarm.generators import diagonal_swap
from commgen_swarm.simulator import Cases


class StraightPlanner:
    """A plan-producing policy: turn towards the goal, then K-1 steps straight at v_pref (capped so
    the plan ends at the goal). Records how often it was asked."""

    name = "straight"
    privileged = False

    def __init__(self, horizon: int = 8, dt: float = 0.1) -> None:
        self.horizon, self.dt = horizon, dt
        self.plans = None

    def reset(self, state, controlled, config):
        self.dt = config.dt
        self.plans = np.zeros((state.batch_size, state.num_agents, self.horizon, 2))

    def act(self, state, controlled):
        to_goal = state.goal - state.position
        dist = np.linalg.norm(to_goal, axis=-1)
        turn = wrap_angle(np.arctan2(to_goal[..., 1], to_goal[..., 0]) - state.heading)
        plan = np.zeros_like(self.plans)
        remaining = dist.copy()
        for k in range(self.horizon):
            v = np.minimum(state.pref_speed, remaining / self.dt)
            plan[..., k, 0] = v
            remaining = np.maximum(remaining - v * self.dt, 0.0)
        plan[..., 0, 1] = turn
        self.plans = plan
        return plan[..., 0, :]

    def current_plans(self, pref_speed):
        return self.plans


def test_propagate_straight_plan():
    plan = np.tile([1.0, 0.0], (1, 8, 1))
    p, th = propagate_plan(np.zeros((1, 2)), np.zeros(1), plan, dt=0.1, steps=4)
    np.testing.assert_allclose(p, [[0.4, 0.0]], atol=1e-12)
    assert th[0] == 0.0


def test_controller_reproduces_plan_speed_on_a_straight_plan():
    cmd = track_waypoint(np.zeros(2), np.float64(0.0), np.array([0.4, 0.0]), np.float64(1.5), 0.4,
                         ExecutorConfig(), math.pi)
    np.testing.assert_allclose(cmd, [1.0, 0.0])
    # behind the robot: turn, do not drive away
    cmd = track_waypoint(np.zeros(2), np.float64(0.0), np.array([-0.4, 0.0]), np.float64(1.5), 0.4,
                         ExecutorConfig(), math.pi)
    assert cmd[0] == 0.0 and abs(cmd[1]) > 1.0


@pytest.mark.parametrize("heading", [0.0, 1.2])
def test_waypoint_executor_follows_a_straight_plan_to_the_goal(heading):
    cases = Cases(np.array([[0.0, 0.0]]), np.array([[5.0, 0.0]]), np.array([0.3]), np.array([1.0]),
                  heading=np.array([heading]))
    policy = ExecutedPolicy(StraightPlanner(), ExecutorConfig(mode="waypoint"))
    res = run_episodes(cases, {"p": policy}, "p")
    assert res.metrics["success"].all()
    # close to the straight-line time (5 m - 0.2 m tolerance at 1 m/s), a few steps to turn
    assert res.metrics["time_to_goal"][0, 0] < 4.8 + 0.6
    assert res.metrics["path_length"][0, 0] < 5.0 + 0.3


def test_noise_is_seeded_and_changes_the_outcome():
    cases = diagonal_swap()
    noise = NoiseConfig(position=0.05, heading=0.05, velocity=0.05, speed_noise=0.1, turn_noise=0.05)
    runs = []
    for seed in (0, 0, 1):
        pol = ExecutedPolicy(StraightPlanner(), ExecutorConfig(mode="waypoint", noise=noise, seed=seed))
        runs.append(run_episodes(cases, {"p": pol}, "p").metrics["path_length"])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_raw_mode_without_noise_is_the_wrapped_policy():
    cases = diagonal_swap()
    a = run_episodes(cases, {"p": StraightPlanner()}, "p").metrics
    b = run_episodes(cases, {"p": ExecutedPolicy(StraightPlanner(), ExecutorConfig(mode="raw"))}, "p").metrics
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_policy_without_plans_is_refused():
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy

    with pytest.raises(TypeError, match="current_plans"):
        run_episodes(diagonal_swap(), {"p": ExecutedPolicy(NonCooperativePolicy())}, "p")
