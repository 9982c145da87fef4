"""``training/grow.py``: a grown network (more residual blocks, wider M, I and alpha) computes the
source's function exactly, in the torch modules and in every form of the policy, and its new
units can learn (their gradients are not all zero)."""

import numpy as np
import torch

from _commgen_fixtures import random_observations, tiny_model
from commgen_swarm.model.config import InferenceConfig
from commgen_swarm.model.policy import SwarmPolicy


def _grow(tmp_path, *flags):
    from commgen_swarm.training.grow import main

    source = SwarmPolicy(tiny_model(seed=3), InferenceConfig(euler_steps=2, guidance_weight=2.0))
    source.save_pretrained(tmp_path / "src")
    assert main([str(tmp_path / "src"), str(tmp_path / "grown"), *flags]) == 0
    return source, SwarmPolicy.from_pretrained(tmp_path / "grown")


def test_grown_network_keeps_the_function_and_every_form_agrees(tmp_path):
    source, grown = _grow(tmp_path, "--field-layers", "3", "--comm-hidden", "48")
    assert (grown.model.config.field_layers, grown.model.config.comm_hidden) == (3, 48)
    assert sum(p.numel() for p in grown.model.parameters()) > sum(p.numel() for p in source.model.parameters())
    rng = np.random.default_rng(0)
    obs = random_observations(rng, 3, 5)
    mask = rng.uniform(size=(3, 5, 5)) < 0.7
    # the torch modules: messages, aggregation and the velocity field
    x = torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        f_a, m_a, h_a = source.model.encode(x, torch.as_tensor(mask))
        f_b, m_b, h_b = grown.model.encode(x, torch.as_tensor(mask))
        plans, tau = torch.randn(3, 5, 4, 2), torch.rand(3, 5)
        u_a = source.model.velocity_field(plans, f_a, tau, m_a)
        u_b = grown.model.velocity_field(plans, f_b, tau, m_b)
    assert torch.equal(h_a, h_b)
    torch.testing.assert_close(m_b, m_a, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(u_b, u_a, atol=1e-6, rtol=1e-6)
    # the execution form: a few receding-horizon steps of the batched and the per-agent policy
    for policy in (source, grown):
        policy.reset(5, seed=4, batch_size=3)
    for _ in range(3):
        np.testing.assert_allclose(grown.act_batch(obs, mask), source.act_batch(obs, mask), atol=1e-6)
    one_a, one_b = source.agent_controller(2, seed=4), grown.agent_controller(2, seed=4)
    for _ in range(3):
        msgs = np.stack([source.agent_controller(j).message(obs[0, j]) for j in (0, 1, 3)])
        np.testing.assert_allclose(one_b.act(obs[0, 2], msgs, [0, 1, 3]), one_a.act(obs[0, 2], msgs, [0, 1, 3]),
                                   atol=1e-6)


def test_new_units_receive_gradients(tmp_path):
    _, grown = _grow(tmp_path, "--field-layers", "2", "--comm-hidden", "40")
    model = grown.model.train()
    obs = torch.as_tensor(random_observations(np.random.default_rng(1), 2, 4), dtype=torch.float32)
    features, m_bar, _ = model.encode(obs)
    u = model.velocity_field(torch.randn(2, 4, 4, 2), features, torch.rand(2, 4), m_bar)
    u.square().sum().backward()
    new_block = model.velocity_field.blocks[1]
    assert new_block.fc2.weight.grad.abs().sum() > 0           # the identity block starts to learn
    out_i = model.communication.interaction_encoder.interaction[-1]
    assert out_i.weight.grad[:, 32:].abs().sum() > 0            # so do the silent hidden units


def test_grow_refuses_to_shrink_or_do_nothing(tmp_path, capsys):
    from commgen_swarm.training.grow import main

    SwarmPolicy(tiny_model(), InferenceConfig()).save_pretrained(tmp_path / "src")
    assert main([str(tmp_path / "src"), str(tmp_path / "a"), "--comm-hidden", "16"]) == 2
    assert "can only grow" in capsys.readouterr().err
    assert main([str(tmp_path / "src"), str(tmp_path / "b")]) == 2
    assert "nothing to grow" in capsys.readouterr().err
    assert main([str(tmp_path / "nowhere"), str(tmp_path / "c"), "--field-layers", "4"]) == 2
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
