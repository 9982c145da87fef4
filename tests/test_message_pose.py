"""``ModelConfig.message_pose`` (beyond the paper): messages carry the sender's shared-frame pose and
I, alpha see the pair's exact geometry. The features are frame-free, exact for every pair (not only
mutual nearest neighbours), one function on both backends, and every form of the policy agrees."""

import numpy as np
import pytest
import torch

from _commgen_fixtures import TINY, random_observations, tiny_model
from commgen_swarm.model.communication import pair_geometry
from commgen_swarm.model.config import InferenceConfig, ModelConfig
from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.observation import ego_basis, local_observations, shared_pose

POSE_TINY = TINY.model_copy(update={"message_pose": True})


def _scene(rng, n=5, turn=0.0, shift=(0.0, 0.0)):
    pos = rng.uniform(-4, 4, (n, 2))
    vel = rng.uniform(-1, 1, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    goal = rng.uniform(-4, 4, (n, 2))
    c, s = np.cos(turn), np.sin(turn)
    rot = np.array([[c, -s], [s, c]])
    pos, vel, goal = pos @ rot.T + shift, vel @ rot.T, goal @ rot.T + shift
    heading = heading + turn
    radii, speeds = rng.uniform(0.2, 0.5, n), rng.uniform(0.8, 1.5, n)
    obs = local_observations(pos, vel, heading, goal, radii, speeds)
    return np.concatenate([obs, shared_pose(pos, heading, vel)], -1), (pos, vel, heading, goal, radii)


def test_pose_geometry_is_exact_for_every_pair_and_free_of_the_shared_frame():
    inputs, (pos, vel, heading, goal, radii) = _scene(np.random.default_rng(0))
    f = pair_geometry(inputs[:, None], inputs[None])                     # [N, N, 22]
    assert f.shape == (5, 5, 22)
    e_par, e_perp, _ = ego_basis(pos, heading, goal)
    for i in range(5):
        for j in range(5):
            if i == j:
                continue
            dp, dv, dg = pos[j] - pos[i], vel[j] - vel[i], goal[j] - pos[i]
            np.testing.assert_allclose(f[i, j, 13:15] * 5, [dp @ e_par[i], dp @ e_perp[i]], atol=1e-9)
            np.testing.assert_allclose(f[i, j, 15:17], [dv @ e_par[i], dv @ e_perp[i]], atol=1e-9)
            np.testing.assert_allclose(f[i, j, 19:21] * 5, [dg @ e_par[i], dg @ e_perp[i]], atol=1e-9)
            surface = np.linalg.norm(dp) - radii[i] - radii[j]
            np.testing.assert_allclose(f[i, j, 21] * 5, surface, atol=1e-9)
    moved, _ = _scene(np.random.default_rng(0), turn=1.1, shift=(30.0, -7.0))  # the same scene, another frame
    np.testing.assert_allclose(pair_geometry(moved[:, None], moved[None]), f, atol=1e-9)
    np.testing.assert_allclose(f[..., :13], pair_geometry(inputs[:, None, :8], inputs[None, :, :8]), atol=1e-12)


@pytest.mark.parametrize("senders", [1, 9])
def test_pose_geometry_is_the_same_on_numpy_torch_and_floats(senders):
    from commgen_swarm.model.fast import _one_receiver_geometry

    inputs, _ = _scene(np.random.default_rng(senders), n=senders + 1)
    o_i, o_j = inputs[0].astype(np.float32), inputs[1:].astype(np.float32)
    want = pair_geometry(torch.as_tensor(o_i).expand(senders, 13), torch.as_tensor(o_j)).numpy()
    np.testing.assert_allclose(pair_geometry(o_i[None], o_j), want, atol=1e-5)
    np.testing.assert_allclose(_one_receiver_geometry(o_i, o_j), want, atol=1e-5)


def test_pose_needs_pair_geometry_and_messages_need_the_pose():
    with pytest.raises(ValueError, match="needs pair_geometry"):
        ModelConfig(pair_geometry=False, message_pose=True)
    model = tiny_model(config=POSE_TINY)
    obs = torch.as_tensor(random_observations(np.random.default_rng(0), 1, 3), dtype=torch.float32)
    with pytest.raises(ValueError, match="13 numbers"):
        model.encode(obs)


@pytest.mark.parametrize("shield, held_pose_dt", [(None, 0.0), ({}, 0.0), (None, 0.1), ({"messages": "seen"}, 0.0),
                                                 ({"messages": "senders", "horizon_s": 3.0}, 0.1)])
def test_per_agent_form_equals_swarm_form_with_the_pose(shield, held_pose_dt):
    policy = SwarmPolicy(tiny_model(config=POSE_TINY), InferenceConfig(euler_steps=1, guidance_weight=2.0,
                                                                      message_hold=3, shield=shield,
                                                                      held_pose_dt=held_pose_dt))
    assert policy.input_dim == 13 and policy.message_dim == 8 + 13
    n, seed, rng = 4, 3, np.random.default_rng(2)
    policy.reset(n, seed=seed)
    controllers = [policy.agent_controller(i, seed) for i in range(n)]
    for t in range(5):
        inputs, _ = _scene(rng, n=n)
        mask = rng.uniform(size=(n, n)) > 0.4
        swarm = policy.act(inputs, mask)
        messages = np.stack([c.message(o) for c, o in zip(controllers, inputs)])
        per_agent = []
        for i, c in enumerate(controllers):
            senders = [j for j in range(n) if j != i and mask[i, j]]
            per_agent.append(c.act(inputs[i], messages[senders], senders=senders))
        np.testing.assert_allclose(np.stack(per_agent), swarm, atol=1e-5, rtol=1e-5)
    if shield is not None:
        assert policy.shield_interventions == sum(c.shield_interventions for c in controllers)
    with torch.no_grad():  # and the NumPy network's aggregation is the torch module's
        x = torch.as_tensor(inputs, dtype=torch.float32)[None]
        _, m_bar, _ = policy.model.encode(x, torch.as_tensor(mask)[None])
    net = policy.fast_network()
    msgs = net.messages(net.features(inputs[None]), inputs[None])
    rows = np.arange(n)
    received = mask & ~np.eye(n, dtype=bool)
    got, has = net.aggregate_all(msgs, np.zeros(n, dtype=np.int64), rows, received)
    np.testing.assert_allclose(got[has], m_bar[0].numpy()[has], atol=1e-5, rtol=1e-5)


def test_pose_init_starts_from_the_same_function(tmp_path):
    from commgen_swarm.training.pose_init import main

    source = SwarmPolicy(tiny_model(), InferenceConfig(euler_steps=1, guidance_weight=2.0))
    source.save_pretrained(tmp_path / "src")
    assert main([str(tmp_path / "src"), str(tmp_path / "pose")]) == 0
    assert main([str(tmp_path / "pose"), str(tmp_path / "again")]) == 2   # one line, no traceback
    grown = SwarmPolicy.from_pretrained(tmp_path / "pose")
    assert grown.model.config.message_pose and grown.input_dim == 13
    inputs, _ = _scene(np.random.default_rng(5), n=4)
    for policy, x in ((source, inputs[:, :8]), (grown, inputs)):
        policy.reset(4, seed=1)
    np.testing.assert_allclose(grown.act(inputs), source.act(inputs[:, :8]), atol=1e-6)


def test_relay_places_the_senders_nearest_neighbour_exactly():
    from commgen_swarm.observation import nearest_neighbours

    inputs, (pos, vel, heading, goal, radii) = _scene(np.random.default_rng(7), n=6)
    f = pair_geometry(inputs[:, None], inputs[None], relay=True)          # [N, N, 27]
    assert f.shape == (6, 6, 27)
    np.testing.assert_allclose(f[..., :22], pair_geometry(inputs[:, None], inputs[None]), atol=1e-12)
    nearest, _, _ = nearest_neighbours(pos, radii)
    e_par, e_perp, _ = ego_basis(pos, heading, goal)
    for i in range(6):
        for j in range(6):
            k = nearest[j]
            q, w = pos[k] - pos[i], vel[k] - vel[i]
            np.testing.assert_allclose(f[i, j, 22:24] * 5, [q @ e_par[i], q @ e_perp[i]], atol=1e-9)
            np.testing.assert_allclose(f[i, j, 24:26], [w @ e_par[i], w @ e_perp[i]], atol=1e-9)
    moved, _ = _scene(np.random.default_rng(7), n=6, turn=-0.7, shift=(-12.0, 40.0))
    np.testing.assert_allclose(pair_geometry(moved[:, None], moved[None], relay=True), f, atol=1e-9)
    with pytest.raises(ValueError, match="needs message_pose"):
        ModelConfig(relay_neighbours=True)


def test_relay_forms_agree(tmp_path):
    from commgen_swarm.training.pose_init import main

    config = POSE_TINY.model_copy(update={"relay_neighbours": True})
    policy = SwarmPolicy(tiny_model(config=config), InferenceConfig(euler_steps=1, guidance_weight=2.0))
    n, rng = 4, np.random.default_rng(9)
    policy.reset(n, seed=2)
    controllers = [policy.agent_controller(i, 2) for i in range(n)]
    for _ in range(3):
        inputs, _ = _scene(rng, n=n)
        swarm = policy.act(inputs)
        messages = np.stack([c.message(o) for c, o in zip(controllers, inputs)])
        per_agent = [c.act(inputs[i], messages[[j for j in range(n) if j != i]]) for i, c in enumerate(controllers)]
        np.testing.assert_allclose(np.stack(per_agent), swarm, atol=1e-5, rtol=1e-5)
    # a pose checkpoint grows the relay's columns at zero: the same function
    source = SwarmPolicy(tiny_model(config=POSE_TINY), InferenceConfig(euler_steps=1))
    source.save_pretrained(tmp_path / "pose")
    assert main([str(tmp_path / "pose"), str(tmp_path / "relay"), "--relay"]) == 0
    grown = SwarmPolicy.from_pretrained(tmp_path / "relay")
    assert grown.model.config.relay_neighbours
    for p in (source, grown):
        p.reset(n, seed=1)
    np.testing.assert_allclose(grown.act(inputs), source.act(inputs), atol=1e-6)


def test_held_poses_move_on_at_their_velocity():
    from commgen_swarm.model.communication import extrapolate_held

    d = 4
    m = np.zeros((2, 3, d + 13), dtype=np.float32)
    m[..., d + 8:d + 13] = [1.0, 2.0, 0.5, 0.3, -0.2]      # x, y, heading, v_x, v_y
    ages = np.array([[0, 5, 20], [1, 0, 2]])
    out = extrapolate_held(m.copy(), ages, d, 0.1)
    np.testing.assert_allclose(out[..., d + 8], 1.0 + 0.3 * ages * 0.1, atol=1e-6)
    np.testing.assert_allclose(out[..., d + 9], 2.0 - 0.2 * ages * 0.1, atol=1e-6)
    np.testing.assert_array_equal(out[..., :d + 8], m[..., :d + 8])       # nothing else moves
    np.testing.assert_array_equal(out[..., d + 10:], m[..., d + 10:])


def test_the_match_tells_the_observed_neighbour_from_every_other_sender():
    from commgen_swarm.observation import nearest_neighbours

    inputs, (pos, vel, heading, goal, radii) = _scene(np.random.default_rng(11), n=6)
    f = pair_geometry(inputs[:, None], inputs[None], match=True)          # [N, N, 24]
    assert f.shape == (6, 6, 24)
    np.testing.assert_allclose(f[..., :22], pair_geometry(inputs[:, None], inputs[None]), atol=1e-12)
    nearest, _, _ = nearest_neighbours(pos, radii)
    for i in range(6):
        for j in range(6):
            distance = 5 * f[i, j, 22]                                    # |p_obs - (p_j - p_i)| in m
            if j == nearest[i]:
                assert distance < 1e-9 and f[i, j, 23] == pytest.approx(1.0)
            else:  # another agent: as far from the observed one as the two are apart
                np.testing.assert_allclose(distance, np.linalg.norm(pos[j] - pos[nearest[i]]), atol=1e-9)
    moved, _ = _scene(np.random.default_rng(11), n=6, turn=1.3, shift=(25.0, -8.0))
    np.testing.assert_allclose(pair_geometry(moved[:, None], moved[None], match=True), f, atol=1e-9)
    both = pair_geometry(inputs[:, None], inputs[None], relay=True, match=True)  # relay first, then the match
    np.testing.assert_allclose(both[..., 27:], f[..., 22:], atol=1e-12)
    with pytest.raises(ValueError, match="needs message_pose"):
        ModelConfig(neighbour_match=True)


def test_match_forms_agree_and_grow_from_a_pose_checkpoint(tmp_path):
    from commgen_swarm.training.pose_init import main

    config = POSE_TINY.model_copy(update={"neighbour_match": True})
    policy = SwarmPolicy(tiny_model(config=config), InferenceConfig(euler_steps=1, guidance_weight=2.0))
    n, rng = 4, np.random.default_rng(13)
    policy.reset(n, seed=2)
    controllers = [policy.agent_controller(i, 2) for i in range(n)]
    for _ in range(3):
        inputs, _ = _scene(rng, n=n)
        swarm = policy.act(inputs)
        messages = np.stack([c.message(o) for c, o in zip(controllers, inputs)])
        per_agent = [c.act(inputs[i], messages[[j for j in range(n) if j != i]]) for i, c in enumerate(controllers)]
        np.testing.assert_allclose(np.stack(per_agent), swarm, atol=1e-5, rtol=1e-5)
    source = SwarmPolicy(tiny_model(config=POSE_TINY), InferenceConfig(euler_steps=1))
    source.save_pretrained(tmp_path / "pose")
    assert main([str(tmp_path / "pose"), str(tmp_path / "match"), "--match"]) == 0
    assert main([str(tmp_path / "match"), str(tmp_path / "again"), "--match"]) == 2  # already has it
    assert main([str(tmp_path / "match"), str(tmp_path / "relay"), "--relay"]) == 2  # its columns would not be last
    grown = SwarmPolicy.from_pretrained(tmp_path / "match")
    assert grown.model.config.neighbour_match
    for p in (source, grown):
        p.reset(n, seed=1)
    np.testing.assert_allclose(grown.act(inputs), source.act(inputs), atol=1e-6)
