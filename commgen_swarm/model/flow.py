"""Conditional flow matching over action sequences (paper Sections II-F, III-B, III-E).

Time convention, used everywhere in this package: **tau = 0 is noise, tau = 1 is data**.

* linear path (Eq. 9): ``A_tau = tau A + (1 - tau) eps``, with velocity ``A - eps``;
* velocity field (Eq. 10): ``u(A_tau, o_i, tau, c)``, c = aggregated message m_bar_i or the learned
  unconditional embedding (the null symbol);
* guidance: ``u = (1 - w) u_uncond + w u_cond``;
* inference: S Euler steps from noise at the first step (Eq. 16), then a warm start from the
  previous plan shifted by the executed action, corrupted to ``tau = alpha = 1 - 1/S`` (Eq. 17) and
  one Euler step back to tau = 1 (Eq. 18).

Shapes: plans ``A: [..., K, 2]`` (standardised action space), observation features ``[..., F]``,
tau ``[...]``, condition ``[..., d_c]``.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import nn

from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.normalization import FEATURE_DIM


def linear_path(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor):
    """Eq. (9). actions, noise: [..., K, 2]; tau: [...] -> (A_tau [..., K, 2], target velocity
    A - eps [..., K, 2])."""
    t = tau[..., None, None]
    return t * actions + (1.0 - t) * noise, actions - noise


def tau_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of tau in [0, 1]: [...] -> [..., dim]."""
    half = dim // 2
    freqs = torch.exp(torch.arange(half, dtype=tau.dtype, device=tau.device) * (-math.log(1000.0) / max(half - 1, 1)))
    angles = 100.0 * tau[..., None] * freqs  # periods from ~0.06 to ~60 in tau
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class _ResidualBlock(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.fc2(torch.nn.functional.silu(self.fc1(torch.nn.functional.silu(self.norm(x)))))


class VelocityField(nn.Module):
    """u(A_tau, o, tau, c) -> [..., K, 2]. The unconditional embedding ``null_embedding`` [d_c]
    stands in for c when no communication is used (pass ``condition=None``)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.horizon, self.action_dim = config.horizon, config.action_dim
        self.tau_dim = config.tau_embed_dim
        width = config.field_hidden
        in_dim = config.horizon * config.action_dim + FEATURE_DIM + config.tau_embed_dim + config.comm_dim
        self.null_embedding = nn.Parameter(torch.randn(config.comm_dim) * 0.1)
        self.input = nn.Linear(in_dim, width)
        self.blocks = nn.ModuleList(_ResidualBlock(width) for _ in range(config.field_layers))
        self.output = nn.Sequential(nn.LayerNorm(width), nn.SiLU(), nn.Linear(width, config.horizon * config.action_dim))

    def forward(self, actions: torch.Tensor, obs_features: torch.Tensor, tau: torch.Tensor,
                condition: torch.Tensor | None) -> torch.Tensor:
        """actions [..., K, 2], obs_features [..., F], tau [...], condition [..., d_c] or None."""
        lead = actions.shape[:-2]
        if condition is None:
            condition = self.null_embedding.expand(*lead, -1)
        x = torch.cat(
            [actions.reshape(*lead, -1), obs_features, tau_embedding(tau, self.tau_dim), condition], dim=-1
        )
        h = self.input(x)
        for block in self.blocks:
            h = block(h)
        return self.output(h).reshape(*lead, self.horizon, self.action_dim)


def guided_velocity(u_uncond: torch.Tensor, u_cond: torch.Tensor, guidance_weight: float) -> torch.Tensor:
    """u = (1 - w) u_uncond + w u_cond."""
    return (1.0 - guidance_weight) * u_uncond + guidance_weight * u_cond


Field = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""A velocity field closed over its conditioning: (A [..., K, 2], tau [...]) -> [..., K, 2]."""


def euler_integrate(field: Field, start: torch.Tensor, steps: int, tau_start: float = 0.0,
                    tau_end: float = 1.0) -> torch.Tensor:
    """Explicit Euler (Eq. 16): ``A <- A + dt u(A, tau)``, ``tau <- tau + dt`` with
    ``dt = (tau_end - tau_start) / steps``. start: [..., K, 2] -> [..., K, 2]."""
    a = start
    dt = (tau_end - tau_start) / steps
    for s in range(steps):
        tau = torch.full(a.shape[:-2], tau_start + s * dt, dtype=a.dtype, device=a.device)
        a = a + dt * field(a, tau)
    return a


def warm_start(previous_plan: torch.Tensor) -> torch.Tensor:
    """Shift the previous plan by the executed first action: [a2, ..., aK, aK]. [..., K, 2]."""
    return torch.cat([previous_plan[..., 1:, :], previous_plan[..., -1:, :]], dim=-2)


def warm_start_alpha(euler_steps: int, override: float | None = None) -> float:
    """alpha = 1 - 1/S (Eq. 17), or ``override`` (InferenceConfig.warm_start_tau, beyond the paper)."""
    return float(override) if override is not None else 1.0 - 1.0 / euler_steps


def corrupt(plan: torch.Tensor, noise: torch.Tensor, alpha: float) -> torch.Tensor:
    """Eq. (17): ``alpha A + (1 - alpha) eps`` (the linear path at tau = alpha)."""
    return alpha * plan + (1.0 - alpha) * noise


def refine_step(field: Field, corrupted: torch.Tensor, alpha: float) -> torch.Tensor:
    """Eq. (18): one Euler step from tau = alpha to 1: ``A + (1 - alpha) u(A, alpha)``."""
    tau = torch.full(corrupted.shape[:-2], alpha, dtype=corrupted.dtype, device=corrupted.device)
    return corrupted + (1.0 - alpha) * field(corrupted, tau)
