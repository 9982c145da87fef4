"""What every policy in the batched harness looks like.

A policy decides commands for the agents it controls, given the world state. Decentralised
policies must only use what :func:`commgen_swarm.observation.local_observations` gives them (and
their messages); privileged ones (the CADRL expert, ORCA) may read the whole state.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from commgen_swarm.simulator import SimConfig, WorldState


@runtime_checkable
class Policy(Protocol):
    name: str
    privileged: bool

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        """Start of an episode batch. controlled: [B, N] bool, the agents this policy drives."""

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """Commands [B, N, 2] (speed, heading change); only rows where ``controlled & active``
        are used."""

    # Optional: ``select_episodes(index)`` keeps the episodes ``index`` [B'] of the batch and
    # forgets the rest (the batched evaluator's compaction, evaluation.run_to_end); a policy
    # without it is stepped on the whole batch to the end.
