"""Seeded scenario generators.

``random_case`` follows the case distribution of gym-collision-avoidance's random test cases
(the one the paper trained and evaluated on):

* speeds: max of two uniform draws in [0.5, 2.0] m/s; radii uniform in [0.2, 0.8] m;
* 15% "swap" cases (a pair swapping on a line, the others crossing a circle), 15% "circle" cases
  (antipodal points on a circle of radius N/2 + U[0, 2]), 70% free random cases;
* free random cases: starts and goals in a square of half-width L (L ~ U[4, 5] for N < 5, U[6, 8]
  otherwise), start-goal distance > L/2, starts and goals at least r_i + r_j + 0.2 apart, and every
  agent after the first is redrawn until its straight path *conflicts* with an earlier agent's
  (moving straight at v_pref would bring them within r_i + r_j + 0.2), the square growing 1% per
  redraw.

Every generator takes a ``numpy.random.Generator`` and is reproducible from its seed.
"""

from __future__ import annotations

import math

import numpy as np

from commgen_swarm.simulator import Cases

SPEED_RANGE = (0.5, 2.0)
RADIUS_RANGE = (0.2, 0.8)
CLEARANCE = 0.2  # extra spacing between starts, between goals, and in the conflict test


def half_width_range(num_agents: int) -> tuple[float, float]:
    """Square half-width of the reference random cases: 4-5 m below 5 agents, else 6-8 m."""
    return (4.0, 5.0) if num_agents < 5 else (6.0, 8.0)


def _sample_speed(rng: np.random.Generator, speed_range) -> float:
    lo, hi = speed_range
    return max(rng.uniform(lo, hi), rng.uniform(lo, hi))


def _point_segment_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    d = b - a
    dd = float(d @ d)
    u = 0.0 if dd < 1e-12 else min(max(float(d @ (p - a)) / dd, 0.0), 1.0)
    return float(np.linalg.norm(a + u * d - p))


def _min_distance_moving(a0, a1, b0, b1) -> float:
    """Smallest distance between two points moving linearly a0->a1, b0->b1 over the same time."""
    rel0 = a0 - b0
    rel_v = (a1 - a0) - (b1 - b0)
    vv = float(rel_v @ rel_v)
    t = 0.0 if vv < 1e-12 else min(max(-float(rel0 @ rel_v) / vv, 0.0), 1.0)
    return float(np.linalg.norm(rel0 + t * rel_v))


def straight_paths_conflict(s1, g1, v1, s2, g2, v2, distance: float) -> bool:
    """True if two agents driving straight to their goals at their speeds come within
    ``distance`` of each other: while both move, or while one waits at its goal and the other
    passes it."""
    t1 = np.linalg.norm(g1 - s1) / v1
    t2 = np.linalg.norm(g2 - s2) / v2
    if t1 < t2:  # agent 1 arrives first and sits at g1
        a_end, b_end = g1, s2 + (t1 / t2) * (g2 - s2)
        if _point_segment_distance(b_end, g2, g1) < distance:
            return True
    else:
        a_end, b_end = s1 + (t2 / t1) * (g1 - s1), g2
        if _point_segment_distance(a_end, g1, g2) < distance:
            return True
    return _min_distance_moving(s1, a_end, s2, b_end) < distance


def _too_close(point, others, radius, other_radii) -> bool:
    if len(others) == 0:
        return False
    d = np.linalg.norm(np.asarray(others) - point, axis=-1)
    return bool(np.any(d < radius + np.asarray(other_radii) + CLEARANCE))


def _free_random(rng, n, half_width, speeds, radii):
    starts, goals = [], []
    for i in range(n):
        width = half_width
        while True:
            width *= 1.01
            start = rng.uniform(-width, width, size=2)
            goal = rng.uniform(-width, width, size=2)
            if _too_close(start, starts, radii[i], radii[:i]) or _too_close(
                goal, goals, radii[i], radii[:i]
            ):
                continue
            if i > 0 and not any(
                straight_paths_conflict(
                    starts[j], goals[j], speeds[j], start, goal, speeds[i],
                    radii[i] + radii[j] + CLEARANCE,
                )
                for j in range(i)
            ):
                continue
            if np.linalg.norm(start - goal) > 0.5 * width:
                break
        starts.append(start)
        goals.append(goal)
    return np.array(starts), np.array(goals)


def _antipodal(rng, n, radii, first_fixed=None, offset=(0.0, 0.0)):
    """Agents on antipodal points of a circle of radius n/2 + U[0,2] (grown 1% every 10 misses)."""
    starts, goals = list(first_fixed[0]) if first_fixed else [], list(first_fixed[1]) if first_fixed else []
    r = rng.uniform(0.0, 2.0) + n / 2.0
    offset = np.asarray(offset)
    for i in range(len(starts), n):
        misses = 0
        while True:
            if misses > 10:
                r *= 1.01
                misses = 0
            angle = rng.uniform(-math.pi, math.pi)
            start = r * np.array([math.cos(angle), math.sin(angle)]) + offset
            goal = -r * np.array([math.cos(angle), math.sin(angle)]) + offset
            if _too_close(start, starts, radii[i], radii[:i]) or _too_close(
                goal, goals, radii[i], radii[:i]
            ):
                misses += 1
                continue
            break
        starts.append(start)
        goals.append(goal)
    return np.array(starts), np.array(goals)


