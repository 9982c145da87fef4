import numpy as np
import pytest
import torch

from _commgen_fixtures import random_observations, tiny_model
from commgen_swarm.model.losses import (
    conditional_flow_matching_loss,
    distillation_loss,
    intent_loss,
    total_loss,
    unconditional_flow_matching_loss,
)


@pytest.fixture
def setup():
    model = tiny_model().train()
    g = torch.Generator().manual_seed(0)
    obs = torch.as_tensor(random_observations(np.random.default_rng(0), 3, 4), dtype=torch.float32)
    k = model.config.horizon
    actions = torch.randn(3, 4, k, 2, generator=g)
    noise = torch.randn(3, 4, k, 2, generator=g)
    tau = torch.rand(3, 4, generator=g)
    next_features = torch.randn(3, 4, 11, generator=g)
    gref = torch.randn(3, 4, 4, generator=g)
    valid = torch.ones(3, 4, 1, 1)
    return model, obs, actions, noise, tau, next_features, gref, valid


def grads_of(model, loss):
    model.zero_grad(set_to_none=True)
    loss.backward()
    parts = {"communication": model.communication, "velocity_field": model.velocity_field,
             "teacher": model.teacher, "decoder": model.decoder}
    return {name: any(p.grad is not None and p.grad.abs().sum() > 0 for p in mod.parameters())
            for name, mod in parts.items()}


def test_cfm_trains_field_and_communication(setup):
    model, obs, actions, noise, tau, *_ , valid = setup
    features, m_bar, _ = model.encode(obs)
    loss = conditional_flow_matching_loss(model.velocity_field, actions, features, m_bar, valid, noise, tau)
    g = grads_of(model, loss)
    assert g == {"communication": True, "velocity_field": True, "teacher": False, "decoder": False}
    assert model.velocity_field.null_embedding.grad is None or model.velocity_field.null_embedding.grad.abs().sum() == 0


def test_ufm_sends_no_gradient_into_communication(setup):
    model, obs, actions, noise, tau, *_, valid = setup
    features, _, _ = model.encode(obs)
    loss = unconditional_flow_matching_loss(model.velocity_field, actions, features, valid, noise, tau)
    g = grads_of(model, loss)
    assert g == {"communication": False, "velocity_field": True, "teacher": False, "decoder": False}
    assert model.velocity_field.null_embedding.grad.abs().sum() > 0


def test_intent_trains_teacher_and_decoder_only(setup):
    model, obs, _, _, _, next_features, gref, _ = setup
    features, _, _ = model.encode(obs)
    h = model.teacher(features, gref)
    g = grads_of(model, intent_loss(model.decoder, h, next_features, torch.ones(3, 4, 1)))
    assert g == {"communication": False, "velocity_field": False, "teacher": True, "decoder": True}


def test_distillation_reaches_communication_not_decoder(setup):
    model, obs, _, _, _, next_features, _, _ = setup
    _, m_bar, _ = model.encode(obs)
    g = grads_of(model, distillation_loss(model.decoder, m_bar, next_features, torch.ones(3, 4, 1)))
    assert g == {"communication": True, "velocity_field": False, "teacher": False, "decoder": False}
    # the frozen decoder computes the same function as the decoder
    torch.testing.assert_close(model.decoder.frozen(m_bar), model.decoder(m_bar))


def test_masked_entries_do_not_count(setup):
    model, obs, actions, noise, tau, *_ = setup
    features, m_bar, _ = model.encode(obs)
    valid = torch.zeros(3, 4, 1, 1)
    valid[0, 0] = 1
    a = conditional_flow_matching_loss(model.velocity_field, actions, features, m_bar, valid, noise, tau)
    changed = actions.clone()
    changed[1:] += 5.0
    b = conditional_flow_matching_loss(model.velocity_field, changed, features, m_bar, valid, noise, tau)
    torch.testing.assert_close(a, b)


def test_total_loss_is_eq_15():
    parts = [torch.tensor(v) for v in (1.0, 2.0, 3.0, 4.0)]
    assert float(total_loss(*parts, lambda_1=0.5, lambda_2=0.25)) == 1.0 + 1.0 + 0.75 + 4.0
