import numpy as np
import pytest
import torch

from _commgen_fixtures import random_observations, tiny_model
from commgen_swarm.model.communication import aggregate_messages


@pytest.mark.parametrize("n", [1, 2, 4, 7])
def test_shapes_for_any_number_of_agents(n):
    model = tiny_model()
    obs = torch.as_tensor(random_observations(np.random.default_rng(n), 3, n), dtype=torch.float32)
    features, m_bar, has = model.encode(obs)
    assert features.shape == (3, n, 11)
    assert m_bar.shape == (3, n, model.config.comm_dim)
    assert has.shape == (3, n)
    assert bool(has.all()) == (n > 1)
    if n == 1:  # nobody to hear: zero aggregate, flagged
        assert torch.all(m_bar == 0)


def test_permutation_equivariance():
    model = tiny_model()
    obs = torch.as_tensor(random_observations(np.random.default_rng(0), 2, 5), dtype=torch.float32)
    mask = torch.rand(2, 5, 5, generator=torch.Generator().manual_seed(0)) > 0.3
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        _, m_bar, has = model.encode(obs, mask)
        _, m_bar_p, has_p = model.encode(obs[:, perm], mask[:, perm][:, :, perm])
    torch.testing.assert_close(m_bar_p, m_bar[:, perm], atol=1e-6, rtol=1e-5)
    assert torch.equal(has_p, has[:, perm])


def test_dropped_peer_has_no_influence():
    model = tiny_model()
    obs = torch.as_tensor(random_observations(np.random.default_rng(1), 1, 4), dtype=torch.float32)
    mask = torch.ones(1, 4, 4, dtype=torch.bool)
    mask[0, 0, 2] = False  # agent 0 does not hear agent 2
    other = obs.clone()
    other[0, 2] += 3.0
    with torch.no_grad():
        _, a, _ = model.encode(obs, mask)
        _, b, _ = model.encode(other, mask)
    torch.testing.assert_close(a[0, 0], b[0, 0])
    assert not torch.allclose(a[0, 1], b[0, 1])  # agent 1 does hear agent 2


def test_self_is_masked_and_nothing_received_gives_zero():
    z = torch.randn(2, 3, 4)
    alpha = torch.randn(2, 3)
    received = torch.tensor([[False, False, False], [True, False, True]])
    m_bar, has = aggregate_messages(z, alpha, received)
    assert has.tolist() == [False, True]
    assert torch.all(m_bar[0] == 0)
    w = torch.softmax(alpha[1, [0, 2]], dim=0)
    torch.testing.assert_close(m_bar[1], w[0] * z[1, 0] + w[1] * z[1, 2])
    # the diagonal of a comm mask is ignored
    model = tiny_model()
    obs = torch.as_tensor(random_observations(np.random.default_rng(2), 1, 3), dtype=torch.float32)
    with torch.no_grad():
        _, a, _ = model.encode(obs, torch.ones(1, 3, 3, dtype=torch.bool))
        _, b, _ = model.encode(obs, ~torch.eye(3, dtype=torch.bool)[None])
    torch.testing.assert_close(a, b)


def test_per_agent_aggregation_matches_swarm():
    """The NumPy aggregation the per-agent form runs (one receiver, its k received messages)
    equals the torch swarm form's for every receiver."""
    from commgen_swarm.model.fast import FastNetwork

    model = tiny_model()
    net = FastNetwork(model)
    obs = torch.as_tensor(random_observations(np.random.default_rng(3), 1, 4), dtype=torch.float32)
    mask = torch.tensor([[[1, 1, 0, 1], [1, 1, 1, 1], [0, 0, 1, 0], [1, 0, 1, 1]]], dtype=torch.bool)
    with torch.no_grad():
        features, m_bar, has = model.encode(obs, mask)
        messages = model.communication.messages(features, obs)[0].numpy()
    for i in range(4):
        peers = [j for j in range(4) if j != i and bool(mask[0, i, j])]
        mb, h = net.aggregate_pairs(messages[i][None], messages[peers][None], np.ones((1, len(peers)), bool))
        assert bool(h[0]) == bool(has[0, i])
        if peers:
            np.testing.assert_allclose(mb[0], m_bar[0, i].numpy(), atol=1e-5, rtol=1e-5)


def test_pair_geometry_is_exact_for_mutual_nearest_neighbours():
    from commgen_swarm.model.communication import pair_geometry
    from commgen_swarm.observation import ego_basis, local_observations

    pos = np.array([[0.0, 0.0], [2.0, 1.0]])
    vel = np.array([[0.5, 0.2], [-0.3, 0.4]])
    heading = np.array([0.3, -2.0])
    goal = np.array([[5.0, -1.0], [-3.0, 4.0]])
    obs = local_observations(pos, vel, heading, goal, np.array([0.3, 0.5]), np.array([1.0, 1.5]))
    f = pair_geometry(torch.tensor(obs[0]), torch.tensor(obs[1])).numpy()
    np.testing.assert_allclose(f[:3], 0.0, atol=1e-9)          # consistency residuals vanish
    e_par, e_perp, _ = ego_basis(pos, heading, goal)
    rel_goal = goal[1] - pos[0]                                   # j's goal in i's frame
    np.testing.assert_allclose(f[7:9] * 5, [rel_goal @ e_par[0], rel_goal @ e_perp[0]], atol=1e-9)
    hd = np.array([np.cos(heading[1]), np.sin(heading[1])])       # j's heading in i's frame
    np.testing.assert_allclose(f[5:7], [hd @ e_par[0], hd @ e_perp[0]], atol=1e-9)
    np.testing.assert_allclose(f[9:11], [0.5, 1.5])
    np.testing.assert_allclose(pair_geometry(obs[:1], obs[1:])[0], f, atol=1e-9)  # the NumPy backend


@pytest.mark.parametrize("senders", [1, 9])
def test_pair_geometry_is_the_same_on_numpy_and_torch(senders):
    """One function, two backends (the per-agent form's NumPy, the training's torch), including a
    sender with no neighbour ([-20, 0, 0, 0])."""
    from commgen_swarm.model.communication import pair_geometry

    rng = np.random.default_rng(senders)
    o_i = rng.normal(size=8).astype(np.float32)
    o_j = rng.normal(size=(senders, 8)).astype(np.float32)
    o_j[0, 4:8] = [-20.0, 0.0, 0.0, 0.0]
    want = pair_geometry(torch.as_tensor(o_i).expand(senders, 8), torch.as_tensor(o_j)).numpy()
    got = pair_geometry(o_i[None], o_j)
    assert got.dtype == np.float32 and got.shape == (senders, 13)
    np.testing.assert_allclose(got, want, atol=1e-5)
