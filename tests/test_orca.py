"""ORCA baseline: the linear programs, the half-plane geometry, and closed-loop roll-outs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.generators import circle_swap, pair_swap
from commgen_swarm.policies.base import Policy
from commgen_swarm.policies.noncooperative import NonCooperativePolicy
from commgen_swarm.policies.orca import (
    ORCAPolicy,
    orca_half_planes,
    orca_velocity,
    solve_lp2,
    speed_on_heading,
)
from commgen_swarm.simulator import ARRIVED, Cases, SimConfig, Simulator


def rollout(cases: Cases, policy=None, config: SimConfig | None = None, controlled=None,
            others=None) -> Simulator:
    sim = Simulator(cases, config)
    controlled = np.ones(sim.state.status.shape, bool) if controlled is None else controlled
    policy = policy or ORCAPolicy()
    policy.reset(sim.state, controlled, sim.config)
    for _ in range(sim.max_steps()):
        if sim.done:
            break
        actions = policy.act(sim.state, controlled)
        if others is not None:
            actions = np.where(controlled[..., None], actions, others.act(sim.state, ~controlled))
        sim.step(actions)
    return sim


def violation(lines, v) -> float:
    return max((px - v[0]) * nx + (py - v[1]) * ny for px, py, nx, ny in lines)


def random_lines(rng, count, inside):
    """Half-planes that all contain the point ``inside``."""
    lines = []
    for _ in range(count):
        angle = rng.uniform(-math.pi, math.pi)
        nx, ny = math.cos(angle), math.sin(angle)
        slack = rng.uniform(0.0, 0.5)
        lines.append((inside[0] - slack * nx, inside[1] - slack * ny, nx, ny))
    return lines


def test_implements_policy_protocol():
    policy = ORCAPolicy()
    assert isinstance(policy, Policy)
    assert policy.name == "orca" and policy.privileged


@pytest.mark.parametrize("kwargs", [{"time_horizon": 0.0}, {"safety_margin": -0.1},
                                    {"sidestep_angle": 4.0}, {"reciprocal_agents": "some"}])
def test_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        ORCAPolicy(**kwargs)


def test_lp2_feasible_solution_satisfies_every_half_plane_and_is_optimal():
    rng = np.random.default_rng(0)
    axis = np.linspace(-1, 1, 161)
    grid = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    grid = grid[np.linalg.norm(grid, axis=1) <= 1.0]
    for _ in range(200):
        inside = rng.uniform(-0.6, 0.6, 2)
        lines = random_lines(rng, int(rng.integers(1, 9)), inside)
        target = tuple(rng.uniform(-1.5, 1.5, 2))
        fail, v = solve_lp2(lines, 1.0, target)
        assert fail == len(lines)
        assert violation(lines, v) <= 1e-9 and math.hypot(*v) <= 1.0 + 1e-9
        pts, nrm = np.array([l[:2] for l in lines]), np.array([l[2:] for l in lines])
        feasible = grid[np.all(((grid[:, None] - pts) * nrm).sum(-1) >= 0, axis=1)]
        best = np.linalg.norm(feasible - target, axis=1).min()
        assert np.linalg.norm(np.subtract(v, target)) <= best + 1e-9


def test_lp3_minimises_the_largest_violation_when_infeasible():
    # v_x >= 0.5 and v_x <= -0.5 cannot both hold: the fallback splits the violation (0.5 each)
    lines = [(0.5, 0.0, 1.0, 0.0), (-0.5, 0.0, -1.0, 0.0), (0.0, -2.0, 0.0, 1.0)]
    assert solve_lp2(lines, 1.0, (1.0, 0.3))[0] < len(lines)
    v = orca_velocity(lines, 1.0, (1.0, 0.3))
    assert v[0] == pytest.approx(0.0, abs=1e-9)
    assert violation(lines, v) == pytest.approx(0.5, abs=1e-9)
    assert math.hypot(*v) <= 1.0 + 1e-9


def test_reciprocal_half_planes_prevent_collision_within_the_horizon():
    """Both agents pick velocities in their half-planes: no contact during [0, tau]."""
    rng = np.random.default_rng(1)
    tau = 2.5
    for _ in range(300):
        radius = rng.uniform(0.2, 0.8, 2)
        position = np.stack([np.zeros(2), rng.uniform(-4, 4, 2)])
        if np.linalg.norm(position[1]) <= radius.sum() + 0.05:
            continue
        velocity = rng.uniform(-1.5, 1.5, (2, 2))
        point, normal = orca_half_planes(position, velocity, radius, np.full((2, 2), 0.5), tau, 0.1)
        chosen = []
        for i, j in ((0, 1), (1, 0)):
            line = (*point[i, j], *normal[i, j])
            chosen.append(orca_velocity([line], 3.0, tuple(rng.uniform(-1.5, 1.5, 2))))
        rel_p, rel_v = position[1] - position[0], np.subtract(chosen[1], chosen[0])
        t = np.clip(-(rel_p @ rel_v) / max(rel_v @ rel_v, 1e-12), 0.0, tau)
        assert np.linalg.norm(rel_p + t * rel_v) >= radius.sum() - 1e-6


def test_speed_on_heading_stays_inside_the_half_planes():
    lines = [(0.0, 0.5, 0.0, -1.0)]  # v_y <= 0.5
    assert speed_on_heading(lines, (0.0, 1.0), 2.0, 1.0) == pytest.approx(0.5)
    assert speed_on_heading(lines, (1.0, 0.0), 0.7, 1.0) == pytest.approx(0.7)
    # v_y >= 0.5 is out of reach heading along -y: the least violation is to stop
    assert speed_on_heading([(0.0, 0.5, 0.0, 1.0)], (0.0, -1.0), 0.7, 1.0) == pytest.approx(0.0)


def test_head_on_pair_swaps_without_collision_passing_on_the_right():
    sim = Simulator(pair_swap(distance=6.0))  # agent 0 drives +x, agent 1 drives -x
    controlled = np.ones((1, 2), bool)
    policy = ORCAPolicy()
    policy.reset(sim.state, controlled, sim.config)
    lateral = []
    while not sim.done and sim.state.step < sim.max_steps():
        sim.step(policy.act(sim.state, controlled))
        lateral.append(sim.state.position[0, :, 1].copy())
    lateral = np.array(lateral)
    assert lateral[:, 0].min() < -0.3 and lateral[:, 1].max() > 0.3  # each swerves to its right
    assert np.all(sim.state.status == ARRIVED)
    assert np.all(sim.agent_metrics()["min_separation"] > 0.0)
    # straight-line time is 5.8 s; the detour costs little
    assert np.nanmax(sim.time_to_goal) < 7.0


def test_eight_agent_circle_swap_completes_without_collision():
    sim = rollout(circle_swap(8))
    metrics = sim.agent_metrics()
    assert np.all(metrics["success"]), sim.state.status
    assert np.all(metrics["min_separation"] > 0.0)


def test_done_agent_in_the_way_is_avoided():
    # agent 0 starts on its goal (arrived at t=0, a static obstacle) on agent 1's straight path
    cases = Cases(
        start=[[0.0, 0.0], [-4.0, 0.0]], goal=[[0.0, 0.0], [4.0, 0.0]],
        radius=[0.5, 0.5], pref_speed=[1.0, 1.0],
    )
    sim = rollout(cases)
    assert np.all(sim.state.status == ARRIVED)
    assert sim.agent_metrics()["min_separation"][0, 1] > 0.0
    assert sim.path_length[0, 0] == 0.0


def test_non_reciprocating_agent_is_avoided_alone():
    # agent 1 drives straight at agent 0 and ignores it: ORCA takes all of the avoidance
    controlled = np.array([[True, False]])
    policy = ORCAPolicy(reciprocal_agents="controlled")
    sim = rollout(pair_swap(distance=6.0), policy, controlled=controlled,
                  others=NonCooperativePolicy())
    assert np.all(sim.state.status == ARRIVED)
    assert np.all(sim.agent_metrics()["min_separation"] > 0.0)


def test_turn_limit_is_honoured_and_the_swap_still_succeeds():
    limit = math.pi / 6
    config = SimConfig(limits=AgentLimits(max_heading_change=limit))
    policy = ORCAPolicy()
    sim = Simulator(circle_swap(4), config)
    controlled = np.ones((1, 4), bool)
    policy.reset(sim.state, controlled, sim.config)
    while not sim.done and sim.state.step < sim.max_steps():
        actions = policy.act(sim.state, controlled)
        assert np.all(np.abs(actions[..., 1]) <= limit + 1e-12)
        assert np.all(actions[..., 0] >= 0.0)
        sim.step(actions)
    assert np.all(sim.state.status == ARRIVED)


def test_batched_episodes_match_single_ones_and_uncontrolled_rows_are_zero():
    cases = Cases.concatenate([pair_swap(), circle_swap(2, circle_radius=3.0)])
    batch = Simulator(cases)
    controlled = np.ones((2, 2), bool)
    policy = ORCAPolicy()
    policy.reset(batch.state, controlled, batch.config)
    for _ in range(30):
        batch.step(policy.act(batch.state, controlled))
    single = Simulator(cases.select(slice(1, 2)))
    for _ in range(30):
        single.step(policy.act(single.state, controlled[1:]))
    np.testing.assert_allclose(batch.state.position[1], single.state.position[0])
    partial = np.array([[True, False], [False, False]])
    actions = policy.act(batch.state, partial)
    assert np.all(actions[~partial] == 0.0)


def test_one_call_per_agent_matches_one_call_for_all():
    """The runtime's agent processes each drive only their own agent: same commands."""
    sim = Simulator(circle_swap(4))
    policy = ORCAPolicy()
    everyone = np.ones((1, 4), bool)
    policy.reset(sim.state, everyone, sim.config)
    for _ in range(40):
        together = policy.act(sim.state, everyone)
        for i in range(4):
            alone = np.zeros((1, 4), bool)
            alone[0, i] = True
            np.testing.assert_array_equal(policy.act(sim.state, alone)[0, i], together[0, i])
        sim.step(together)