def random_case(
    rng: np.random.Generator,
    num_agents: int,
    speed_range=SPEED_RANGE,
    radius_range=RADIUS_RANGE,
    half_width: tuple[float, float] | None = None,
    kind: str | None = None,
) -> Cases:
    """One case from the reference random distribution (see module doc). kind forces
    "swap", "circle" or "random" instead of the 15/15/70 draw."""
    n = int(num_agents)
    if n < 1:
        raise ValueError("num_agents must be >= 1")
    lo, hi = half_width or half_width_range(n)
    if kind is None:
        u = rng.uniform()
        kind = "swap" if u < 0.15 else "circle" if u < 0.30 else "random"
    radii = np.empty(n)
    speeds = np.empty(n)
    for i in range(n):
        radii[i] = rng.uniform(*radius_range)
        speeds[i] = _sample_speed(rng, speed_range)
    if kind == "random":
        starts, goals = _free_random(rng, n, rng.uniform(lo, hi), speeds, radii)
    elif kind == "circle":
        starts, goals = _antipodal(rng, n, radii)
    elif kind == "swap":
        if n < 2:
            starts, goals = _antipodal(rng, n, radii)
        else:
            d = 1.5 + rng.uniform(0.0, 2.0)
            off = np.array([0.0, 1.0 + n / 2.0 + rng.uniform(0.0, 2.0)])
            if rng.uniform() > 0.5:
                off = -off
            pair = ([np.array([-d, 0.0]), np.array([d, 0.0])], [np.array([d, 0.0]), np.array([-d, 0.0])])
            starts, goals = _antipodal(rng, n, radii, first_fixed=pair, offset=off)
    else:
        raise ValueError(f"unknown case kind {kind!r}: use swap, circle or random")
    return Cases(starts, goals, radii, speeds)


def circle_swap(num_agents: int, circle_radius: float | None = None, radius: float = 0.5,
                pref_speed: float = 1.0, rng: np.random.Generator | None = None,
                jitter: float = 0.0) -> Cases:
    """N agents evenly on a circle, each going to the antipodal point. Default circle radius
    leaves room for the discs: max(N * (radius + 0.2) / pi + 1, 3) m. jitter (rad) perturbs the
    angles using rng."""
    n = int(num_agents)
    if circle_radius is None:
        circle_radius = max(n * (radius + 0.2) / math.pi + 1.0, 3.0)
    angles = 2 * math.pi * np.arange(n) / n
    if jitter and rng is not None:
        angles = angles + rng.uniform(-jitter, jitter, size=n)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return Cases(circle_radius * unit, -circle_radius * unit, np.full(n, radius), np.full(n, pref_speed))


def pair_swap(distance: float = 6.0, radius: float = 0.5, pref_speed: float = 1.0,
              lateral_offset: float = 0.0) -> Cases:
    """Two agents swapping along the x-axis (the paper's guidance-sweep scene)."""
    h = distance / 2.0
    starts = np.array([[-h, 0.0], [h, lateral_offset]])
    goals = np.array([[h, 0.0], [-h, lateral_offset]])
    return Cases(starts, goals, np.full(2, radius), np.full(2, pref_speed))


def diagonal_swap(half_side: float = 2.0, radius: float = 0.3, pref_speed: float = 1.0) -> Cases:
    """Four robots on the corners of a square swapping diagonally (paper Sec. IV-D). Defaults are
    in the units of the training distribution (radius 0.2-0.8 m, speed 0.5-2 m/s); a Thymio test
    (0.1 m, 0.2 m/s) is this scene scaled down, which neither SA-CADRL nor the learned policy has
    seen at its own scale (SA-CADRL collides there)."""
    corners = half_side * np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    return Cases(corners, -corners, np.full(4, radius), np.full(4, pref_speed))


GENERATORS = ("random", "circle", "pair_swap", "diagonal_swap")


def generate(name: str, num_agents: int, num_episodes: int, seed: int, **params) -> Cases:
    """Batch of episodes from a named generator: Cases with [num_episodes, num_agents, ...].
    Episode e uses seed ``[seed, e]``, so a batch is the same however it is split."""
    if name not in GENERATORS:
        raise ValueError(f"unknown generator {name!r}; choose one of {', '.join(GENERATORS)}")
    parts = []
    for e in range(num_episodes):
        rng = np.random.default_rng([seed, e])
        if name == "random":
            parts.append(random_case(rng, num_agents, **params))
        elif name == "circle":
            parts.append(circle_swap(num_agents, rng=rng, **params))
        elif name == "pair_swap":
            parts.append(pair_swap(**params))
        else:
            parts.append(diagonal_swap(**params))
    return Cases.concatenate(parts)
