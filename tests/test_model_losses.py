import math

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


def _pose(positions, velocities):
    """[N, 2] positions and velocities -> [1, N, 5] poses (heading 0)."""
    p = torch.tensor(positions, dtype=torch.float32)
    v = torch.tensor(velocities, dtype=torch.float32)
    return torch.cat([p, torch.zeros(len(p), 1), v], dim=-1)[None]


def _clearance(speed, heading, pose, learner=(True, False), goals=((5.0, 0.0), (-5.0, 0.0)), k=8):
    from commgen_swarm.model.losses import plan_clearance_loss
    speeds = torch.full((1, 2, k), float(speed))
    headings = torch.full((1, 2, k), float(heading))
    return plan_clearance_loss(speeds, headings, pose, torch.tensor([goals]), torch.full((1, 2), 0.2),
                               torch.tensor([learner]), dt=0.1, margin=0.05)


def test_plan_clearance_penalises_a_plan_into_a_standing_disc_and_not_one_away_from_it():
    pose = _pose([[0.0, 0.0], [0.5, 0.0]], [[0.0, 0.0], [0.0, 0.0]])  # 0.5 m apart, 0.45 m needed
    into = _clearance(1.0, 0.0, pose)            # heads for its goal, through the other disc
    assert into > 0
    assert _clearance(1.0, math.pi / 2, pose) == 0  # turns away at once: never within 0.45 m
    assert _clearance(0.0, 0.0, pose) == 0          # stands: 0.5 m stays 0.5 m
    # headings are measured from each agent's own goal direction: agent 1's goal lies at -x, so
    # its heading 0 leads through agent 0, its heading pi away from it
    assert _clearance(1.0, 0.0, pose, learner=(False, True)) > 0
    assert _clearance(1.0, math.pi, pose, learner=(False, True)) == 0


