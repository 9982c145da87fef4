"""Observation and action normalisation, kept inside the model so a checkpoint is self-contained.

Observations: the raw 8 numbers ``[d_goal, phi, v_pref, r, p_par, p_perp, v_par, v_perp]`` become
``FEATURE_DIM`` features (phi as cos/sin so the wrap at +-pi is continuous, plus the neighbour's
centre distance), then are standardised with statistics of the training data.

Actions: ``[speed, heading change]`` -> ``[speed / v_pref, heading change]`` (the agent's own
speed limit makes speed scale-free), then standardised per dimension. The flow lives in that
standardised space (tau=0 noise N(0, I), tau=1 data); :meth:`Normalizer.denormalize_actions`
maps back, and the policy clips to the agent model's limits afterwards.
"""

from __future__ import annotations

import torch
from torch import nn

FEATURE_DIM = 11


def featurize_observation(obs: torch.Tensor) -> torch.Tensor:
    """obs: [..., 8] raw local observation -> [..., 11] features (before standardisation)
    ``[d_goal, min(d_goal, 2), cos phi, sin phi, v_pref, r, p_par, p_perp, |p|, v_par, v_perp]``."""
    d_goal, phi, v_pref, radius = obs[..., 0], obs[..., 1], obs[..., 2], obs[..., 3]
    p_par, p_perp, v_par, v_perp = obs[..., 4], obs[..., 5], obs[..., 6], obs[..., 7]
    dist = torch.sqrt(p_par**2 + p_perp**2)
    return torch.stack(
        [d_goal, d_goal.clamp(max=2.0), torch.cos(phi), torch.sin(phi), v_pref, radius,
         p_par, p_perp, dist, v_par, v_perp],
        dim=-1,
    )


class Normalizer(nn.Module):
    """Standardisation buffers (saved in the checkpoint). Fit once with :meth:`fit`."""

    def __init__(self, global_ref_dim: int = 4, action_dim: int = 2) -> None:
        super().__init__()
        self.register_buffer("feature_mean", torch.zeros(FEATURE_DIM))
        self.register_buffer("feature_std", torch.ones(FEATURE_DIM))
        self.register_buffer("global_ref_mean", torch.zeros(global_ref_dim))
        self.register_buffer("global_ref_std", torch.ones(global_ref_dim))
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))

    @torch.no_grad()
    def fit(self, obs: torch.Tensor, global_ref: torch.Tensor, actions: torch.Tensor,
            pref_speed: torch.Tensor) -> None:
        """obs: [M, 8], global_ref: [M, 4], actions: [M', 2] executed actions with their agents'
        pref_speed [M'] (valid entries only)."""
        feats = featurize_observation(obs)
        self.feature_mean.copy_(feats.mean(0))
        self.feature_std.copy_(feats.std(0).clamp(min=1e-3))
        self.global_ref_mean.copy_(global_ref.mean(0))
        self.global_ref_std.copy_(global_ref.std(0).clamp(min=1e-3))
        scaled = self._scale_actions(actions, pref_speed)
        self.action_mean.copy_(scaled.mean(0))
        self.action_std.copy_(scaled.std(0).clamp(min=1e-3))

    def observations(self, obs: torch.Tensor) -> torch.Tensor:
        """[..., 8] raw -> [..., 11] standardised features."""
        return (featurize_observation(obs) - self.feature_mean) / self.feature_std

    def global_reference(self, global_ref: torch.Tensor) -> torch.Tensor:
        """[..., 4] -> [..., 4] standardised."""
        return (global_ref - self.global_ref_mean) / self.global_ref_std

    @staticmethod
    def _scale_actions(actions: torch.Tensor, pref_speed: torch.Tensor) -> torch.Tensor:
        return torch.stack([actions[..., 0] / pref_speed, actions[..., 1]], dim=-1)

    def normalize_actions(self, actions: torch.Tensor, pref_speed: torch.Tensor) -> torch.Tensor:
        """actions: [..., K, 2] physical, pref_speed: [...] -> [..., K, 2] standardised."""
        scaled = self._scale_actions(actions, pref_speed[..., None])
        return (scaled - self.action_mean) / self.action_std

    def denormalize_actions(self, actions: torch.Tensor, pref_speed: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize_actions` (no clipping): [..., K, 2], pref_speed [...]."""
        scaled = actions * self.action_std + self.action_mean
        return torch.stack([scaled[..., 0] * pref_speed[..., None], scaled[..., 1]], dim=-1)
