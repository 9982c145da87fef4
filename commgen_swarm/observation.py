"""The observation model of the paper's Section II-B, and the privileged views used in training.

Local observation of agent i, 8 numbers, in i's ego frame (x-axis from i to its goal, as in
gym-collision-avoidance's agents):

    o_i = [d_goal, phi, v_pref, r, p_par, p_perp, v_par, v_perp]

* ``d_goal``  = |g_i - p_i|
* ``phi``     = heading of i relative to the direction to its goal, wrapped to [-pi, pi)
* ``v_pref``, ``r``: i's preferred speed and radius
* ``p_par, p_perp``: position of the nearest neighbour j relative to i, projected on the ego basis
  ``e_par = (g_i - p_i)/|g_i - p_i|``, ``e_perp = e_par`` rotated +90 deg
* ``v_par, v_perp``: velocity of j relative to i (v_j - v_i), projected on the same basis

"Nearest" is the smallest surface distance ``|p_j - p_i| - r_i - r_j`` (ties: lowest index).
Agents that are done (arrived, collided, timed out) are still neighbours: they are obstacles.

No neighbour (a lone agent, or every other agent absent): the neighbour block is
``NO_NEIGHBOUR = [-NO_NEIGHBOUR_DISTANCE, 0, 0, 0]``, a motionless agent far behind, so a policy
that never saw the case still reads it as "nobody in the way".

At the goal (d_goal = 0) the ego frame falls back to the agent's heading, so phi = 0.
"""

from __future__ import annotations

import numpy as np

OBS_DIM = 8
OBS_FIELDS = ("d_goal", "phi", "v_pref", "radius", "p_par", "p_perp", "v_par", "v_perp")
NO_NEIGHBOUR_DISTANCE = 20.0
NO_NEIGHBOUR = np.array([-NO_NEIGHBOUR_DISTANCE, 0.0, 0.0, 0.0])
GLOBAL_REF_DIM = 4
"""Privileged global reference g_i of the teacher: [p_x, p_y, goal_x, goal_y] (world frame)."""


def ego_basis(positions: np.ndarray, headings: np.ndarray, goals: np.ndarray):
    """Ego-frame axes.

    positions, goals: [..., N, 2]; headings: [..., N] -> (e_par [..., N, 2], e_perp [..., N, 2],
    d_goal [..., N]).
    """
    to_goal = goals - positions
    d_goal = np.linalg.norm(to_goal, axis=-1)
    heading_dir = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
    safe = np.maximum(d_goal, 1e-12)[..., None]
    e_par = np.where((d_goal > 1e-8)[..., None], to_goal / safe, heading_dir)
    e_perp = np.stack([-e_par[..., 1], e_par[..., 0]], axis=-1)
    return e_par, e_perp, d_goal


def nearest_neighbours(positions: np.ndarray, radii: np.ndarray, present: np.ndarray | None = None):
    """Index of each agent's nearest neighbour by surface distance.

    positions: [..., N, 2]; radii: [..., N]; present: [..., N] bool or None (all present).
    Returns (index [..., N] int, has_neighbour [..., N] bool, surface_distance [..., N]).
    """
    n = positions.shape[-2]
    diff = positions[..., None, :, :] - positions[..., :, None, :]  # [..., i, j, 2] = p_j - p_i
    surface = np.linalg.norm(diff, axis=-1) - radii[..., :, None] - radii[..., None, :]
    eye = np.eye(n, dtype=bool)
    invalid = np.broadcast_to(eye, surface.shape)
    if present is not None:
        invalid = invalid | ~present[..., None, :]
    surface = np.where(invalid, np.inf, surface)
    index = np.argmin(surface, axis=-1) if n > 0 else np.zeros(surface.shape[:-1], dtype=int)
    dist = np.take_along_axis(surface, index[..., None], axis=-1)[..., 0]
    return index, np.isfinite(dist), dist


def local_observations(
    positions: np.ndarray,
    velocities: np.ndarray,
    headings: np.ndarray,
    goals: np.ndarray,
    radii: np.ndarray,
    pref_speeds: np.ndarray,
    present: np.ndarray | None = None,
) -> np.ndarray:
    """The 8-number local observation of every agent (paper Sec. II-B).

    positions [..., N, 2], velocities [..., N, 2] (world frame), headings [..., N], goals [..., N, 2],
    radii [..., N], pref_speeds [..., N]; present [..., N] bool marks agents that exist (padding
    and absent agents are never anyone's neighbour). Returns [..., N, 8] float64.
    Leading batch dimensions are allowed: [B, N, ...] in gives [B, N, 8] out.
    """
    positions = np.asarray(positions, dtype=np.float64)
    velocities = np.asarray(velocities, dtype=np.float64)
    headings = np.asarray(headings, dtype=np.float64)
    goals = np.asarray(goals, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    pref_speeds = np.asarray(pref_speeds, dtype=np.float64)
    _check_shapes(positions, velocities, headings, goals, radii, pref_speeds)

    e_par, e_perp, d_goal = ego_basis(positions, headings, goals)
    goal_angle = np.arctan2(e_par[..., 1], e_par[..., 0])
    phi = (headings - goal_angle + np.pi) % (2.0 * np.pi) - np.pi

    idx, has_nb, _ = nearest_neighbours(positions, radii, present)
    nb_pos = np.take_along_axis(positions, idx[..., None], axis=-2)
    nb_vel = np.take_along_axis(velocities, idx[..., None], axis=-2)
    rel_p = nb_pos - positions
    rel_v = nb_vel - velocities
    nb_block = np.stack(
        [
            np.sum(rel_p * e_par, -1),
            np.sum(rel_p * e_perp, -1),
            np.sum(rel_v * e_par, -1),
            np.sum(rel_v * e_perp, -1),
        ],
        axis=-1,
    )
    nb_block = np.where(has_nb[..., None], nb_block, NO_NEIGHBOUR)
    return np.concatenate(
        [np.stack([d_goal, phi, pref_speeds, radii], axis=-1), nb_block], axis=-1
    )


POSE_DIM = 5
"""``ModelConfig.message_pose``: an agent's pose in a frame all agents share."""


def shared_pose(positions: np.ndarray, headings: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """An agent's pose in the shared (world) frame, beyond the paper's observation (for
    ``ModelConfig.message_pose``: what a robot with a common positioning system knows of itself):
    [..., N, 5] = [p_x, p_y, heading, v_x, v_y] (the first five columns of a dataset's ``state``)."""
    return np.concatenate([np.asarray(positions, dtype=np.float64), np.asarray(headings, dtype=np.float64)[..., None],
                           np.asarray(velocities, dtype=np.float64)], axis=-1)


def global_reference(positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Privileged teacher input g_i (paper Eq. 12): [..., N, 4] = [p_x, p_y, goal_x, goal_y]."""
    return np.concatenate([np.asarray(positions), np.asarray(goals)], axis=-1)


def _check_shapes(positions, velocities, headings, goals, radii, pref_speeds) -> None:
    batch_n = positions.shape[:-1]
    if positions.shape[-1:] != (2,):
        raise ValueError(f"positions must be [..., N, 2], got {positions.shape}")
    for name, arr, tail in (
        ("velocities", velocities, (2,)),
        ("goals", goals, (2,)),
        ("headings", headings, ()),
        ("radii", radii, ()),
        ("pref_speeds", pref_speeds, ()),
    ):
        if arr.shape != batch_n + tail:
            raise ValueError(f"{name} must have shape {batch_n + tail}, got {arr.shape}")
