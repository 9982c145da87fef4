"""Any harness policy behind the local safety filter of :mod:`commgen_swarm.shield`.

The learned policy carries the filter in its own inference settings (``InferenceConfig.shield``);
this wrapper puts it behind any other decentralised policy, e.g. go-to-goal, to measure what the
filter does on its own. Each agent's filter sees only its own local observation and its own speed.
"""

from __future__ import annotations

import numpy as np

from commgen_swarm.observation import local_observations
from commgen_swarm.shield import ShieldConfig, shield_commands
from commgen_swarm.simulator import SimConfig, WorldState


class ShieldedPolicy:
    """Wrap a harness policy; itself a :class:`commgen_swarm.policies.base.Policy`."""

    def __init__(self, policy, config: ShieldConfig | None = None) -> None:
        self.policy = policy
        self.config = config or ShieldConfig()
        if self.config.messages != "off":
            raise ValueError(f"{policy.name} sends no messages: the filter's messages option is the learned policy's")
        self.name = f"{policy.name}+shield"
        self.privileged = getattr(policy, "privileged", False)
        self.limits = SimConfig().limits
        self.interventions = 0  # commands replaced over the wrapper's life (all its episodes)

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        self.limits = config.limits
        self.policy.reset(state, controlled, config)

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """Commands [B, N, 2]: the wrapped policy's, filtered where controlled and active."""
        out = np.array(self.policy.act(state, controlled), dtype=np.float64)
        rows = np.nonzero(controlled & state.active)
        if len(rows[0]) == 0:
            return out
        obs = local_observations(state.position, state.velocity, state.heading, state.goal,
                                 state.radius, state.pref_speed)
        own_speed = np.linalg.norm(state.velocity, axis=-1)
        commands = self.limits.clip(out[rows], state.pref_speed[rows])
        out[rows], replaced = shield_commands(obs[rows], commands, own_speed[rows], self.limits, self.config)
        self.interventions += int(replaced.sum())
        return out
