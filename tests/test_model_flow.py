import math

import numpy as np
import torch

from _commgen_fixtures import random_observations, tiny_model
from commgen_swarm.model.flow import (
    corrupt,
    euler_integrate,
    guided_velocity,
    linear_path,
    refine_step,
    warm_start,
    warm_start_alpha,
)


def test_linear_path_convention():
    a, eps = torch.randn(3, 4, 2), torch.randn(3, 4, 2)
    x0, v = linear_path(a, eps, torch.zeros(3))
    x1, _ = linear_path(a, eps, torch.ones(3))
    torch.testing.assert_close(x0, eps)  # tau = 0 is noise
    torch.testing.assert_close(x1, a)    # tau = 1 is data
    torch.testing.assert_close(v, a - eps)


def test_euler_against_analytic_fields():
    start = torch.randn(2, 4, 2)
    # constant field: Euler is exact
    c = torch.randn(4, 2)
    torch.testing.assert_close(euler_integrate(lambda a, t: c.expand_as(a), start, 7), start + c)
    # u = -A: Euler gives (1 - 1/S)^S A0, converging to exp(-1) A0
    for s in (1, 5, 50):
        out = euler_integrate(lambda a, t: -a, start, s)
        torch.testing.assert_close(out, start * (1 - 1 / s) ** s)
    out = euler_integrate(lambda a, t: -a, start, 2000)
    torch.testing.assert_close(out, start * math.exp(-1), atol=1e-3, rtol=1e-3)
    # time-dependent u = 2 tau: integral over [0, 1] is 1; Euler (left rule) gives 1 - 1/S
    out = euler_integrate(lambda a, t: 2 * t[..., None, None].expand_as(a), torch.zeros(1, 4, 2), 10)
    torch.testing.assert_close(out, torch.full((1, 4, 2), 0.9))


def test_optimal_field_recovers_target_in_one_warm_step():
    # for a single data point A*, the marginal field is (A* - A) / (1 - tau): one step from any tau lands on A*
    target = torch.randn(1, 4, 2)
    field = lambda a, t: (target - a) / (1 - t[..., None, None])
    for s in (2, 10):
        alpha = warm_start_alpha(s)
        start = corrupt(torch.randn(1, 4, 2), torch.randn(1, 4, 2), alpha)
        torch.testing.assert_close(refine_step(field, start, alpha), target)


def test_warm_start_shifts_by_one_and_repeats_the_last():
    plan = torch.arange(16.0).reshape(1, 8, 2)
    shifted = warm_start(plan)
    torch.testing.assert_close(shifted[0, :7], plan[0, 1:])
    torch.testing.assert_close(shifted[0, 7], plan[0, 7])
    assert warm_start_alpha(10) == 0.9


def test_guidance_weights():
    model = tiny_model()
    obs = torch.as_tensor(random_observations(np.random.default_rng(0), 2, 3), dtype=torch.float32)
    with torch.no_grad():
        features, m_bar, _ = model.encode(obs)
        a = torch.randn(2, 3, model.config.horizon, 2)
        tau = torch.full((2, 3), 0.4)
        u_u = model.velocity_field(a, features, tau, None)
        u_c = model.velocity_field(a, features, tau, m_bar)
    assert not torch.allclose(u_u, u_c)
    torch.testing.assert_close(guided_velocity(u_u, u_c, 0.0), u_u)
    torch.testing.assert_close(guided_velocity(u_u, u_c, 1.0), u_c)
    torch.testing.assert_close(guided_velocity(u_u, u_c, 2.0), 2 * u_c - u_u)
