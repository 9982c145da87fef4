"""Training objectives of Section III, one function per term (Eqs. 11, 12, 13, 14, 15), and one
beyond the paper: the plan clearance of the S = 1 decision (:func:`one_step_decision`,
:func:`plan_clearance_loss`; ``TrainConfig.clearance_weight``, 0 in the paper's configuration).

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


def one_step_decision(velocity_field: VelocityField, noise: torch.Tensor, obs_features: torch.Tensor,
                      m_bar: torch.Tensor, has_message: torch.Tensor, guidance_weight: float) -> torch.Tensor:
    """The decision of the S = 1 inference, differentiable: one Euler step of the guided field
    from tau = 0, ``A = eps + (1 - w) u(eps, null) + w u(eps, m_bar)`` where a message was heard
    and ``eps + u(eps, null)`` elsewhere (the no-message refinement), as
    :func:`commgen_swarm.model.fast.plan_step` computes it at run time.

    noise [B, N, K, 2] (already scaled by the sampling temperature); obs_features [B, N, F];
    m_bar [B, N, d_c]; has_message [B, N] bool -> plans [B, N, K, 2] (standardised)."""
    tau = noise.new_zeros(noise.shape[:-2])
    u_null = velocity_field(noise, obs_features, tau, None)
    u_cond = velocity_field(noise, obs_features, tau, m_bar)
    guided = (1.0 - guidance_weight) * u_null + guidance_weight * u_cond
    return noise + torch.where(has_message[..., None, None], guided, u_null)


def silent_decision(velocity_field: VelocityField, noise: torch.Tensor, obs_features: torch.Tensor) -> torch.Tensor:
    """The S = 1 decision of an agent that heard nothing, differentiable: ``eps + u(eps, null)``
    (the no-message refinement of :func:`one_step_decision`). noise [B, N, K, 2]; obs_features
    [B, N, F] -> plans [B, N, K, 2] (standardised)."""
    return noise + velocity_field(noise, obs_features, noise.new_zeros(noise.shape[:-2]), None)


def guidance_distillation_loss(student: VelocityField, teacher: VelocityField, noise: torch.Tensor,
                               obs_features: torch.Tensor, m_bar: torch.Tensor, has_message: torch.Tensor,
                               guidance_weight: float, valid: torch.Tensor,
                               target: torch.Tensor | None = None) -> torch.Tensor:
    """Beyond the paper: the student's S = 1 decision without guidance (one field evaluation a
    row: ``eps + u_s(eps, m_bar)``, or ``eps + u_s(eps, null)`` where nothing was heard) against
    the teacher's with guidance weight w (two: :func:`one_step_decision`), from the same noise.

    noise [B, N, K, 2] (scaled by the sampling temperature); obs_features [B, N, F]; m_bar [B, N,
    d_c]; has_message [B, N] bool; valid [B, N] bool, or float weights (the rows that run the
    policy); target [B, N, K, 2]: the plans to imitate when not the teacher's decision itself
    (e.g. that decision after the safety filter). Gradients reach the student only."""
    if target is None:
        with torch.no_grad():
            target = one_step_decision(teacher, noise, obs_features, m_bar, has_message, guidance_weight)
    null = student.null_embedding.expand_as(m_bar)
    condition = torch.where(has_message[..., None], m_bar, null)
    pred = noise + student(noise, obs_features, noise.new_zeros(noise.shape[:-2]), condition)
    return _masked_mean((pred - target) ** 2, valid[..., None, None])


def plan_clearance_loss(speeds: torch.Tensor, headings: torch.Tensor, pose: torch.Tensor, goals: torch.Tensor,
                        radii: torch.Tensor, learner: torch.Tensor, dt: float, margin: float,
                        wary: torch.Tensor | None = None, wary_weight: float = 1.0,
                        wary_margin: float | None = None, wary_only_after: int | None = None) -> torch.Tensor:
    """Beyond the paper: how deep the plans of the learners cut into the other agents' discs
    when those keep their velocity (the safety filter's test, as a loss on the plan itself).

    speeds, headings [B, N, K] (m/s as executed, i.e. clipped; heading after each step from the
    goal direction); pose
    [B, N, 5] world frame ``[p_x, p_y, heading, v_x, v_y]``; goals [B, N, 2]; radii [B, N];
    learner [B, N] bool (whose plans are judged). Each learner i walks its plan from p_i; every
    other agent j moves on at its velocity; the penalty is ``relu(r_i + r_j + margin - |x_ik -
    y_jk|)^2`` summed over j, averaged over the K steps and the learners.

    ``wary`` [B, N] bool marks partners to keep further from (``TrainConfig.clearance_noncoop_*``:
    the non-cooperative agents, who do keep their velocity): against them the margin is
    ``wary_margin`` (None: ``margin``) and the penalty is multiplied by ``wary_weight``; with
    ``wary_only_after`` = k, the plan's steps after the k-th count against wary partners only (a
    longer look-ahead against those alone: the steps beyond the plan's own K)."""
    goal_dir = torch.atan2(goals[..., 1] - pose[..., 1], goals[..., 0] - pose[..., 0])   # [B, N]
    angle = goal_dir[..., None] + headings                                               # [B, N, K]
    steps = torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1) * (speeds * dt)[..., None]
    own = pose[..., None, :2] + torch.cumsum(steps, dim=-2)                              # [B, N, K, 2]
    k = torch.arange(1, speeds.shape[-1] + 1, device=speeds.device, dtype=speeds.dtype) * dt
    others = pose[..., None, :2] + k[:, None] * pose[..., None, 3:5]                    # [B, N, K, 2]
    gap = (own[:, :, None] - others[:, None]).norm(dim=-1)                              # [B, i, j, K]
    partner_margin = torch.full_like(radii, margin)                                      # [B, N] (j)
    partner_weight = torch.ones_like(radii)
    if wary is not None:
        partner_margin = torch.where(wary, margin if wary_margin is None else wary_margin, partner_margin)
        partner_weight = torch.where(wary, torch.full_like(radii, wary_weight), partner_weight)
    reach = (radii[:, :, None] + radii[:, None, :] + partner_margin[:, None, :])[..., None]
    depth = torch.relu(reach - gap) ** 2 * partner_weight[:, None, :, None]
    if wary is not None and wary_only_after is not None and speeds.shape[-1] > wary_only_after:
        late = torch.arange(speeds.shape[-1], device=speeds.device) >= wary_only_after        # [K']
        depth = depth * ~(late[None, None, None, :] & ~wary[:, None, :, None])
    n = radii.shape[1]
    depth = depth * (~torch.eye(n, dtype=torch.bool, device=radii.device))[None, :, :, None]
    steps = speeds.shape[-1]
    if wary is not None and wary_only_after is not None and steps > wary_only_after:
        steps = wary_only_after  # averaged over the steps every partner counts in: the rest only add
    per_agent = depth.sum(dim=2).sum(dim=-1) / steps                                     # [B, N]
    return _masked_mean(per_agent, learner)


def total_loss(l_cfm: torch.Tensor, l_ufm: torch.Tensor, l_aux: torch.Tensor, l_intent: torch.Tensor,
               lambda_1: float, lambda_2: float) -> torch.Tensor:
    """Eq. (15): ``L_total = L_CFM + lambda_1 L_UFM + lambda_2 L_aux + L_intent``."""
    return l_cfm + lambda_1 * l_ufm + lambda_2 * l_aux + l_intent
