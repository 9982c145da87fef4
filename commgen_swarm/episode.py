"""Episode rules that the batched simulator, the harness's mask model and the runtime share:
an agent's status codes, each agent's time limit, the episode's horizon in steps, and the
blackout draw.

Light on purpose (NumPy only), so the runtime's processes import it without torch.
"""

from __future__ import annotations

import numpy as np

ACTIVE, ARRIVED, COLLIDED, TIMED_OUT = 0, 1, 2, 3
STATUS_NAMES = ("active", "arrived", "collided", "timed_out")
"""An agent's status by code (``STATUS_NAMES[ARRIVED] == "arrived"``; the wire carries the names)."""


def time_limits(start, goal, pref_speed, goal_tolerance: float, timeout_ratio: float, dt: float) -> np.ndarray:
    """Each agent's time limit in seconds: ``timeout_ratio`` x its straight-line time
    ``max(|goal - start| - goal_tolerance, 0) / v_pref``, and at least one step ``dt``.
    start, goal: [..., N, 2]; pref_speed: [..., N] -> [..., N]."""
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    straight = np.maximum(np.linalg.norm(goal - start, axis=-1) - goal_tolerance, 0.0)
    return np.maximum(timeout_ratio * (straight / np.asarray(pref_speed, dtype=np.float64)), dt)


def horizon_steps(limits: np.ndarray, dt: float) -> int:
    """T: the steps until the longest of ``limits`` (s, any shape) has passed, plus one (the final
    state): ``ceil(max(limits) / dt) + 1``."""
    return int(np.ceil(np.max(limits) / dt)) + 1


def episode_horizon(start, goal, pref_speed, goal_tolerance: float, timeout_ratio: float, dt: float) -> int:
    """T of one episode (arrays [N, 2] / [N]): what its blackouts span, in the mask model
    (``CommgenPolicy.reset``) and in the runtime alike."""
    return horizon_steps(time_limits(start, goal, pref_speed, goal_tolerance, timeout_ratio, dt), dt)


def blackout_steps(rng: np.random.Generator, fraction: float, horizon: int) -> np.ndarray:
    """The blacked-out timesteps of one episode: exactly ``round(fraction * horizon)`` distinct
    steps of ``range(horizon)``, drawn from ``rng`` (``rng.choice(T, size=k, replace=False)``)."""
    k = int(round(float(fraction) * int(horizon)))
    return rng.choice(int(horizon), size=k, replace=False)