def test_plan_clearance_extrapolates_the_others_at_their_velocity():
    # the other agent is 2 m ahead and closing at 2 m/s: after 0.8 s it is 0.4 m away
    closing = _pose([[0.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [-2.0, 0.0]])
    assert _clearance(0.0, 0.0, closing) > 0
    assert _clearance(0.0, 0.0, closing, k=4) == 0  # after 0.4 s it is still 1.2 m away
    leaving = _pose([[0.0, 0.0], [0.5, 0.0]], [[0.0, 0.0], [2.0, 0.0]])
    assert _clearance(1.0, 0.0, leaving) == 0  # runs after an agent that runs faster


def test_plan_clearance_asks_more_of_the_plan_against_wary_partners():
    from commgen_swarm.model.losses import plan_clearance_loss
    # standing still 0.5 m apart: clear of 0.45 m, not of 0.2 + 0.2 + 0.2
    pose = _pose([[0.0, 0.0], [0.5, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    args = (torch.zeros(1, 2, 8), torch.zeros(1, 2, 8), pose, torch.tensor([[(5.0, 0.0), (-5.0, 0.0)]]),
            torch.full((1, 2), 0.2), torch.tensor([[True, False]]))
    plain = plan_clearance_loss(*args, dt=0.1, margin=0.05)
    wary = torch.tensor([[False, True]])
    wider = plan_clearance_loss(*args, dt=0.1, margin=0.05, wary=wary, wary_margin=0.2)
    assert plain == 0 and wider > 0
    assert torch.isclose(wider, torch.tensor((0.6 - 0.5) ** 2))
    heavier = plan_clearance_loss(*args, dt=0.1, margin=0.05, wary=wary, wary_margin=0.2, wary_weight=3.0)
    assert torch.isclose(heavier, 3 * wider)
    # the learner itself being marked changes nothing: only partners are judged by it
    assert plan_clearance_loss(*args, dt=0.1, margin=0.05, wary=torch.tensor([[True, False]]),
                               wary_margin=0.2) == 0
    # a heading into the partner costs the same with no wary partner as before the option existed
    into = (torch.full((1, 2, 8), 1.0),) + args[1:]
    assert torch.equal(plan_clearance_loss(*into, dt=0.1, margin=0.05),
                       plan_clearance_loss(*into, dt=0.1, margin=0.05, wary=torch.tensor([[False, False]]),
                                           wary_margin=0.2, wary_weight=3.0))


def test_plan_clearance_looks_further_ahead_against_wary_partners_only():
    from commgen_swarm.model.losses import plan_clearance_loss
    # the other agent is 2 m ahead, closing at 2 m/s: within 4 steps (0.4 s) 1.2 m away, clear;
    # within 8 steps it comes to 0.4 m
    pose = _pose([[0.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [-2.0, 0.0]])
    args = (torch.zeros(1, 2, 8), torch.zeros(1, 2, 8), pose, torch.tensor([[(5.0, 0.0), (-5.0, 0.0)]]),
            torch.full((1, 2), 0.2), torch.tensor([[True, False]]))
    kw = dict(dt=0.1, margin=0.05, wary_only_after=4)
    assert plan_clearance_loss(*args, wary=torch.tensor([[False, False]]), **kw) == 0
    wary = plan_clearance_loss(*args, wary=torch.tensor([[False, True]]), **kw)
    # against a wary partner the 8 steps count, averaged over the first 4: twice the mean of all 8
    everyone = plan_clearance_loss(*args, dt=0.1, margin=0.05)
    assert wary > 0 and torch.isclose(wary, 2 * everyone)


def test_plan_clearance_gradient_slows_or_turns_the_plan():
    from commgen_swarm.model.losses import plan_clearance_loss
    pose = _pose([[0.0, 0.0], [0.5, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    speeds = torch.full((1, 2, 8), 0.5, requires_grad=True)  # approaches for all 8 steps
    headings = torch.full((1, 2, 8), 0.1, requires_grad=True)
    loss = plan_clearance_loss(speeds, headings, pose, torch.tensor([[(5.0, 0.0), (-5.0, 0.0)]]),
                               torch.full((1, 2), 0.2), torch.tensor([[True, False]]), dt=0.1, margin=0.05)
    loss.backward()
    assert (speeds.grad[0, 0] >= 0).all() and speeds.grad[0, 0].sum() > 0  # slower is clearer
    assert headings.grad[0, 0].sum() < 0  # turning further to the left (+) is clearer
    assert speeds.grad[0, 1].abs().sum() == 0  # not a learner


def test_one_step_decision_is_the_runtime_s1_decision():
    """The differentiable decision the clearance loss judges is the one the run-time step takes
    (S = 1, guidance w = 2, with and without messages) from the same noise."""
    from commgen_swarm.model.config import InferenceConfig
    from commgen_swarm.model.fast import plan_step
    from commgen_swarm.model.losses import one_step_decision
    from commgen_swarm.model.policy import SwarmPolicy

    model = tiny_model()
    policy = SwarmPolicy(model, InferenceConfig(euler_steps=1, guidance_weight=2.0))
    obs = torch.as_tensor(random_observations(np.random.default_rng(3), 1, 4), dtype=torch.float32)
    mask = torch.ones(1, 4, 4, dtype=torch.bool)
    mask[0, :, 2] = False  # agent 2 sends nothing...
    mask[0, 2, :] = False  # ... and hears nothing
    with torch.no_grad():
        features, m_bar, has_message = model.encode(obs, mask)
        noise = 0.5 * torch.randn(1, 4, model.config.horizon, 2, generator=torch.Generator().manual_seed(4))
        expected = one_step_decision(model.velocity_field, noise, features, m_bar, has_message, 2.0)[0].numpy()
    assert has_message[0].tolist() == [True, True, False, True]
    f, mb, hm = features[0].numpy(), m_bar[0].numpy(), has_message[0].numpy()
    m = len(hm)
    got = plan_step(policy.fast_network(), policy.inference, f, mb, hm,
                    np.zeros((m, model.config.horizon, 2), np.float32), np.zeros(m, bool), noise[0].numpy(),
                    np.zeros(m, bool), obs[0, :, 1].numpy())
    np.testing.assert_allclose(got, expected, atol=1e-5)
    # the silent decision is the one an agent takes hearing nothing: agent 2's row above, for every agent
    from commgen_swarm.model.losses import silent_decision

    with torch.no_grad():
        silent = silent_decision(model.velocity_field, noise, features)[0].numpy()
    np.testing.assert_allclose(silent[2], expected[2], atol=1e-6)
    got = plan_step(policy.fast_network(), policy.inference, f, mb, np.zeros(m, bool),
                    np.zeros((m, model.config.horizon, 2), np.float32), np.zeros(m, bool), noise[0].numpy(),
                    np.zeros(m, bool), obs[0, :, 1].numpy())
    np.testing.assert_allclose(got, silent, atol=1e-5)
