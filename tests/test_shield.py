"""The local safety filter: it replaces only commands that run into the nearest neighbour."""

import math

import numpy as np
import pytest

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.observation import NO_NEIGHBOUR, local_observations
from commgen_swarm.shield import ShieldConfig, command_is_safe, shield_commands

LIMITS = AgentLimits()
CONFIG = ShieldConfig()


def obs_with_neighbour(p, v_rel, phi=0.0, d_goal=5.0, v_pref=1.0, radius=0.5):
    """One observation [8]: heading phi off the goal direction, neighbour at p with relative velocity v_rel."""
    return np.array([d_goal, phi, v_pref, radius, *p, *v_rel], dtype=np.float64)


def test_head_on_command_is_replaced_by_a_safe_one():
    # a motionless neighbour 1.5 m straight ahead (surface gap 0.5 m) and we drive at it at 1 m/s
    obs = obs_with_neighbour((1.5, 0.0), (-1.0, 0.0))  # relative velocity: v_j - v_i with v_i = (1, 0)
    command = np.array([[1.0, 0.0]])
    out, replaced = shield_commands(obs[None], command, np.array([1.0]), LIMITS, CONFIG)
    assert replaced.tolist() == [True]
    assert not command_is_safe(obs, 1.0, 0.0, 1.0, CONFIG)
    assert command_is_safe(obs, out[0, 0], out[0, 1], 1.0, CONFIG)
    assert 0.0 <= out[0, 0] <= 1.0 and abs(out[0, 1]) <= math.pi


@pytest.mark.parametrize("neighbour", [
    (*NO_NEIGHBOUR,),                        # nobody around
    (-1.5, 0.0, -1.0, 0.0),                  # behind us, falling back
    (0.0, 3.0, -1.0, 0.0),                   # abeam, 3 m away, standing still
])
def test_safe_commands_pass_unchanged(neighbour):
    obs = obs_with_neighbour(neighbour[:2], neighbour[2:])
    command = np.array([[1.0, 0.1]])
    out, replaced = shield_commands(obs[None], command, np.array([1.0]), LIMITS, CONFIG)
    assert replaced.tolist() == [False]
    np.testing.assert_array_equal(out, command)


def test_respects_the_turn_limit_and_picks_the_nearest_safe_velocity():
    from commgen_swarm.shield import candidate_commands, command_velocity

    limits = AgentLimits(max_heading_change=math.pi / 6)
    obs = obs_with_neighbour((1.5, 0.0), (-1.0, 0.0))
    command = np.array([[1.0, 0.0]])
    out, replaced = shield_commands(obs[None], command, np.array([1.0]), limits, CONFIG)
    assert replaced[0] and abs(out[0, 1]) <= math.pi / 6 + 1e-12
    # brute force over the same candidates: the chosen one is safe and its velocity is the nearest
    cand = candidate_commands(obs[None], command, limits, CONFIG)[0]
    safe = [c for c in cand if command_is_safe(obs, c[0], c[1], 1.0, CONFIG)]
    v = command_velocity(obs[None], np.array(safe)[None])[0]
    v_policy = command_velocity(obs[None], command[None])[0, 0]
    v_out = command_velocity(obs[None], out[None])[0, 0]
    assert command_is_safe(obs, out[0, 0], out[0, 1], 1.0, CONFIG)
    assert np.isclose(np.linalg.norm(v_out - v_policy), np.min(np.linalg.norm(v - v_policy, axis=1)))


def test_stopping_keeps_the_policys_heading_change_and_candidates_respect_the_limits():
    from commgen_swarm.shield import candidate_commands

    limits = AgentLimits(max_heading_change=math.pi / 6, min_speed=0.3)
    obs = obs_with_neighbour((1.5, 0.0), (-1.0, 0.0))
    cand = candidate_commands(obs[None], np.array([[0.8, 0.1]]), limits, CONFIG)[0]
    np.testing.assert_array_equal(cand, limits.clip(cand, np.full(len(cand), 1.0)))  # as executed
    assert np.any(np.all(np.isclose(cand, [0.3, 0.1]), axis=1))  # "stop" = the slowest, same turn
    assert np.isclose(cand[:, 1], 0.0).any()  # straight ahead is always a candidate
    # hemmed in: only stopping is safe, and it does not spin the agent round
    boxed = obs_with_neighbour((0.9, 0.0), (0.0, 0.0))
    out, replaced = shield_commands(boxed[None], np.array([[1.0, 0.2]]), np.array([0.0]), AgentLimits(), CONFIG)
    assert replaced[0]
    if out[0, 0] == 0.0:
        assert out[0, 1] == 0.2
    with pytest.raises(ValueError):
        ShieldConfig(speed_fractions=(1.5,))


