"""Non-cooperative agents: turn to the goal and drive at preferred speed, ignoring everyone."""

from __future__ import annotations

import numpy as np

from commgen_swarm.agent_model import wrap_angle
from commgen_swarm.simulator import SimConfig, WorldState


class NonCooperativePolicy:
    name = "noncooperative"
    privileged = False

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        pass

    def select_episodes(self, index: np.ndarray) -> None:
        """Stateless: nothing to drop."""

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        to_goal = state.goal - state.position
        turn = wrap_angle(np.arctan2(to_goal[..., 1], to_goal[..., 0]) - state.heading)
        return np.stack([state.pref_speed, turn], axis=-1)
