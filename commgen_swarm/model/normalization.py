"""Observation and action normalisation, kept inside the model so a checkpoint is self-contained.

Observations: the raw 8 numbers ``[d_goal, phi, v_pref, r, p_par, p_perp, v_par, v_perp]`` become
``FEATURE_DIM`` features (phi as cos/sin so the wrap at +-pi is continuous, plus the neighbour's
centre distance), then are standardised with statistics of the training data.

Actions (``ModelConfig.action_space``): by default (``"plan"``, beyond the paper) a plan of K
commands ``[speed, heading change]`` is learned in *plan space*
``[speed / v_pref, psi_k]``, where ``psi_k = phi + dtheta_1 + ... + dtheta_k`` is the heading the
agent will have after k steps, measured from its current goal direction (the ego frame's x-axis).
Speed over v_pref makes speed scale-free; psi makes "head for the goal" the zero of the heading
channel, so an imprecise plan does not integrate into a heading drift, and it is the quantity the
expert actually chooses (SA-CADRL outputs an absolute heading). Both channels are standardised.
The flow lives in that standardised space (tau=0 noise N(0, I), tau=1 data);
:meth:`Normalizer.denormalize_actions` maps back to ``[speed, heading change]`` and the policy
clips to the agent model's limits afterwards.

``"raw"`` is the paper's action space to the letter (Sec. II-C): the flow lives in the commands
themselves, ``[speed (m/s), heading change (rad/step)]``, neither scaled nor standardised
(``action_mean`` 0, ``action_std`` 1), so the noise N(0, I) is wide against one step's command.
That width decides how much the warm start of Eqs. 17-18 keeps of the previous plan
(docs/POLICY.md).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from commgen_swarm.model.arrays import ops_of

ACTION_SPACES = ("plan", "raw")

FEATURE_DIM = 11


def featurize_observation(obs):
    """obs: [..., 8] raw local observation (NumPy array, torch tensor, or a list of 8 floats) ->
    [..., 11] features (before standardisation), same backend and dtype
    ``[d_goal, min(d_goal, 2), cos phi, sin phi, v_pref, r, p_par, p_perp, |p|, v_par, v_perp]``."""
    xp = ops_of(obs)
    d_goal, phi, v_pref, radius, p_par, p_perp, v_par, v_perp = xp.columns(obs)[:8]  # (a pose may follow)
    dist = xp.sqrt(p_par * p_par + p_perp * p_perp)
    return xp.stack([d_goal, xp.at_most(d_goal, 2.0), xp.cos(phi), xp.sin(phi), v_pref, radius,
                     p_par, p_perp, dist, v_par, v_perp])


def denormalize_plan(plan, action_mean, action_std, pref_speed, phi, raw: bool = False):
    """Standardised plans [..., K, 2] -> [..., K, 2] ``[speed, heading change]`` (no clipping),
    heading changes wrapped to [-pi, pi); pref_speed, phi (the observation's heading from the
    goal direction): [...]. NumPy arrays or torch tensors (NumPy: float64 out for float64
    pref_speed and phi). ``raw`` (the ``"raw"`` action space): the plan is the commands already,
    returned as they are (in pref_speed's dtype)."""
    xp = ops_of(plan)
    scaled = plan * action_std + action_mean
    if raw:
        zero = 0 * pref_speed[..., None]  # the references' dtype and batch shape, as the plan branch gives
        return xp.stack([scaled[..., 0] + zero, scaled[..., 1] + zero])
    psi = scaled[..., 1]
    previous = xp.concat([phi[..., None], psi[..., :-1]])
    dtheta = xp.remainder(psi - previous + math.pi, 2 * math.pi) - math.pi
    return xp.stack([scaled[..., 0] * pref_speed[..., None], dtheta])


class Normalizer(nn.Module):
    """Standardisation buffers (saved in the checkpoint). Fit once with :meth:`fit`."""

    def __init__(self, global_ref_dim: int = 4, action_dim: int = 2, action_space: str = "plan") -> None:
        super().__init__()
        if action_space not in ACTION_SPACES:
            raise ValueError(f"action_space must be one of {ACTION_SPACES}, got {action_space!r}")
        self.raw = action_space == "raw"
        self.register_buffer("feature_mean", torch.zeros(FEATURE_DIM))
        self.register_buffer("feature_std", torch.ones(FEATURE_DIM))
        self.register_buffer("global_ref_mean", torch.zeros(global_ref_dim))
        self.register_buffer("global_ref_std", torch.ones(global_ref_dim))
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))

    @torch.no_grad()
    def fit(self, obs: torch.Tensor, global_ref: torch.Tensor, actions: torch.Tensor,
            action_mask: torch.Tensor) -> None:
        """obs: [M, 8], global_ref: [M, 4], actions: [M, K, 2] executed action chunks with
        action_mask [M, K] (statistics over the valid entries)."""
        feats = featurize_observation(obs)
        self.feature_mean.copy_(feats.mean(0))
        self.feature_std.copy_(feats.std(0).clamp(min=1e-2))
        self.global_ref_mean.copy_(global_ref.mean(0))
        self.global_ref_std.copy_(global_ref.std(0).clamp(min=1e-3))
        if self.raw:  # the paper's commands as they are: nothing to fit
            return
        scaled = self._scale_actions(actions, obs[:, 2], obs[:, 1])[action_mask]
        self.action_mean.copy_(scaled.mean(0))
        # floors (0.2 of v_pref, 0.1 rad): a near-constant dimension (straight driving) must not
        # turn rare large values (the first turn, the stop after arrival) into 50-sigma outliers
        self.action_std.copy_(torch.maximum(scaled.std(0), torch.tensor([0.2, 0.1], device=scaled.device)))

    def observations(self, obs: torch.Tensor) -> torch.Tensor:
        """[..., 8] raw -> [..., 11] standardised features."""
        return (featurize_observation(obs) - self.feature_mean) / self.feature_std

    def global_reference(self, global_ref: torch.Tensor) -> torch.Tensor:
        """[..., 4] -> [..., 4] standardised."""
        return (global_ref - self.global_ref_mean) / self.global_ref_std

    @staticmethod
    def _scale_actions(actions: torch.Tensor, pref_speed: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """[..., K, 2] [speed, dtheta] -> [..., K, 2] [speed / v_pref, psi]; pref_speed, phi: [...]."""
        psi = phi[..., None] + torch.cumsum(actions[..., 1], dim=-1)
        return torch.stack([actions[..., 0] / pref_speed[..., None], psi], dim=-1)

    def normalize_actions(self, actions: torch.Tensor, pref_speed: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """actions: [..., K, 2] physical [speed, heading change]; pref_speed, phi (the observation's
        heading from the goal direction): [...] -> [..., K, 2] standardised plan space."""
        if self.raw:
            return actions.clone()
        return (self._scale_actions(actions, pref_speed, phi) - self.action_mean) / self.action_std

    def speeds_and_headings(self, plan: torch.Tensor, pref_speed: torch.Tensor, phi: torch.Tensor):
        """A standardised plan [..., K, 2] -> (speeds [..., K] in m/s, psi [..., K]: the heading
        after each step measured from the current goal direction, unwrapped); pref_speed, phi
        [...]. Differentiable (the plan-clearance loss walks the plan with it)."""
        if self.raw:
            return plan[..., 0], phi[..., None] + torch.cumsum(plan[..., 1], dim=-1)
        scaled = plan * self.action_std + self.action_mean
        return scaled[..., 0] * pref_speed[..., None], scaled[..., 1]

    def denormalize_actions(self, plan: torch.Tensor, pref_speed: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize_actions` (no clipping): plan [..., K, 2]; pref_speed, phi [...]
        -> [..., K, 2] [speed, heading change], heading changes wrapped to [-pi, pi)."""
        return denormalize_plan(plan, self.action_mean, self.action_std, pref_speed, phi, self.raw)
