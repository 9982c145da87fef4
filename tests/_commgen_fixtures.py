"""Small deterministic models and datasets for the model/training tests (no expert needed)."""

from __future__ import annotations

import numpy as np
import torch

from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.network import CommGenModel

TINY = ModelConfig(horizon=4, message_dim=8, comm_dim=16, comm_hidden=32, field_hidden=32,
                   field_layers=1, tau_embed_dim=8, teacher_dim=16, teacher_layers=1,
                   teacher_heads=2, decoder_hidden=16)


def tiny_model(seed: int = 0, config: ModelConfig = TINY) -> CommGenModel:
    torch.manual_seed(seed)
    model = CommGenModel(config)
    # non-trivial normalisation so that path is exercised too
    with torch.no_grad():
        model.normalizer.action_mean.copy_(torch.tensor([0.6, 0.0]))
        model.normalizer.action_std.copy_(torch.tensor([0.3, 0.2]))
    return model.eval()


def random_observations(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    """Plausible raw observations [B, N, 8]."""
    obs = np.empty((b, n, 8))
    obs[..., 0] = rng.uniform(0, 8, (b, n))
    obs[..., 1] = rng.uniform(-np.pi, np.pi, (b, n))
    obs[..., 2] = rng.uniform(0.5, 2.0, (b, n))
    obs[..., 3] = rng.uniform(0.2, 0.8, (b, n))
    obs[..., 4:6] = rng.uniform(-4, 4, (b, n, 2))
    obs[..., 6:8] = rng.uniform(-2, 2, (b, n, 2))
    return obs


def demo_dataset(episodes: int = 4, num_agents: int = 4, horizon: int = 4, seed: int = 0):
    """Scenes from straight-to-goal agents on random cases (fast stand-in for the CADRL data)."""
    from commgen_swarm.dataset import record_episodes
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy
    from commgen_swarm.simulator import SimConfig

    cases = generate("random", num_agents, episodes, seed)
    names = np.array(["noncooperative"] * num_agents, dtype=object)
    return record_episodes(cases, {"noncooperative": NonCooperativePolicy()}, names, SimConfig(),
                           horizon, np.arange(episodes), expert_name="noncooperative")
