"""The whole network of Section III: normaliser, communication module, velocity field, teacher,
decoder. Only the first three are used at execution time."""

from __future__ import annotations

import torch
from torch import nn

from commgen_swarm.model.communication import CommunicationModule
from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.flow import VelocityField
from commgen_swarm.model.normalization import Normalizer
from commgen_swarm.model.teacher import IntentDecoder, PrivilegedTeacher


class CommGenModel(nn.Module):
    """Parameters of the communication-conditioned flow-matching policy and its teacher."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        self.normalizer = Normalizer(self.config.global_ref_dim, self.config.action_dim, self.config.action_space)
        self.communication = CommunicationModule(self.config)
        self.velocity_field = VelocityField(self.config)
        self.teacher = PrivilegedTeacher(self.config)
        self.decoder = IntentDecoder(self.config)

    def encode(self, obs: torch.Tensor, comm_mask: torch.Tensor | None = None):
        """obs: [B, N, 8] raw; comm_mask [B, N, N] bool or None (all links) ->
        (features [B, N, F], m_bar [B, N, d_c], has_message [B, N])."""
        features = self.normalizer.observations(obs)
        m_bar, has_message = self.communication(features, obs, comm_mask)
        return features, m_bar, has_message

    def execution_parameters(self) -> list[nn.Parameter]:
        """What a deployed agent needs (no teacher, no decoder)."""
        return [*self.communication.parameters(), *self.velocity_field.parameters()]
