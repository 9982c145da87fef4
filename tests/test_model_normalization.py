import math

import torch

from commgen_swarm.model.normalization import FEATURE_DIM, Normalizer, featurize_observation


def test_plan_space_round_trip_and_goal_relative_heading():
    norm = Normalizer()
    g = torch.Generator().manual_seed(0)
    actions = torch.stack([torch.rand(5, 8, generator=g) * 1.5, (torch.rand(5, 8, generator=g) - 0.5) * 2], -1)
    pref = torch.full((5,), 1.5)
    phi = (torch.rand(5, generator=g) - 0.5) * 2 * math.pi
    norm.fit(torch.randn(5, 8), torch.randn(5, 4), actions, torch.ones(5, 8, dtype=torch.bool))
    plan = norm.normalize_actions(actions, pref, phi)
    back = norm.denormalize_actions(plan, pref, phi)
    torch.testing.assert_close(back[..., 0], actions[..., 0], atol=1e-5, rtol=1e-5)
    wrapped = torch.remainder(back[..., 1] - actions[..., 1] + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(wrapped, torch.zeros_like(wrapped), atol=1e-5, rtol=0)
    # the heading channel is the heading from the goal direction: "turn to the goal" is psi = 0
    to_goal = torch.stack([torch.ones(5, 1), -phi[:, None]], -1)
    psi = norm.normalize_actions(to_goal, torch.ones(5), phi)[..., 1] * norm.action_std[1] + norm.action_mean[1]
    torch.testing.assert_close(psi, torch.zeros_like(psi), atol=1e-5, rtol=0)


def test_features_are_continuous_across_the_heading_wrap():
    obs = torch.zeros(2, 8)
    obs[0, 1], obs[1, 1] = math.pi - 1e-4, -math.pi
    f = featurize_observation(obs)
    assert f.shape == (2, FEATURE_DIM)
    torch.testing.assert_close(f[0], f[1], atol=1e-3, rtol=0)


def test_raw_action_space_is_the_commands_themselves():
    """The paper's action space: no scaling, no standardisation, fit changes nothing."""
    norm = Normalizer(action_space="raw")
    g = torch.Generator().manual_seed(1)
    actions = torch.stack([torch.rand(5, 8, generator=g) * 1.5, (torch.rand(5, 8, generator=g) - 0.5) * 0.4], -1)
    pref, phi = torch.full((5,), 1.3), (torch.rand(5, generator=g) - 0.5) * 2 * math.pi
    norm.fit(torch.randn(5, 8), torch.randn(5, 4), actions, torch.ones(5, 8, dtype=torch.bool))
    assert torch.equal(norm.action_mean, torch.zeros(2)) and torch.equal(norm.action_std, torch.ones(2))
    plan = norm.normalize_actions(actions, pref, phi)
    torch.testing.assert_close(plan, actions, atol=0, rtol=0)
    torch.testing.assert_close(norm.denormalize_actions(plan, pref, phi), actions, atol=0, rtol=0)


def test_unknown_action_space_is_refused():
    import pytest

    with pytest.raises(ValueError, match="action_space"):
        Normalizer(action_space="polar")
