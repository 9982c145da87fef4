"""The learned communication-conditioned flow policy in the batched harness.

Wraps :class:`commgen_swarm.SwarmPolicy`: each step it computes the agents' local observations
from the world state (nothing privileged), builds who-hears-whom, and asks the swarm policy for
one decision per controlled, active agent.

Communication model (both per episode, seeded):

* ``dropout`` d: a fraction d of the episode's timesteps (chosen at random per episode, up to the
  episode's time limit) has no messages for anyone (paper Sec. IV-B); agents are not told;
* ``link_loss`` p: every remaining (receiver, sender) message is lost independently with
  probability p.

Only agents driven by this policy send messages (non-cooperative agents run no network); agents
that are done still send (they are obstacles that can say so).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.observation import local_observations
from commgen_swarm.simulator import SimConfig, WorldState

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "commgen-default"


class CommgenPolicy:
    name = "commgen"
    privileged = False

    def __init__(self, swarm: SwarmPolicy, dropout: float = 0.0, link_loss: float = 0.0,
                 seed: int = 0) -> None:
        if not 0.0 <= dropout <= 1.0 or not 0.0 <= link_loss <= 1.0:
            raise ValueError(f"dropout and link_loss must be in [0, 1], got {dropout=}, {link_loss=}")
        self.swarm = swarm
        self.dropout = float(dropout)
        self.link_loss = float(link_loss)
        self.seed = int(seed)
        self._episode_batch = 0
        self._silent: np.ndarray | None = None  # [B, T] bool: no messages at step t
        self._rng = np.random.default_rng(self.seed)

    @classmethod
    def from_options(cls, checkpoint: str | Path | None = None, guidance_weight: float | None = None,
                     dropout: float = 0.0, link_loss: float = 0.0, seed: int = 0,
                     euler_steps: int | None = None, refine_without_messages: bool | None = None,
                     noise_scale: float | None = None, shield: bool | dict | None = None,
                     **_ignored) -> "CommgenPolicy":
        """Build from a checkpoint folder (default: the shipped ``checkpoints/commgen-default``).
        Options left None keep the checkpoint's inference settings; ``shield``: False off, True the
        default :class:`~commgen_swarm.shield.ShieldConfig`, a dict its fields."""
        overrides = {k: v for k, v in (("guidance_weight", guidance_weight), ("euler_steps", euler_steps),
                                       ("refine_without_messages", refine_without_messages),
                                       ("noise_scale", noise_scale)) if v is not None}
        if shield is not None:  # True / False / fields: from_pretrained reads them (shield_setting)
            overrides["shield"] = shield
        swarm = SwarmPolicy.from_pretrained(checkpoint or DEFAULT_CHECKPOINT, **overrides)
        return cls(swarm, dropout=dropout, link_loss=link_loss, seed=seed)

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        b, n = state.batch_size, state.num_agents
        self.swarm.limits = config.limits
        # each reset is a new batch of episodes: a fresh, reproducible stream per batch
        self._rng = np.random.default_rng([self.seed, self._episode_batch])
        self.swarm.reset(n, seed=self.seed * 1_000_003 + self._episode_batch, batch_size=b)
        self._episode_batch += 1
        straight = np.maximum(np.linalg.norm(state.goal - state.position, axis=-1) - config.goal_tolerance, 0.0)
        limit_steps = np.ceil(np.max(config.timeout_ratio * straight / state.pref_speed, axis=1) / config.dt) + 1
        horizon = int(limit_steps.max()) + 1
        self._silent = np.zeros((b, horizon), dtype=bool)
        self._episode_steps = limit_steps.astype(int)
        if self.dropout > 0:
            for e in range(b):
                t_e = int(limit_steps[e])
                k = int(round(self.dropout * t_e))
                self._silent[e, self._rng.choice(t_e, size=k, replace=False)] = True
        self._start_step = state.step

    def comm_mask(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """[B, N, N] bool: i receives j's message this step."""
        b, n = state.batch_size, state.num_agents
        mask = np.broadcast_to(controlled[:, None, :], (b, n, n)).copy()
        t = state.step - self._start_step
        if self._silent is not None and t < self._silent.shape[1]:
            mask &= ~self._silent[:, t][:, None, None]
        if self.link_loss > 0:
            mask &= self._rng.uniform(size=(b, n, n)) >= self.link_loss
        return mask

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        obs = local_observations(state.position, state.velocity, state.heading, state.goal,
                                 state.radius, state.pref_speed)
        mask = self.comm_mask(state, controlled)
        return self.swarm.act_batch(obs, mask, controlled & state.active)
