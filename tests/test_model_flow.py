"""The flow conventions and the receding-horizon step (plan_step) against analytic fields."""

import math

import numpy as np
import torch

from _commgen_fixtures import random_observations, tiny_model
from commgen_swarm.model.config import InferenceConfig
from commgen_swarm.model.fast import plan_step
from commgen_swarm.model.flow import linear_path, tau_embedding, warm_start_alpha

K = 4


class FieldNet:
    """A stand-in for FastNetwork whose velocity field is ``field(A, tau, condition)``; the
    condition row is ``cond`` where a message was received, the null embedding (zeros) elsewhere."""

    def __init__(self, field):
        self.field = field
        self.null = np.zeros(3, dtype=np.float32)

    def velocities(self, plans, features, tau, conditions):
        tau = np.broadcast_to(np.asarray(tau, dtype=np.float32), (len(plans),))  # one float for every row, or [R]
        return self.field(plans, tau[:, None, None], conditions[:, :1, None]).astype(np.float32)

    def euler_rows(self, a, features, tau, conditions, coef, mix=None):  # FastNetwork's, from velocities
        r = len(a)
        v = self.velocities(np.concatenate([a] * (len(features) // r)), features, tau, conditions)
        return a + coef * (v if mix is None else mix[0] * v[r:] + mix[1] * v[:r])


def decide_once(field, start, steps=5, **inference):
    """plan_step's first decision (has_plan False) of M rows from the noise ``start`` [M, K, 2]."""
    m = start.shape[0]
    none = np.zeros(m, dtype=bool)
    return plan_step(FieldNet(field), InferenceConfig(euler_steps=steps, **inference), np.zeros((m, 1)),
                     np.ones((m, 3), np.float32), none, np.zeros_like(start), none, start, none)


def test_linear_path_convention():
    a, eps = torch.randn(3, 4, 2), torch.randn(3, 4, 2)
    x0, v = linear_path(a, eps, torch.zeros(3))
    x1, _ = linear_path(a, eps, torch.ones(3))
    torch.testing.assert_close(x0, eps)  # tau = 0 is noise
    torch.testing.assert_close(x1, a)    # tau = 1 is data
    torch.testing.assert_close(v, a - eps)


def test_first_decision_is_euler_from_noise_against_analytic_fields():
    start = np.random.default_rng(0).standard_normal((2, K, 2)).astype(np.float32)
    c = np.random.default_rng(1).standard_normal((K, 2)).astype(np.float32)
    # constant field: Euler is exact
    np.testing.assert_allclose(decide_once(lambda a, t, cond: np.broadcast_to(c, a.shape), start, 7),
                               start + c, rtol=1e-5, atol=1e-6)
    # u = -A: Euler gives (1 - 1/S)^S A0, converging to exp(-1) A0
    for s in (1, 5, 50):
        np.testing.assert_allclose(decide_once(lambda a, t, cond: -a, start, s), start * (1 - 1 / s) ** s,
                                   rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(decide_once(lambda a, t, cond: -a, start, 2000), start * math.exp(-1),
                               atol=1e-3, rtol=1e-3)
    # time-dependent u = 2 tau: the integral over [0, 1] is 1; Euler (left rule) gives 1 - 1/S
    out = decide_once(lambda a, t, cond: 2 * t * np.ones_like(a), np.zeros((1, K, 2), np.float32), 10)
    np.testing.assert_allclose(out, np.full((1, K, 2), 0.9), rtol=1e-5)


def test_later_decision_lands_on_the_target_of_the_optimal_field_in_one_step():
    # for a single data point A*, the marginal field is (A* - A) / (1 - tau): one step from any tau lands on A*
    rng = np.random.default_rng(2)
    target = rng.standard_normal((1, K, 2)).astype(np.float32)
    field = lambda a, t, cond: (target - a) / (1 - t)
    for s in (2, 10):
        yes = np.ones(1, dtype=bool)
        out = plan_step(FieldNet(field), InferenceConfig(euler_steps=s), np.zeros((1, 1)), np.ones((1, 3), np.float32),
                        ~yes, rng.standard_normal((1, K, 2)).astype(np.float32), yes,
                        rng.standard_normal((1, K, 2)).astype(np.float32), ~yes)
        np.testing.assert_allclose(out, target, rtol=1e-4, atol=1e-5)
    assert warm_start_alpha(10) == 0.9 and warm_start_alpha(10, 0.5) == 0.5


def test_kept_plan_is_shifted_by_one_and_repeats_the_last():
    plan = np.arange(2.0 * K, dtype=np.float32).reshape(1, K, 2)
    yes = np.ones(1, dtype=bool)
    out = plan_step(FieldNet(lambda a, t, cond: a * np.nan), InferenceConfig(), np.zeros((1, 1)),
                    np.zeros((1, 3), np.float32), ~yes, plan, yes, np.zeros_like(plan), yes)
    np.testing.assert_array_equal(out[0, :K - 1], plan[0, 1:])
    np.testing.assert_array_equal(out[0, K - 1], plan[0, K - 1])


def test_guidance_mixes_the_conditioned_and_null_fields():
    # the field returns its condition's first entry: 1 with a message, 0 (the null) without
    field = lambda a, t, cond: np.broadcast_to(cond, a.shape)
    start = np.zeros((2, K, 2), np.float32)
    has = np.array([True, False])
    for w in (0.0, 0.5, 1.0, 2.0):
        out = plan_step(FieldNet(field), InferenceConfig(euler_steps=1, guidance_weight=w), np.zeros((2, 1)),
                        np.ones((2, 3), np.float32), has, start, np.zeros(2, bool), start, np.zeros(2, bool))
        np.testing.assert_allclose(out[0], w)   # (1 - w) * 0 + w * 1
        np.testing.assert_allclose(out[1], 0.0)  # nothing received: the null alone


def test_the_torch_and_numpy_tau_embeddings_agree():
    tau = np.linspace(0, 1, 7, dtype=np.float32)
    np.testing.assert_allclose(tau_embedding(tau, 16), tau_embedding(torch.from_numpy(tau), 16).numpy(), atol=1e-5)


def test_guidance_weights_of_the_torch_field():
    model = tiny_model()
    obs = torch.as_tensor(random_observations(np.random.default_rng(0), 2, 3), dtype=torch.float32)
    with torch.no_grad():
        features, m_bar, _ = model.encode(obs)
        a = torch.randn(2, 3, model.config.horizon, 2)
        tau = torch.full((2, 3), 0.4)
        u_u = model.velocity_field(a, features, tau, None)
        u_c = model.velocity_field(a, features, tau, m_bar)
    assert not torch.allclose(u_u, u_c)  # the condition reaches the field


def test_the_numpy_network_is_the_torch_modules():
    """FastNetwork (inference) against the torch modules it copies its weights from (training):
    features, messages, aggregation, the field and the plan's commands agree to float rounding."""
    from commgen_swarm.model.fast import FastNetwork

    model = tiny_model(3)
    net = FastNetwork(model)
    rng = np.random.default_rng(4)
    obs = random_observations(rng, 2, 5)
    mask = rng.uniform(size=(2, 5, 5)) > 0.3
    with torch.no_grad():
        t_obs = torch.as_tensor(obs, dtype=torch.float32)
        features, m_bar, has = model.encode(t_obs, torch.as_tensor(mask))
        messages = model.communication.messages(features, t_obs)
        plans = torch.randn(2, 5, model.config.horizon, 2)
        tau = torch.full((2, 5), 0.3)
        u = model.velocity_field(plans, features, tau, m_bar)
        units = model.normalizer.denormalize_actions(plans, t_obs[..., 2], t_obs[..., 1])
    f = net.features(obs)
    np.testing.assert_allclose(f, features.numpy(), atol=1e-5)
    np.testing.assert_allclose(net.messages(f, obs), messages.numpy(), atol=1e-5)
    li, ni = np.repeat(np.arange(2), 5), np.tile(np.arange(5), 2)
    received = mask[li, ni] & ~np.eye(5, dtype=bool)[ni]
    mb, h = net.aggregate_all(net.messages(f, obs), li, ni, received)
    np.testing.assert_array_equal(h, has.numpy().reshape(-1))
    np.testing.assert_allclose(mb, m_bar.numpy().reshape(10, -1), atol=1e-5)
    v = net.velocities(plans.numpy().reshape(10, -1, 2), f.reshape(10, -1), np.full(10, 0.3, np.float32),
                       m_bar.numpy().reshape(10, -1))
    np.testing.assert_allclose(v, u.numpy().reshape(10, -1, 2), atol=1e-4)
    np.testing.assert_allclose(net.plans_in_units(plans.numpy(), obs[..., [2, 1]]), units.numpy(), atol=1e-5)


def test_the_one_graph_step_of_alike_rows_equals_the_numpy_step_of_mixed_rows():
    """A batch whose rows differ (some heard a message) runs the field, the guidance mix and the
    Euler step in NumPy; rows all alike run them as one graph: the same rows give the same plans."""
    from commgen_swarm.model.fast import FastNetwork

    net = FastNetwork(tiny_model())
    rng = np.random.default_rng(4)
    m, f = 5, net.feature_mean.shape[0]
    features = rng.standard_normal((m, f)).astype(np.float32)
    m_bar = rng.standard_normal((m, net.null.shape[0])).astype(np.float32)
    noise = rng.standard_normal((m, net.horizon, 2)).astype(np.float32)
    has = np.array([True, True, False, True, False])
    none = np.zeros(m, dtype=bool)
    for steps, w in ((1, 2.0), (3, 2.0), (1, 1.0), (2, 0.0)):
        inference = InferenceConfig(euler_steps=steps, guidance_weight=w)
        mixed = plan_step(net, inference, features, m_bar, has, np.zeros_like(noise), none, noise, none)
        for rows in (np.flatnonzero(has), np.flatnonzero(~has)):
            alike = plan_step(net, inference, features[rows], m_bar[rows], has[rows], np.zeros_like(noise[rows]),
                              none[rows], noise[rows], none[rows])
            np.testing.assert_array_equal(alike, mixed[rows])