def test_scalar_test_agrees_with_the_batched_one():
    rng = np.random.default_rng(0)
    obs = np.column_stack([rng.uniform(0, 8, 500), rng.uniform(-np.pi, np.pi, 500), rng.uniform(0.5, 2, 500),
                           rng.uniform(0.2, 0.8, 500), rng.uniform(-3, 3, (500, 2)), rng.uniform(-2, 2, (500, 2))])
    commands = np.column_stack([rng.uniform(0, 0.5, 500), rng.uniform(-np.pi, np.pi, 500)])
    last = rng.uniform(0, 1, 500)
    _, replaced = shield_commands(obs, commands, last, LIMITS, CONFIG)
    scalar = np.array([command_is_safe(o, c[0], c[1], s, CONFIG) for o, c, s in zip(obs, commands, last)])
    assert 0 < replaced.sum() < 500
    np.testing.assert_array_equal(~scalar, replaced)


@pytest.mark.parametrize("config", [CONFIG, ShieldConfig(goal_tolerance=0.2)])
def test_scalar_test_agrees_with_the_batched_one_for_each_setting(config):
    rng = np.random.default_rng(1)
    obs = np.column_stack([rng.uniform(0.21, 3, 500), rng.uniform(-1, 1, 500), rng.uniform(0.5, 2, 500),
                           rng.uniform(0.2, 0.8, 500), rng.uniform(-3, 3, (500, 2)), rng.uniform(-2, 2, (500, 2))])
    commands = LIMITS.clip(np.column_stack([rng.uniform(0, 2, 500), rng.uniform(-0.5, 0.5, 500)]), obs[:, 2])
    last = rng.uniform(0, 1, 500)
    _, replaced = shield_commands(obs, commands, last, LIMITS, config)
    scalar = np.array([command_is_safe(o, c[0], c[1], s, config) for o, c, s in zip(obs, commands, last)])
    np.testing.assert_array_equal(~scalar, replaced)


