"""Communication and message passing (paper Section III-A, Eqs. 5-8).

Shapes: B episodes (scenes), N agents, d_m message size, d_c token size.

* message encoder      ``m_i = M(o_i)``                      obs features [B, N, F] -> [B, N, d_m]
* interaction encoder  ``z_ij = I(m_i, m_j)``                -> [B, N, N, d_c] (i receives from j)
* compatibility        ``alpha_ij = alpha(m_i, m_j)``        -> [B, N, N]
* aggregation          ``w_ij = softmax_j(alpha_ij)`` over the peers i actually received (self
  masked), ``m_bar_i = sum_j w_ij z_ij``                      -> [B, N, d_c]

An agent that received no message gets ``m_bar_i = 0`` and ``has_message_i = False``; the policy
then uses the unconditional embedding (the paper's null symbol) instead of ``m_bar_i``: receiving
nothing is treated exactly as acting independently. All modules are shared across agents and
pairs, so the aggregate is permutation-equivariant and works for any N.
"""

from __future__ import annotations

import torch
from torch import nn

from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.normalization import FEATURE_DIM


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class MessageEncoder(nn.Module):
    """M: standardised local observation features [..., F] -> message m [..., d_m]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        h = config.comm_hidden
        self.net = mlp([FEATURE_DIM, h, h, config.message_dim])

    def forward(self, obs_features: torch.Tensor) -> torch.Tensor:
        return self.net(obs_features)


class InteractionEncoder(nn.Module):
    """I and alpha: ordered pair (m_i, m_j) -> token z_ij [..., d_c] and score alpha_ij [...]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        h, d = config.comm_hidden, config.message_dim
        self.interaction = mlp([2 * d, h, h, config.comm_dim])
        self.compatibility = mlp([2 * d, h, 1])

    def forward(self, m_i: torch.Tensor, m_j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """m_i, m_j: [..., d_m] (broadcastable) -> (z [..., d_c], alpha [...])."""
        m_i, m_j = torch.broadcast_tensors(m_i, m_j)
        pair = torch.cat([m_i, m_j], dim=-1)
        return self.interaction(pair), self.compatibility(pair)[..., 0]


def aggregate_messages(
    z: torch.Tensor, alpha: torch.Tensor, received: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Masked softmax aggregation (Eqs. 7-8).

    z: [..., N_peers, d_c] tokens z_ij; alpha: [..., N_peers] scores; received: [..., N_peers] bool,
    True where the message of peer j reached i (the caller masks self). Returns
    (m_bar [..., d_c], has_message [...] bool); m_bar is 0 where nothing was received.
    """
    any_received = received.any(dim=-1)
    scores = alpha.masked_fill(~received, float("-inf"))
    # rows with nothing received would be all -inf -> NaN; give them a dummy finite row
    scores = torch.where(any_received[..., None], scores, torch.zeros_like(scores))
    weights = torch.softmax(scores, dim=-1) * received
    m_bar = (weights[..., None] * z).sum(dim=-2)
    return m_bar, any_received


class CommunicationModule(nn.Module):
    """M, I and alpha together: the only part of the decentralised policy that sees peers."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.message_encoder = MessageEncoder(config)
        self.interaction_encoder = InteractionEncoder(config)

    def messages(self, obs_features: torch.Tensor) -> torch.Tensor:
        """[..., N, F] -> [..., N, d_m]."""
        return self.message_encoder(obs_features)

    def aggregate(self, messages: torch.Tensor, comm_mask: torch.Tensor | None = None):
        """messages: [B, N, d_m]; comm_mask: [B, N, N] bool (i receives j), None = everyone hears
        everyone. The diagonal is ignored. Returns (m_bar [B, N, d_c], has_message [B, N])."""
        b, n, _ = messages.shape
        eye = torch.eye(n, dtype=torch.bool, device=messages.device)
        received = ~eye.expand(b, n, n)
        if comm_mask is not None:
            received = received & comm_mask.to(torch.bool)
        z, alpha = self.interaction_encoder(messages[:, :, None, :], messages[:, None, :, :])
        return aggregate_messages(z, alpha, received)

    def aggregate_received(self, own_message: torch.Tensor, received: torch.Tensor):
        """Per-agent form: own_message [d_m], received [k, d_m] (k >= 0) ->
        (m_bar [d_c], has_message bool tensor [])."""
        k = received.shape[0]
        z, alpha = self.interaction_encoder(own_message.expand(k, -1), received)
        return aggregate_messages(z, alpha, torch.ones(k, dtype=torch.bool))

    def forward(self, obs_features: torch.Tensor, comm_mask: torch.Tensor | None = None):
        """obs_features [B, N, F] -> (m_bar [B, N, d_c], has_message [B, N])."""
        return self.aggregate(self.messages(obs_features), comm_mask)
