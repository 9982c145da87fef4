"""Behavioural-cloning baselines of Table I, as networks and as harness policies.

All three regress the expert's next K actions ``A: [K, 2]`` (speed, heading change) from the
same 4-agent demonstrations as the proposed method, with the same normalisation
(:class:`commgen_swarm.model.normalization.Normalizer`: observation features standardised, chunks
in its standardised plan space ``[v / v_pref, heading from the goal direction]``), and execute
receding-horizon: the first action of the chunk is executed and the chunk is predicted again at
the next step.

* ``decentralized`` -- local observation only: ``A_i = f(o_i)``. Features [B, N, F] -> [B, N, K, 2].
* ``attention`` -- decentralized with graph-attention communication (Velickovic et al., 2017):
  ``m_j = M(o_j)``, per head ``e_ij = LeakyReLU(a^T [W m_i || W m_j])``, ``w_ij = softmax_j(e_ij)``
  over the peers i received, ``h_i = ELU(sum_j w_ij W m_j)`` (heads concatenated), then
  ``A_i = f(o_i, h_i, has_message_i)``. A deterministic regressor: no flow, no guidance, no teacher.
  With ``pair_geometry`` (off by default, the paper's baseline) each pair also gets the proposed
  model's 13 hand-made pair features ``g_ij`` (:func:`commgen_swarm.model.communication.pair_geometry`
  of the two raw observations): ``e_ij += a_g^T W_g g_ij`` and the value is ``W m_j + W_g g_ij``, so
  the baseline sees the same inputs as the proposed model with ``pair_geometry: true``.
* ``centralized`` -- one network reads all four agents' observations concatenated (each in its
  own ego frame, in the scene's agent order; there is no shared global frame) and outputs all four
  agents' chunks: [B, 4, F] -> [B, 4, K, 2]. Defined for exactly ``num_agents`` agents, so it is
  evaluated at the training scale only (paper: "--" at 8 agents); other N raise ``ValueError``.

A checkpoint is a folder ``config.json`` (the :class:`BCConfig` and metadata) + ``model.safetensors``
(weights and normaliser buffers); nothing is pickled.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from safetensors.torch import load_file, save_file
from torch import nn

from commgen_swarm.agent_model import ACTION_DIM, AgentLimits
from commgen_swarm.model.communication import PAIR_FEATURE_DIM, aggregate_messages, mlp, pair_geometry
from commgen_swarm.model.normalization import FEATURE_DIM, Normalizer
from commgen_swarm.observation import GLOBAL_REF_DIM, local_observations
from commgen_swarm.simulator import SimConfig, WorldState

BC_CHECKPOINT_FORMAT = "commgen-swarm/bc-policy/v1"
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
BC_KINDS = ("decentralized", "attention", "centralized")
POLICY_NAME = {"decentralized": "bc", "attention": "bc_attention", "centralized": "bc_centralized"}


class BCConfig(BaseModel):
    """Network of one BC baseline (saved in the checkpoint's ``config.json``)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["decentralized", "attention", "centralized"] = "decentralized"
    horizon: int = Field(8, gt=0, description="K, actions per predicted chunk A: [K, 2]")
    hidden: int = Field(256, gt=0, description="hidden width of the action head")
    layers: int = Field(3, ge=1, description="hidden layers of the action head")
    message_dim: int = Field(32, gt=0, description="attention: message m_j = M(o_j)")
    attention_dim: int = Field(32, gt=0, description="attention: per-head width of W m_j")
    attention_heads: int = Field(2, ge=1, description="attention: heads, concatenated")
    comm_hidden: int = Field(128, gt=0, description="attention: hidden width of M")
    pair_geometry: bool = Field(False, description="attention: scores and values also see the pair's 13 "
                                "geometry features, as the proposed model's I and alpha do")
    num_agents: int = Field(4, ge=1, description="centralized: the one agent count it is defined for")


def check_agent_count(config: BCConfig, n: int) -> None:
    """Centralized BC concatenates exactly ``num_agents`` observations; refuse any other N."""
    if config.kind == "centralized" and n != config.num_agents:
        raise ValueError(
            f"centralized BC is defined for exactly {config.num_agents} agents (it concatenates all "
            f"agents' observations into one input of fixed size), got N={n}; evaluate it at "
            f"N={config.num_agents} only"
        )


class GraphAttention(nn.Module):
    """Multi-head GAT aggregation over received peers' messages.

    messages [B, N, d_m], received [B, N, N] bool (i received j; diagonal ignored), and with
    ``pair_geometry`` the pair features pair [B, N, N, 13] (receiver i, sender j) ->
    (h [B, N, heads * d_a], has_message [B, N] bool). Nothing received: h_i = 0.
    """

    def __init__(self, config: BCConfig) -> None:
        super().__init__()
        self.heads, self.dim = config.attention_heads, config.attention_dim
        self.project = nn.Linear(config.message_dim, self.heads * self.dim, bias=False)
        self.attn_self = nn.Parameter(torch.randn(self.heads, self.dim) * 0.1)
        self.attn_peer = nn.Parameter(torch.randn(self.heads, self.dim) * 0.1)
        if config.pair_geometry:
            self.project_pair = nn.Linear(PAIR_FEATURE_DIM, self.heads * self.dim, bias=False)
            self.attn_pair = nn.Parameter(torch.randn(self.heads, self.dim) * 0.1)

    def forward(self, messages: torch.Tensor, received: torch.Tensor, pair: torch.Tensor | None = None):
        b, n, _ = messages.shape
        wm = self.project(messages).reshape(b, n, self.heads, self.dim)            # [B, N, H, d]
        s_self = (wm * self.attn_self).sum(-1)                                      # [B, N, H]
        s_peer = (wm * self.attn_peer).sum(-1)
        scores = nn.functional.leaky_relu(s_self[:, :, None, :] + s_peer[:, None, :, :], 0.2)  # [B,i,j,H]
        eye = torch.eye(n, dtype=torch.bool, device=messages.device)
        rec = received.to(torch.bool) & ~eye
        values = wm[:, None, :, :, :].expand(b, n, n, self.heads, self.dim)         # [B, i, j, H, d]
        if hasattr(self, "project_pair"):
            if pair is None:
                raise ValueError("this attention was built with pair_geometry: pass the pair features")
            wp = self.project_pair(pair).reshape(b, n, n, self.heads, self.dim)     # [B, i, j, H, d]
            scores = nn.functional.leaky_relu(
                s_self[:, :, None, :] + s_peer[:, None, :, :] + (wp * self.attn_pair).sum(-1), 0.2)
            values = values + wp
        # aggregate_messages reduces over the peer axis (second to last of z)
        z = values.permute(0, 1, 3, 2, 4)                                           # [B, i, H, j, d]
        alpha = scores.permute(0, 1, 3, 2)                                          # [B, i, H, j]
        h, has = aggregate_messages(z, alpha, rec[:, :, None, :].expand(b, n, self.heads, n))
        return nn.functional.elu(h).reshape(b, n, self.heads * self.dim), has[..., 0]


class BCModel(nn.Module):
    """Normaliser + network of one BC baseline. ``forward(obs, comm_mask)``: raw observations
    [B, N, 8] (and for ``attention`` who-hears-whom [B, N, N]) -> standardised chunks [B, N, K, 2]."""

    def __init__(self, config: BCConfig | None = None) -> None:
        super().__init__()
        self.config = config or BCConfig()
        c = self.config
        self.normalizer = Normalizer(GLOBAL_REF_DIM, ACTION_DIM)
        out = c.horizon * ACTION_DIM
        hidden = [c.hidden] * c.layers
        if c.kind == "decentralized":
            self.head = mlp([FEATURE_DIM, *hidden, out])
        elif c.kind == "attention":
            self.message_encoder = mlp([FEATURE_DIM, c.comm_hidden, c.message_dim])
            self.attention = GraphAttention(c)
            self.head = mlp([FEATURE_DIM + c.attention_heads * c.attention_dim + 1, *hidden, out])
        else:
            self.head = mlp([c.num_agents * FEATURE_DIM, *hidden, c.num_agents * out])

    def forward(self, obs: torch.Tensor, comm_mask: torch.Tensor | None = None) -> torch.Tensor:
        c = self.config
        b, n, _ = obs.shape
        check_agent_count(c, n)
        features = self.normalizer.observations(obs)                               # [B, N, F]
        if c.kind == "decentralized":
            flat = self.head(features)
        elif c.kind == "attention":
            received = torch.ones(b, n, n, dtype=torch.bool, device=obs.device) if comm_mask is None else comm_mask
            pair = (pair_geometry(*torch.broadcast_tensors(obs[:, :, None, :], obs[:, None, :, :]))
                    if c.pair_geometry else None)
            h, has = self.attention(self.message_encoder(features), received, pair)
            flat = self.head(torch.cat([features, h, has[..., None].to(features.dtype)], dim=-1))
        else:
            flat = self.head(features.reshape(b, n * FEATURE_DIM)).reshape(b, n, -1)
        return flat.reshape(b, n, c.horizon, ACTION_DIM)


def save_bc(model: BCModel, path: str | Path, extra: dict | None = None) -> None:
    """Write ``config.json`` + ``model.safetensors`` into the folder ``path``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    save_file(state, str(path / WEIGHTS_FILE))
    meta = {"format": BC_CHECKPOINT_FORMAT, "model": model.config.model_dump(mode="json"), **(extra or {})}
    (path / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")


def load_bc(path: str | Path) -> BCModel:
    """Load a folder written by :func:`save_bc` (local files only; no pickle)."""
    path = Path(path)
    meta = json.loads((path / CONFIG_FILE).read_text())
    if meta.get("format") != BC_CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a BC checkpoint (format {meta.get('format')!r})")
    model = BCModel(BCConfig(**meta["model"]))
    model.load_state_dict(load_file(str(path / WEIGHTS_FILE)))
    return model.eval()


class BCPolicy:
    """A BC baseline in the batched harness (:class:`commgen_swarm.policies.base.Policy`).

    Each step: local observations from the world state, the chunk ``A`` of every agent, the first
    action executed (clipped to the agent model). Like the proposed policy, only agents driven by
    this policy send messages (attention kind). ``current_plans`` exposes the last chunks, so
    :mod:`commgen_swarm.executor` can track them as a local path.
    """

    def __init__(self, model: BCModel, name: str | None = None) -> None:
        self.model = model.eval()
        self.name = name or POLICY_NAME[model.config.kind]
        self.privileged = model.config.kind == "centralized"  # reads every agent's observation
        self.limits = AgentLimits()
        self._plans: np.ndarray | None = None  # [B, N, K, 2] physical

    @classmethod
    def from_pretrained(cls, path: str | Path, name: str | None = None) -> "BCPolicy":
        return cls(load_bc(path), name)

    @classmethod
    def from_options(cls, checkpoint: str | Path | None = None, **_ignored) -> "BCPolicy":
        """The registry's builder (``make_policy("bc", checkpoint=...)``); the learned policy's
        other options do not apply."""
        if not checkpoint:
            raise ValueError("policy bc needs --checkpoint (a folder written by training/baselines.py)")
        return cls.from_pretrained(checkpoint)

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        check_agent_count(self.model.config, state.num_agents)
        self.limits = config.limits
        self._plans = np.zeros((state.batch_size, state.num_agents, self.model.config.horizon, 2))

    @torch.no_grad()
    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        obs_np = local_observations(state.position, state.velocity, state.heading, state.goal,
                                    state.radius, state.pref_speed)
        obs = torch.as_tensor(obs_np, dtype=torch.float32)
        b, n, _ = obs.shape
        mask = torch.as_tensor(np.broadcast_to(controlled[:, None, :], (b, n, n)).copy())
        plans = self.model.normalizer.denormalize_actions(
            self.model(obs, mask), obs[..., 2], obs[..., 1]).double().numpy()
        run = controlled & state.active
        self._plans = np.where(run[..., None, None], plans, 0.0)
        return np.where(run[..., None], self.limits.clip(plans[:, :, 0], state.pref_speed), 0.0)

    def current_plans(self, pref_speed: np.ndarray | None = None) -> np.ndarray:
        """Last predicted chunks [B, N, K, 2] in physical units (zeros for agents not driven)."""
        assert self._plans is not None, "call reset/act first"
        return self._plans
