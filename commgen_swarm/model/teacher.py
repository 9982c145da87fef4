"""Privileged teacher and decoder (paper Section III-C, Eqs. 12-14).

``h = T({(o_i, g_i)}_i)``: a transformer over the agents of a scene, reading each agent's local
observation features and its privileged global reference g_i (world-frame position and goal),
available only in training. ``D(h_i)`` predicts the agent's next observation o_i^(t+1) (standardised
features), which defines L_intent; the same decoder applied to m_bar_i defines L_aux.

Shapes: obs features [B, N, F], global_ref [B, N, 4], present [B, N] -> h [B, N, d_c];
decoder [..., d_c] -> [..., F].
"""

from __future__ import annotations

import torch
from torch import nn

from commgen_swarm.model.communication import mlp
from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.normalization import FEATURE_DIM


class PrivilegedTeacher(nn.Module):
    """T_phi: set transformer (no positional encoding: agents are an unordered set)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d = config.teacher_dim
        self.embed = nn.Linear(FEATURE_DIM + config.global_ref_dim, d)
        layer = nn.TransformerEncoderLayer(
            d_model=d, nhead=config.teacher_heads, dim_feedforward=2 * d, dropout=0.0,
            batch_first=True, norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers=config.teacher_layers, enable_nested_tensor=False)
        self.head = nn.Linear(d, config.comm_dim)

    def forward(self, obs_features: torch.Tensor, global_ref: torch.Tensor,
                present: torch.Tensor | None = None) -> torch.Tensor:
        x = self.embed(torch.cat([obs_features, global_ref], dim=-1))
        pad = None if present is None else ~present
        return self.head(self.encoder(x, src_key_padding_mask=pad))


class IntentDecoder(nn.Module):
    """D_psi: latent intent [..., d_c] -> predicted next observation features [..., F]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.net = mlp([config.comm_dim, config.decoder_hidden, config.decoder_hidden, FEATURE_DIM])

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        return self.net(latent)

    def frozen(self, latent: torch.Tensor) -> torch.Tensor:
        """The decoder with its parameters detached: gradients reach ``latent`` only (L_aux)."""
        params = {k: v.detach() for k, v in self.named_parameters()}
        return torch.func.functional_call(self, params, (latent,))
