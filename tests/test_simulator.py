"""Dynamics and episode rules against hand-computed steps."""

import math

import numpy as np
import pytest

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.simulator import ACTIVE, ARRIVED, COLLIDED, TIMED_OUT, Cases, SimConfig, Simulator


def one_agent(start=(0.0, 0.0), goal=(10.0, 0.0), heading=0.0, radius=0.5, speed=1.0):
    return Cases(np.array([start]), np.array([goal]), np.array([radius]), np.array([speed]), np.array([heading]))


def test_turn_then_move_matches_hand_computation():
    sim = Simulator(one_agent(heading=0.0, speed=2.0))
    sim.step(np.array([[[1.0, math.pi / 2]]]))
    s = sim.state
    # heading first becomes pi/2, then the agent moves 1 m/s * 0.1 s along +y
    assert s.heading[0, 0] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(s.position[0, 0], [0.0, 0.1], atol=1e-12)
    np.testing.assert_allclose(s.velocity[0, 0], [0.0, 1.0], atol=1e-12)
    sim.step(np.array([[[2.0, -math.pi / 2]]]))
    np.testing.assert_allclose(s.position[0, 0], [0.2, 0.1], atol=1e-12)
    np.testing.assert_allclose(s.prev_velocity[0, 0], [0.0, 1.0], atol=1e-12)
    assert sim.path_length[0, 0] == pytest.approx(0.3)


def test_commands_are_clipped_to_the_agent_model():
    limits = AgentLimits(max_heading_change=math.pi / 6)
    sim = Simulator(one_agent(speed=1.0), SimConfig(limits=limits))
    sim.step(np.array([[[5.0, 2.0]]]))
    assert sim.state.last_action[0, 0, 0] == pytest.approx(1.0)  # speed <= v_pref
    assert sim.state.heading[0, 0] == pytest.approx(math.pi / 6)  # bounded turn
    sim.step(np.array([[[-1.0, np.nan]]]))
    np.testing.assert_allclose(sim.state.last_action[0, 0], [0.0, 0.0])  # no reversing, NaN -> 0


def test_clip_one_is_clip_for_one_command():
    limits = AgentLimits(max_heading_change=math.pi / 6, min_speed=0.05)
    rng = np.random.default_rng(0)
    commands = np.concatenate([rng.normal(0.0, 2.0, size=(200, 2)),
                               [[np.nan, 0.3], [0.5, np.inf], [-np.inf, -np.nan], [0.01, -4.0]]])
    prefs = np.concatenate([rng.uniform(0.0, 2.0, size=200), [1.0, 0.02, 1.5, 0.5]])
    want = limits.clip(commands, prefs)
    got = np.stack([limits.clip_one(a, b, v) for (a, b), v in zip(commands, prefs)])
    np.testing.assert_array_equal(got, want)


def test_heading_wraps():
    sim = Simulator(one_agent(heading=3.0))
    sim.step(np.array([[[0.0, 0.5]]]))
    assert -math.pi <= sim.state.heading[0, 0] < math.pi
    assert sim.state.heading[0, 0] == pytest.approx(3.5 - 2 * math.pi)


def test_arrival_within_tolerance_then_frozen():
    sim = Simulator(one_agent(goal=(0.35, 0.0), speed=1.0))
    sim.step(np.array([[[1.0, 0.0]]]))  # 0.1 -> 0.25 from goal: not yet
    assert sim.state.status[0, 0] == ACTIVE
    sim.step(np.array([[[1.0, 0.0]]]))  # 0.15 from goal <= 0.2
    assert sim.state.status[0, 0] == ARRIVED
    assert sim.time_to_goal[0, 0] == pytest.approx(0.2)
    pos = sim.state.position.copy()
    sim.step(np.array([[[1.0, 0.0]]]))
    np.testing.assert_array_equal(sim.state.position, pos)
    np.testing.assert_array_equal(sim.state.velocity, 0.0)
    assert sim.done


def test_collision_rule_and_arrived_agent_is_not_blamed():
    # agent 0 sits on its goal (arrived at t=0); agent 1 drives into it
    cases = Cases(
        np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([[0.0, 0.0], [-5.0, 0.0]]),
        np.array([0.5, 0.5]), np.array([1.0, 1.0]),
    )
    sim = Simulator(cases)
    assert sim.state.status[0, 0] == ARRIVED
    for _ in range(10):  # gap 1.0 m closes at 0.1 m per step; touching (<=) at step 10
        sim.step(np.array([[[0.0, 0.0], [1.0, 0.0]]]))
    assert sim.state.status[0, 1] == COLLIDED
    assert sim.state.status[0, 0] == ARRIVED
    assert sim.agent_metrics()["min_separation"][0, 1] == pytest.approx(0.0, abs=1e-9)


def test_head_on_collision_marks_both():
    cases = Cases(np.array([[-1.05, 0.0], [1.05, 0.0]]), np.array([[5.0, 0.0], [-5.0, 0.0]]),
                  np.array([0.4, 0.4]), np.array([1.0, 1.0]))
    sim = Simulator(cases)
    while not sim.done:
        sim.step(np.array([[[1.0, 0.0], [1.0, 0.0]]]))
    assert list(sim.state.status[0]) == [COLLIDED, COLLIDED]
    assert sim.state.step == 7  # gap 2.1 - 0.8 = 1.3 m closes at 0.2 m/step: overlap at step 7


def test_timeout_is_ratio_times_straight_line_time():
    cfg = SimConfig(dt=0.1, goal_tolerance=0.2, timeout_ratio=2.0)
    sim = Simulator(one_agent(goal=(1.2, 0.0), speed=1.0), cfg)
    assert sim.time_limit[0, 0] == pytest.approx(2.0)  # 2 x (1.2 - 0.2) / 1
    steps = 0
    while not sim.done:
        sim.step(np.zeros((1, 1, 2)))
        steps += 1
    assert steps == 20 and sim.state.status[0, 0] == TIMED_OUT


def test_batch_of_episodes_is_independent():
    a = one_agent(goal=(1.0, 0.0))
    b = one_agent(goal=(0.0, 3.0), heading=math.pi / 2)
    both = Simulator(Cases.concatenate([a, b]))
    single = Simulator(b)
    for _ in range(5):
        both.step(np.array([[[1.0, 0.1]], [[0.5, -0.2]]]))
        single.step(np.array([[[0.5, -0.2]]]))
    np.testing.assert_allclose(both.state.position[1], single.state.position[0])
