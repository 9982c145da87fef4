"""Conditional flow matching over action sequences (paper Sections II-F, III-B, III-E).

Time convention, used everywhere in this package: **tau = 0 is noise, tau = 1 is data**.

* linear path (Eq. 9): ``A_tau = tau A + (1 - tau) eps``, with velocity ``A - eps``;
* velocity field (Eq. 10): ``u(A_tau, o_i, tau, c)``, c = aggregated message m_bar_i or the learned
  unconditional embedding (the null symbol);
* guidance: ``u = (1 - w) u_uncond + w u_cond``;
* inference: S Euler steps from noise at the first step (Eq. 16), then a warm start from the
  previous plan shifted by the executed action, corrupted to ``tau = alpha = 1 - 1/S`` (Eq. 17) and
  one Euler step back to tau = 1 (Eq. 18) -- run by :func:`commgen_swarm.model.fast.plan_step`,
  the one receding-horizon step of every form of the policy.

Shapes: plans ``A: [..., K, 2]`` (standardised action space), observation features ``[..., F]``,
tau ``[...]``, condition ``[..., d_c]``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from commgen_swarm.model.arrays import ops_of
from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.normalization import FEATURE_DIM


def linear_path(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor):
    """Eq. (9). actions, noise: [..., K, 2]; tau: [...] -> (A_tau [..., K, 2], target velocity
    A - eps [..., K, 2])."""
    t = tau[..., None, None]
    return t * actions + (1.0 - t) * noise, actions - noise


def tau_frequencies(dim: int, like):
    """The tau embedding's dim // 2 frequencies, in ``like``'s backend and dtype: [dim // 2]."""
    xp, half = ops_of(like), dim // 2
    return xp.exp(xp.arange(half, like) * (-math.log(1000.0) / max(half - 1, 1)))


def tau_embedding(tau, dim: int, freqs=None):
    """Sinusoidal embedding of tau in [0, 1]: [...] -> [..., dim] (NumPy or torch, as tau).
    freqs: :func:`tau_frequencies` of tau's backend, if already computed."""
    xp = ops_of(tau)
    if freqs is None:
        freqs = tau_frequencies(dim, tau)
    angles = 100.0 * tau[..., None] * freqs  # periods from ~0.06 to ~60 in tau
    return xp.concat([xp.sin(angles), xp.cos(angles)])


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


def warm_start_alpha(euler_steps: int, override: float | None = None) -> float:
    """alpha = 1 - 1/S (Eq. 17), or ``override`` (InferenceConfig.warm_start_tau, beyond the paper)."""
    return float(override) if override is not None else 1.0 - 1.0 / euler_steps