def test_goal_tolerance_ends_the_look_ahead_at_the_goal():
    """0.5 m from the goal, driving at it at 1 m/s, a standing agent 1.9 m ahead (radii 0.5 + 0.5):
    held for the whole second the command runs into it (0.9 m apart), but the agent arrives
    (within 0.2 m) after 0.3 s and stops there, 1.6 m from it."""
    obs = obs_with_neighbour((1.9, 0.0), (-1.0, 0.0), d_goal=0.5)
    command = np.array([[1.0, 0.0]])
    _, replaced = shield_commands(obs[None], command, np.array([1.0]), LIMITS, CONFIG)
    assert replaced[0] and not command_is_safe(obs, 1.0, 0.0, 1.0, CONFIG)
    at_goal = ShieldConfig(goal_tolerance=0.2)
    out, replaced = shield_commands(obs[None], command, np.array([1.0]), LIMITS, at_goal)
    assert not replaced[0] and command_is_safe(obs, 1.0, 0.0, 1.0, at_goal)
    np.testing.assert_array_equal(out, command)
    # heading 0.5 rad off the goal the path passes 0.24 m from it, outside the goal disc: the whole
    # look-ahead counts, and a standing agent 1.9 m along that path makes the command unsafe
    askew = obs_with_neighbour((1.9 * math.cos(0.5), 1.9 * math.sin(0.5)), (-math.cos(0.5), -math.sin(0.5)),
                               d_goal=0.5, phi=0.5)
    _, replaced = shield_commands(askew[None], command, np.array([1.0]), LIMITS, at_goal)
    assert replaced[0] and not command_is_safe(askew, 1.0, 0.0, 1.0, at_goal)
    from commgen_swarm.shield import arrival_time
    v = np.array([[[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]])
    np.testing.assert_allclose(arrival_time(np.array([0.5]), v, 0.2), [[0.3, np.inf, np.inf]])
    assert np.isinf(arrival_time(np.array([0.5]), v, None)).all()


def test_two_shielded_agents_driving_at_each_other_never_touch():
    """A head-on swap where both agents insist on driving straight at their goal: the filter alone
    keeps them apart (it uses nothing but each agent's own observation and last speed)."""
    pos = np.array([[-3.0, 0.0], [3.0, 0.05]])
    goal = pos[::-1].copy()
    heading = np.array([0.0, math.pi])
    radius, pref = np.array([0.5, 0.5]), np.array([1.0, 1.0])
    vel, last = np.zeros((2, 2)), np.zeros(2)
    dt, closest = 0.1, np.inf
    for _ in range(120):
        obs = local_observations(pos[None], vel[None], heading[None], goal[None], radius[None], pref[None])[0]
        to_goal = goal - pos
        straight = np.column_stack([pref, np.arctan2(to_goal[:, 1], to_goal[:, 0]) - heading])
        straight[:, 1] = (straight[:, 1] + np.pi) % (2 * np.pi) - np.pi
        cmd, _ = shield_commands(obs, straight, last, LIMITS, CONFIG)
        heading = heading + cmd[:, 1]
        vel = cmd[:, :1] * np.column_stack([np.cos(heading), np.sin(heading)])
        pos = pos + vel * dt
        last = cmd[:, 0]
        closest = min(closest, np.linalg.norm(pos[0] - pos[1]) - radius.sum())
    assert closest > 0.0


def test_no_neighbour_placeholder_is_never_a_threat():
    obs = obs_with_neighbour(NO_NEIGHBOUR[:2], NO_NEIGHBOUR[2:])
    long = ShieldConfig(horizon_s=60.0)
    out, replaced = shield_commands(obs[None], np.array([[0.0, 0.0]]), np.array([1.0]), LIMITS, long)
    assert not replaced[0] and command_is_safe(obs, 0.0, 0.0, 1.0, long)


def test_config_is_validated():
    with pytest.raises(ValueError):
        ShieldConfig(horizon_s=0.0)
    with pytest.raises(ValueError):
        ShieldConfig(wrong=1)


def test_go_to_goal_behind_the_filter_stops_colliding_in_the_harness():
    from commgen_swarm.evaluation import run_episodes, summarize
    from commgen_swarm.generators import pair_swap
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy
    from commgen_swarm.policies.shielded import ShieldedPolicy

    cases = pair_swap()
    plain = summarize(run_episodes(cases, {"p": NonCooperativePolicy()}, ["p"] * 2))
    shielded_policy = ShieldedPolicy(NonCooperativePolicy())
    shielded = summarize(run_episodes(cases, {"p": shielded_policy}, ["p"] * 2))
    assert plain["collision"] == 1.0          # head on
    assert shielded["success"] == 1.0 and shielded_policy.interventions > 0
    # it sees one neighbour only: four agents converging on one point still collide (a known limit)


@pytest.mark.parametrize("value, on", [(True, True), (False, False), ({"horizon_s": 2.0}, True)])
def test_scenario_shield_reaches_the_policy_in_every_form(tmp_path, value, on):
    """A scenario's `shield` means the same to the runtime's loader (from_pretrained) and to the
    batched harness (CommgenPolicy.from_options, the sweep's mask model)."""
    from _commgen_fixtures import tiny_model
    from commgen_swarm.model.config import InferenceConfig
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.scenario import Scenario

    SwarmPolicy(tiny_model(), InferenceConfig(shield=ShieldConfig(margin=0.3))).save_pretrained(tmp_path / "c")
    sc = Scenario(generator={"name": "random", "num_agents": 4}, shield=value)
    options = sc.commgen_options()
    runtime = SwarmPolicy.from_pretrained(tmp_path / "c", **options).inference.shield
    harness = CommgenPolicy.from_options(str(tmp_path / "c"), **options).swarm.inference.shield
    assert runtime == harness and (runtime is not None) == on
    if isinstance(value, dict):
        assert runtime.horizon_s == 2.0
    # unset: the network alone, whatever the checkpoint stored (the filter is never implied)
    unset = Scenario(generator={"name": "random", "num_agents": 4}).commgen_options()
    assert unset["shield"] is False
    assert SwarmPolicy.from_pretrained(tmp_path / "c", **unset).inference.shield is None
    assert CommgenPolicy.from_options(str(tmp_path / "c")).swarm.inference.shield is None


def _pose_scene():
    """Three agents in the world frame: 0 drives east to its goal, 1 stands 1 m north of it (its
    nearest neighbour), 2 comes at it head-on from 3 m east at 1.5 m/s; 2's own nearest neighbour
    is 3, a silent agent. Returns (inputs [4, 13], messages [4, 8 + 13]) with an 8-number learned part."""
    from commgen_swarm.observation import shared_pose

    pos = np.array([[0.0, 0.0], [0.0, 1.05], [3.0, 0.0], [3.9, 0.6]])
    vel = np.array([[1.0, 0.0], [0.0, 0.0], [-1.5, 0.0], [0.0, -0.5]])
    heading = np.array([0.0, 0.3, np.pi, -np.pi / 2])
    goal = np.array([[8.0, 0.0], [0.0, 6.0], [-5.0, 0.0], [3.9, -6.0]])
    radii, speeds = np.full(4, 0.3), np.array([1.0, 1.0, 1.5, 0.5])
    inputs = np.concatenate([local_observations(pos, vel, heading, goal, radii, speeds),
                             shared_pose(pos, heading, vel)], -1)
    messages = np.concatenate([np.zeros((4, 8)), inputs], -1).astype(np.float32)
    return inputs, messages, pos, vel


def test_message_obstacles_place_the_senders_and_what_they_see_in_the_receivers_frame():
    from commgen_swarm.shield import message_obstacles

    inputs, messages, pos, vel = _pose_scene()
    heard = np.array([[False, True, True, False]])
    p, v, radius, valid = message_obstacles(inputs[:1], messages[None], heard, 8, ShieldConfig(messages="seen"))
    assert p.shape == (1, 8, 2) and valid.tolist() == [[False, True, True, False, False, False, True, False]]
    # agent 0's ego frame is the world's (its goal lies east): the senders where they are, as they move
    np.testing.assert_allclose(p[0, 1:3], pos[1:3], atol=1e-5)
    np.testing.assert_allclose(v[0, 1:3], vel[1:3], atol=1e-5)
    np.testing.assert_allclose(radius[0, 1:3], 0.3)
    # what 1 sees is agent 0 itself (left out); what 2 sees is the silent agent 3, placed by 2's pose
    np.testing.assert_allclose(p[0, 6], pos[3], atol=1e-5)
    np.testing.assert_allclose(v[0, 6], vel[3], atol=1e-5)
    assert message_obstacles(inputs[:1], messages[None], heard, 8, ShieldConfig()) is None
    with pytest.raises(ValueError, match="pose"):
        message_obstacles(inputs[:1, :8], messages[None], heard, 8, ShieldConfig(messages="senders"))


def test_a_heard_sender_on_collision_course_is_avoided_only_with_the_messages_option():
    from commgen_swarm.shield import message_obstacles

    inputs, messages, _, _ = _pose_scene()
    heard = np.array([[False, True, True, False]])
    straight = np.array([[1.0, 0.0]])
    config = ShieldConfig(horizon_s=2.0)
    # the observed neighbour (1, standing beside the path) is no danger: the plain filter keeps the command
    _, replaced = shield_commands(inputs[:1, :8], straight, np.array([1.0]), LIMITS, config)
    assert replaced.tolist() == [False]
    with_senders = config.model_copy(update={"messages": "senders"})
    others = message_obstacles(inputs[:1], messages[None], heard, 8, with_senders)
    out, replaced = shield_commands(inputs[:1, :8], straight, np.array([1.0]), LIMITS, with_senders, others)
    assert replaced.tolist() == [True]
    assert not np.allclose(out, straight)
    # not heard this step: nothing to avoid beyond the observation
    others = message_obstacles(inputs[:1], messages[None], np.zeros((1, 4), bool), 8, with_senders)
    _, replaced = shield_commands(inputs[:1, :8], straight, np.array([1.0]), LIMITS, with_senders, others)
    assert replaced.tolist() == [False]


def test_the_messages_option_needs_a_checkpoint_whose_messages_carry_the_pose():
    from _commgen_fixtures import tiny_model
    from commgen_swarm.model.config import InferenceConfig
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy
    from commgen_swarm.policies.shielded import ShieldedPolicy

    with pytest.raises(ValueError, match="message_pose"):
        SwarmPolicy(tiny_model(), InferenceConfig(shield={"messages": "senders"}))
    with pytest.raises(ValueError, match="sends no messages"):
        ShieldedPolicy(NonCooperativePolicy(), ShieldConfig(messages="seen"))


def _passing_scene(neighbour_at, neighbour_vel):
    """Agent 0 at the origin drives east at 1 m/s to its goal; agent 1 (its observed neighbour) is
    at ``neighbour_at`` moving at ``neighbour_vel``; agent 2 talks from 6 m away. Returns (inputs
    [3, 13], messages [3, 8 + 13])."""
    from commgen_swarm.observation import shared_pose

    pos = np.array([[0.0, 0.0], neighbour_at, [0.0, -6.0]])
    vel = np.array([[1.0, 0.0], neighbour_vel, [0.0, 0.0]])
    heading = np.array([0.0, math.atan2(neighbour_vel[1], neighbour_vel[0]) if any(neighbour_vel) else 0.0,
                        math.pi / 2])
    goal = np.array([[8.0, 0.0], [-8.0, 0.8], [0.0, 6.0]])
    radii, speeds = np.full(3, 0.3), np.ones(3)
    inputs = np.concatenate([local_observations(pos, vel, heading, goal, radii, speeds),
                             shared_pose(pos, heading, vel)], -1)
    return inputs, np.concatenate([np.zeros((3, 8)), inputs], -1).astype(np.float32)


def _replaced(inputs, messages, heard, config):
    from commgen_swarm.shield import message_obstacles

    others = message_obstacles(inputs[:1], messages[None], np.array([heard]), 8, config)
    _, replaced = shield_commands(inputs[:1, :8], np.array([[1.0, 0.0]]), np.array([1.0]), LIMITS, config, others)
    return bool(replaced[0])


def test_a_silent_neighbour_gets_its_own_look_ahead_and_clearance():
    from commgen_swarm.shield import message_obstacles, silent_neighbour

    # agent 1 comes the other way 0.8 m to the side: nearest at t = 1.5 s, 0.8 m apart (centres),
    # 1.28 m after 1 s: clear of 0.3 + 0.3 + 0.05 at all times, of 0.3 + 0.3 + 0.4 only within 1 s
    inputs, messages = _passing_scene([3.0, 0.8], [-1.0, 0.0])
    plain = ShieldConfig(messages="senders")
    wary = ShieldConfig(messages="senders", silent_horizon_s=1.5, silent_margin=0.4)
    talks, silent = [False, True, True], [False, False, True]
    others = message_obstacles(inputs[:1], messages[None], np.array([silent]), 8, wary)
    assert silent_neighbour(inputs[:1, :8], others, wary).tolist() == [True]
    others = message_obstacles(inputs[:1], messages[None], np.array([talks]), 8, wary)
    assert silent_neighbour(inputs[:1, :8], others, wary).tolist() == [False]
    assert not _replaced(inputs, messages, silent, plain)
    assert _replaced(inputs, messages, silent, wary)          # it sends nothing: kept further from
    assert not _replaced(inputs, messages, talks, wary)       # it talks: the usual test
    # each of the two settings alone is not enough here: the wider disc is entered after 1 s only,
    # and the longer look-ahead alone finds 0.8 m > 0.65 m
    assert not _replaced(inputs, messages, silent, wary.model_copy(update={"silent_horizon_s": None}))
    assert not _replaced(inputs, messages, silent, wary.model_copy(update={"silent_margin": None}))
    # "seen": the second half of the discs are what the senders observe, not senders
    seen = wary.model_copy(update={"messages": "seen"})
    assert _replaced(inputs, messages, silent, seen) and not _replaced(inputs, messages, talks, seen)


def test_a_standing_silent_neighbour_gets_the_usual_test():
    # agent 1 stands 0.8 m beside the path 1.5 m ahead (an arrived agent): 0.943 m away after 1 s,
    # inside the silent clearance but clear of the usual one
    inputs, messages = _passing_scene([1.5, 0.8], [0.0, 0.0])
    wary = ShieldConfig(messages="senders", silent_horizon_s=1.5, silent_margin=0.4)
    assert not _replaced(inputs, messages, [False, False, True], wary)
    assert _replaced(inputs, messages, [False, False, True], wary.model_copy(update={"silent_min_speed": 0.0}))


def test_a_silent_neighbour_of_unknown_size_is_taken_as_silent_radius():
    # agent 1 stands 0.8 m beside the path 1.5 m ahead: clear of 0.3 + 0.3 (the agent's own radius
    # assumed) + 0.05, not of 0.3 + 0.7 + 0.05; when it talks, its message gives its radius (0.3)
    inputs, messages = _passing_scene([1.5, 0.8], [0.0, 0.0])
    sized = ShieldConfig(messages="senders", silent_radius=0.7)
    assert not _replaced(inputs, messages, [False, False, True], ShieldConfig(messages="senders"))
    assert _replaced(inputs, messages, [False, False, True], sized)
    assert not _replaced(inputs, messages, [False, True, True], sized)


def test_the_silent_settings_need_the_messages():
    with pytest.raises(ValueError, match="messages"):
        ShieldConfig(silent_radius=0.8)
    with pytest.raises(ValueError, match="messages"):
        ShieldConfig(silent_horizon_s=2.0)
    with pytest.raises(ValueError, match="messages"):
        ShieldConfig(silent_margin=0.3)
    ShieldConfig(messages="senders", silent_margin=0.3)
