"""The learned communication-conditioned flow policy in the batched harness.

Wraps :class:`commgen_swarm.SwarmPolicy`: each step it computes the agents' local observations
from the world state (nothing privileged), builds who-hears-whom, and asks the swarm policy for
one decision per controlled, active agent.

Communication model (both per episode, keyed on the policy's seed and the episode's case number,
so an episode's outcome does not depend on which other episodes share its batch):

* ``dropout`` d: a fraction d of the episode's timesteps (chosen at random per episode, up to the
  episode's time limit, :func:`commgen_swarm.episode.blackout_steps`) has no messages for
  anyone (paper Sec. IV-B); agents are not told;
* ``link_loss`` p: every remaining (receiver, sender) message is lost independently with
  probability p (:func:`commgen_swarm.model.noise.link_uniforms`).

Only agents driven by this policy send messages (non-cooperative agents run no network); agents
that are done still send (they are obstacles that can say so).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from commgen_swarm.episode import blackout_steps, episode_horizon
from commgen_swarm.model.noise import link_uniforms
from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.observation import local_observations, shared_pose
from commgen_swarm.resources import shipped_checkpoint
from commgen_swarm.simulator import SimConfig, WorldState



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
        self._silent: np.ndarray | None = None  # [B, T] bool: no messages at step t
        self._episodes: np.ndarray | None = None  # [B] the episodes' case numbers

    @classmethod
    def from_options(cls, checkpoint: str | Path | None = None, guidance_weight: float | None = None,
                     dropout: float = 0.0, link_loss: float = 0.0, seed: int = 0,
                     euler_steps: int | None = None, refine_without_messages: bool | None = None,
                     noise_scale: float | None = None, shield: bool | dict | None = None,
                     warm_start: bool | None = None, warm_start_tau: float | None = None,
                     message_hold: int | None = None, rereference_plans: bool | None = None,
                     held_pose_dt: float | None = None, ignore_arrived: float | str | None = None,
                     **_ignored) -> "CommgenPolicy":
        """Build from a checkpoint folder (default: the shipped ``checkpoints/commgen-default``).
        Options left None keep the checkpoint's inference settings; ``shield``: None/False the
        network alone, True the local safety filter with its defaults
        (:class:`~commgen_swarm.shield.ShieldConfig`), a dict its fields; ``ignore_arrived``: a
        tolerance, or "off" to turn off a checkpoint's."""
        overrides = {k: v for k, v in (("guidance_weight", guidance_weight), ("euler_steps", euler_steps),
                                       ("refine_without_messages", refine_without_messages),
                                       ("noise_scale", noise_scale), ("warm_start", warm_start),
                                       ("warm_start_tau", warm_start_tau), ("message_hold", message_hold),
                                       ("rereference_plans", rereference_plans), ("held_pose_dt", held_pose_dt))
                     if v is not None}
        if ignore_arrived is not None:
            overrides["ignore_arrived"] = None if ignore_arrived == "off" else float(ignore_arrived)
        swarm = SwarmPolicy.from_pretrained(checkpoint or shipped_checkpoint(), shield=shield, **overrides)
        return cls(swarm, dropout=dropout, link_loss=link_loss, seed=seed)

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        b, n = state.batch_size, state.num_agents
        self.swarm.limits = config.limits
        self._episodes = state.episode_ids()
        # each episode's seed: its case set's (Cases.seeds, when cases of several seeds share a batch)
        self._seeds = np.full(b, self.seed, dtype=np.int64) if state.episode_seed is None else \
            np.asarray(state.episode_seed, dtype=np.int64).copy()
        self.swarm.reset(n, seed=self.seed if state.episode_seed is None else self._seeds, batch_size=b,
                         episodes=self._episodes)
        limit_steps = np.array([episode_horizon(state.position[e], state.goal[e], state.pref_speed[e],
                                                config.goal_tolerance, config.timeout_ratio, config.dt)
                                for e in range(b)])
        self._episode_steps = limit_steps  # [B] each episode's time limit in steps
        self._silent = np.zeros((b, int(limit_steps.max()) + 1), dtype=bool)
        # each episode's blackout fraction: its case's (Cases.blackout, when levels share a batch)
        dropout = np.full(b, self.dropout) if state.episode_blackout is None else state.episode_blackout
        for e in np.flatnonzero(dropout > 0):
            rng = np.random.default_rng([int(self._seeds[e]), int(self._episodes[e])])
            self._silent[e, blackout_steps(rng, float(dropout[e]), int(limit_steps[e]))] = True
        self._start_step = state.step

    def select_episodes(self, index: np.ndarray) -> None:
        """Keep the episodes ``index`` [B'] of the batch (the rest have ended)."""
        self._silent = self._silent[index]
        self._episodes, self._episode_steps = self._episodes[index], self._episode_steps[index]
        self._seeds = self._seeds[index]
        self.swarm.select_episodes(index)

    def comm_mask(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """[B, N, N] bool: i receives j's message this step."""
        b, n = state.batch_size, state.num_agents
        mask = np.broadcast_to(controlled[:, None, :], (b, n, n)).copy()
        t = state.step - self._start_step
        if self._silent is not None and t < self._silent.shape[1]:
            mask &= ~self._silent[:, t][:, None, None]
        if self.link_loss > 0:
            mask &= link_uniforms(self._seeds, self._episodes, t, n) >= self.link_loss
        return mask

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        obs = local_observations(state.position, state.velocity, state.heading, state.goal,
                                 state.radius, state.pref_speed)
        if self.swarm.model.config.message_pose:
            obs = np.concatenate([obs, shared_pose(state.position, state.heading, state.velocity)], axis=-1)
        mask = self.comm_mask(state, controlled)
        return self.swarm.act_batch(obs, mask, controlled & state.active)
