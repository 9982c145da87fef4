"""Training objectives of Section III, one function per term (Eqs. 11, 12, 13, 14, 15).

Shapes: scenes B, agents N, horizon K. ``valid`` masks are float/bool, broadcastable to the
per-element errors; every loss is the mean squared error over the valid elements.
"""

from __future__ import annotations

import torch

from commgen_swarm.model.flow import VelocityField, linear_path
from commgen_swarm.model.teacher import IntentDecoder


def _masked_mean(sq_err: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    valid = valid.to(sq_err.dtype).expand_as(sq_err)
    return (sq_err * valid).sum() / valid.sum().clamp(min=1.0)


def conditional_flow_matching_loss(
    velocity_field: VelocityField, actions: torch.Tensor, obs_features: torch.Tensor,
    m_bar: torch.Tensor, valid: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor,
) -> torch.Tensor:
    """Eq. (11): ``L_CFM = E ||u(A_tau, o_i, tau, m_bar_i) - (A_i - eps)||^2``.

    actions, noise: [B, N, K, 2] (standardised); obs_features [B, N, F]; m_bar [B, N, d_c];
    valid [B, N, K, 1] or [B, N, 1, 1]; tau [B, N]. Gradients reach the velocity field and,
    through m_bar, the communication module.
    """
    a_tau, target = linear_path(actions, noise, tau)
    pred = velocity_field(a_tau, obs_features, tau, m_bar)
    return _masked_mean((pred - target) ** 2, valid)


def unconditional_flow_matching_loss(
    velocity_field: VelocityField, actions: torch.Tensor, obs_features: torch.Tensor,
    valid: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor,
) -> torch.Tensor:
    """Eq. (12): ``L_UFM = E ||u(A_tau, o_i, tau, null) - (A_i - eps)||^2``.

    Same shapes as :func:`conditional_flow_matching_loss`, conditioned on the learned null
    embedding. It never sees a message, so no gradient reaches the communication module.
    """
    a_tau, target = linear_path(actions, noise, tau)
    pred = velocity_field(a_tau, obs_features, tau, None)
    return _masked_mean((pred - target) ** 2, valid)


def intent_loss(decoder: IntentDecoder, h: torch.Tensor, next_features: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:
    """Eq. (13): ``L_intent = E ||D(h_i) - o_i^(t+1)||^2``.

    h: [B, N, d_c] teacher intents; next_features: [B, N, F] standardised next observation;
    valid [B, N, 1]. Gradients reach the teacher T and the decoder D.
    """
    return _masked_mean((decoder(h) - next_features) ** 2, valid)


def distillation_loss(decoder: IntentDecoder, m_bar: torch.Tensor, next_features: torch.Tensor,
                      valid: torch.Tensor) -> torch.Tensor:
    """Eq. (14): ``L_aux = E ||D(m_bar_i) - o_i^(t+1)||^2`` with D frozen.

    m_bar: [B, N, d_c]; next_features [B, N, F]; valid [B, N, 1]. Gradients reach the
    communication module only; the decoder is a fixed projection here (its parameters are
    detached), so the messages are pulled towards the teacher's target space and not vice versa.
    """
    return _masked_mean((decoder.frozen(m_bar) - next_features) ** 2, valid)


def total_loss(l_cfm: torch.Tensor, l_ufm: torch.Tensor, l_aux: torch.Tensor, l_intent: torch.Tensor,
               lambda_1: float, lambda_2: float) -> torch.Tensor:
    """Eq. (15): ``L_total = L_CFM + lambda_1 L_UFM + lambda_2 L_aux + L_intent``."""
    return l_cfm + lambda_1 * l_ufm + lambda_2 * l_aux + l_intent
