"""ORCA, Optimal Reciprocal Collision Avoidance (van den Berg et al., 2011), the classical baseline.

Our own numpy implementation of the paper's algorithm, for unicycle agents:

1. **Preferred velocity** ``v_pref_i``: towards the goal at ``v_pref``, slowed to ``d_goal / dt``
   in the last step so the agent lands on its goal instead of overshooting it.
2. **ORCA half-planes** (paper Sec. 5.2). For every other agent j of the episode, with
   ``p = p_j - p_i``, ``v = v_i - v_j`` (the velocities the agents executed in the last step),
   ``r = r_i + r_j + safety_margin``: the velocity obstacle ``VO^tau`` is the cone from the origin
   tangent to the disc ``D(p / tau, r / tau)``, truncated by that disc. ``u`` is the smallest
   change of ``v`` that reaches the boundary of ``VO^tau``, ``n`` the boundary's outward normal
   there, and agent i must pick a velocity in

       ORCA_ij = { v' : (v' - (v_i + share_ij * u)) . n >= 0 }.

   ``share_ij = 1/2`` against an active agent driven by this policy (the reciprocal share) and
   ``1`` against a done agent (arrived, collided, timed out: a static obstacle) or an active agent
   driven by someone else (it is not known to reciprocate). Pairs already overlapping use the cut-off
   disc ``D(p / dt, r / dt)`` instead, i.e. they resolve the overlap within one step.
3. **2-D linear program** (paper Sec. 5.3): the velocity closest to ``v_pref_i`` inside every
   half-plane and the speed disc ``|v| <= v_pref``, by the incremental randomised-LP scheme
   (constraints in a fixed order: done agents first, then by index, so runs are deterministic).
4. **3-D fallback** when the half-planes have no common point: the velocity that minimises the
   largest violation of any half-plane (half-planes of done agents stay hard while they alone are
   feasible), solved as a sequence of 2-D programs on the bisectors of pairs of half-planes.

**Unicycle conversion.** The simulator turns first and then moves at the new heading, so the
heading change ``wrap(angle(v) - theta)`` followed by the speed ``|v|`` executes ``v`` exactly
whenever the turn is within ``max_heading_change`` (always, with the default limit of pi). When
the turn must be clipped, the agent moves along the heading it does reach at
``speed = max(v . e(theta'), 0) = |v| max(cos(turn - clipped turn), 0)``: the least-squares
closest speed on that heading, which stops rather than drive a large angle away from the chosen
velocity. We prefer it to the common ``|v| max(cos(turn), 0)``, which also slows down for turns
the agent completes within the step; ``benchmarks/orca_random_cases.py`` compares the two.
"""

from __future__ import annotations

import math

import numpy as np

from commgen_swarm.agent_model import wrap_angle
from commgen_swarm.simulator import ACTIVE, SimConfig, WorldState

_EPS = 1e-9

HalfPlane = tuple[float, float, float, float]
"""``(point_x, point_y, normal_x, normal_y)``: the set ``{v : (v - point) . normal >= 0}``
(``normal`` is a unit vector)."""


# ---------------------------------------------------------------------------- half-planes
def orca_half_planes(
    position: np.ndarray,
    velocity: np.ndarray,
    radius: np.ndarray,
    share: np.ndarray,
    time_horizon: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """ORCA half-planes of every ordered pair of agents (paper Sec. 5.2), vectorised.

    position, velocity: [..., N, 2]; radius: [..., N] (already inflated by any safety margin);
    share: [..., N, N], the part of the avoidance agent i takes on against j (1/2 reciprocal,
    1 for obstacles). Returns ``(point, normal)``, each [..., N, N, 2]: agent i's velocity must
    satisfy ``(v - point[i, j]) . normal[i, j] >= 0``. Diagonal entries are meaningless.
    """
    rel_p = position[..., None, :, :] - position[..., :, None, :]  # [i, j] = p_j - p_i
    rel_v = velocity[..., :, None, :] - velocity[..., None, :, :]  # [i, j] = v_i - v_j
    comb_r = radius[..., :, None] + radius[..., None, :]
    px, py = rel_p[..., 0], rel_p[..., 1]
    vx, vy = rel_v[..., 0], rel_v[..., 1]
    dist2 = px * px + py * py
    r2 = comb_r * comb_r

    # -- not overlapping: truncated cone of the disc D(p / tau, r / tau)
    wx, wy = vx - px / time_horizon, vy - py / time_horizon  # from the cut-off centre to v
    w_len = np.hypot(wx, wy)
    w_dot_p = wx * px + wy * py
    # v is closest to the cut-off arc when w points back within the cone's half-angle of -p
    on_arc = (w_dot_p < 0.0) & (w_dot_p * w_dot_p > r2 * w_len * w_len)
    safe_w = np.where(w_len > _EPS, w_len, 1.0)
    arc_nx, arc_ny = wx / safe_w, wy / safe_w
    arc_u = comb_r / time_horizon - w_len
    # legs: unit directions of the cone edges, p rotated by +-asin(r / |p|)
    leg = np.sqrt(np.maximum(dist2 - r2, 0.0))
    side = np.where(px * wy - py * wx > 0.0, 1.0, -1.0)  # +1: left leg (counter-clockwise of p)
    safe_d2 = np.where(dist2 > _EPS, dist2, 1.0)
    dx = (px * leg - side * py * comb_r) / safe_d2
    dy = (side * px * comb_r + py * leg) / safe_d2
    leg_nx, leg_ny = -side * dy, side * dx  # outward: away from the cone's axis
    along = vx * dx + vy * dy
    leg_ux, leg_uy = along * dx - vx, along * dy - vy

    # -- overlapping: leave the disc D(p / dt, r / dt) within one step
    cx, cy = vx - px / dt, vy - py / dt
    c_len = np.hypot(cx, cy)
    p_len = np.sqrt(dist2)
    # degenerate centre: push straight away from the other agent (or along +x if coincident)
    fall_x = np.where(p_len > _EPS, -px / np.where(p_len > _EPS, p_len, 1.0), 1.0)
    fall_y = np.where(p_len > _EPS, -py / np.where(p_len > _EPS, p_len, 1.0), 0.0)
    safe_c = np.where(c_len > _EPS, c_len, 1.0)
    col_nx = np.where(c_len > _EPS, cx / safe_c, fall_x)
    col_ny = np.where(c_len > _EPS, cy / safe_c, fall_y)
    col_u = comb_r / dt - c_len

    overlap = dist2 <= r2
    nx = np.where(overlap, col_nx, np.where(on_arc, arc_nx, leg_nx))
    ny = np.where(overlap, col_ny, np.where(on_arc, arc_ny, leg_ny))
    ux = np.where(overlap, col_u * col_nx, np.where(on_arc, arc_u * arc_nx, leg_ux))
    uy = np.where(overlap, col_u * col_ny, np.where(on_arc, arc_u * arc_ny, leg_uy))
    own_v = velocity[..., :, None, :]
    point = own_v + share[..., None] * np.stack([ux, uy], axis=-1)
    normal = np.stack([nx, ny], axis=-1)
    return point, normal


# ---------------------------------------------------------------------------- linear programs
def _solve_on_line(
    lines: list[HalfPlane], index: int, speed: float, target: tuple[float, float],
    maximise_direction: bool,
) -> tuple[float, float] | None:
    """1-D program on the boundary of ``lines[index]``, inside ``lines[:index]`` and the speed disc.

    Minimises the distance to ``target``, or (``maximise_direction``) maximises ``v . target``.
    None when that segment of the line is empty.
    """
    px, py, nx, ny = lines[index]
    dx, dy = -ny, nx  # the line is p + t d
    b = px * dx + py * dy
    disc = b * b + speed * speed - (px * px + py * py)
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    t_lo, t_hi = -b - root, -b + root
    for j in range(index):
        qx, qy, mx, my = lines[j]
        denom = dx * mx + dy * my
        numer = (qx - px) * mx + (qy - py) * my  # need t * denom >= numer
        if abs(denom) <= _EPS:
            if numer > _EPS:  # parallel and entirely outside half-plane j
                return None
            continue
        t = numer / denom
        if denom > 0.0:
            t_lo = max(t_lo, t)
        else:
            t_hi = min(t_hi, t)
        if t_lo > t_hi:
            return None
    tx, ty = target
    if maximise_direction:
        t = t_hi if dx * tx + dy * ty > 0.0 else t_lo
    else:
        t = min(max((tx - px) * dx + (ty - py) * dy, t_lo), t_hi)
    return px + t * dx, py + t * dy


def solve_lp2(
    lines: list[HalfPlane], speed: float, target: tuple[float, float],
    maximise_direction: bool = False,
) -> tuple[int, tuple[float, float]]:
    """2-D program: the velocity in every half-plane and in ``|v| <= speed`` closest to
    ``target`` (or, with ``maximise_direction``, furthest along the unit vector ``target``).

    Incremental: the optimum of the first k constraints either satisfies constraint k+1 or lies on
    its boundary. Returns ``(k, v)``: ``k == len(lines)`` when feasible, otherwise the first
    half-plane that made the program infeasible, with ``v`` the optimum of ``lines[:k]``.
    """
    tx, ty = target
    if maximise_direction:
        result = (tx * speed, ty * speed)
    else:
        norm = math.hypot(tx, ty)
        result = (tx * speed / norm, ty * speed / norm) if norm > speed else (tx, ty)
    for k, (px, py, nx, ny) in enumerate(lines):
        if (result[0] - px) * nx + (result[1] - py) * ny < -_EPS:
            new = _solve_on_line(lines, k, speed, target, maximise_direction)
            if new is None:
                return k, result
            result = new
    return len(lines), result


def solve_lp3(
    lines: list[HalfPlane], num_hard: int, start: int, speed: float,
    result: tuple[float, float],
) -> tuple[float, float]:
    """3-D fallback: minimise the largest violation ``max_k -(v - point_k) . normal_k`` over
    ``lines[num_hard:]`` subject to ``lines[:num_hard]`` and ``|v| <= speed`` (paper Sec. 5.3).

    Incremental in the violation depth: whenever half-plane k is violated more than the best depth
    so far, maximise its signed distance subject to every earlier soft half-plane j being violated
    no more than k (``v . (n_j - n_k) >= q_j . n_j - p_k . n_k``), a 2-D program.
    ``start``: the index at which :func:`solve_lp2` failed, ``result`` its partial optimum.
    """
    depth = 0.0
    for k in range(start, len(lines)):
        px, py, nx, ny = lines[k]
        if (px - result[0]) * nx + (py - result[1]) * ny <= depth:
            continue
        projected = list(lines[:num_hard])
        offset_k = px * nx + py * ny
        for j in range(num_hard, k):
            qx, qy, mx, my = lines[j]
            ax, ay = mx - nx, my - ny
            a2 = ax * ax + ay * ay
            if a2 <= _EPS:  # same orientation: depths differ by a constant, j is not binding
                continue
            c = qx * mx + qy * my - offset_k
            a_len = math.sqrt(a2)
            projected.append((c * ax / a2, c * ay / a2, ax / a_len, ay / a_len))
        fail, new = solve_lp2(projected, speed, (nx, ny), maximise_direction=True)
        if fail == len(projected):  # otherwise only rounding error: keep the previous result
            result = new
        depth = (px - result[0]) * nx + (py - result[1]) * ny
    return result


def orca_velocity(
    lines: list[HalfPlane], num_hard: int, speed: float, preferred: tuple[float, float],
) -> tuple[float, float]:
    """The ORCA velocity: the 2-D program, or the 3-D fallback when it is infeasible.
    ``lines[:num_hard]`` (obstacles) stay hard in the fallback while they alone are feasible."""
    fail, result = solve_lp2(lines, speed, preferred)
    if fail < len(lines):
        if fail < num_hard:  # trapped by obstacles alone: everything becomes soft
            num_hard = 0
        result = solve_lp3(lines, num_hard, fail, speed, result)
    return result


# ---------------------------------------------------------------------------- policy
class ORCAPolicy:
    """ORCA for every controlled, active agent; privileged (it reads every agent's state).

    >>> policy = ORCAPolicy(time_horizon=2.5)
    >>> policy.reset(sim.state, controlled, sim.config)   # controlled: [B, N] bool
    >>> actions = policy.act(sim.state, controlled)       # [B, N, 2] (speed, heading change)

    time_horizon: tau in s, how far ahead collisions are avoided (paper Sec. 5.2).
    safety_margin: m added to every radius, a cushion against the discrete-time collision check.
    """

    name = "orca"
    privileged = True

    def __init__(self, time_horizon: float = 2.5, safety_margin: float = 0.05,
                 full_turn_slowdown: bool = False) -> None:
        if time_horizon <= 0 or safety_margin < 0:
            raise ValueError(
                f"time_horizon must be > 0 and safety_margin >= 0. Got {time_horizon=}, {safety_margin=}"
            )
        self.time_horizon = float(time_horizon)
        self.safety_margin = float(safety_margin)
        # slow down as |v| max(cos(turn), 0) for the whole turn rather than only its clipped part
        self.full_turn_slowdown = bool(full_turn_slowdown)
        self.config = SimConfig()

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        self.config = config

    def preferred_velocity(self, state: WorldState) -> np.ndarray:
        """[B, N, 2]: towards the goal at v_pref, no further than the goal in one step."""
        to_goal = state.goal - state.position
        dist = np.linalg.norm(to_goal, axis=-1)
        speed = np.minimum(state.pref_speed, dist / self.config.dt)
        return to_goal * (speed / np.where(dist > _EPS, dist, 1.0))[..., None]

    def holonomic_velocity(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """[B, N, 2]: the ORCA velocity of every controlled active agent (zero elsewhere)."""
        controlled = np.asarray(controlled, dtype=bool)
        active = state.status == ACTIVE
        deciding = controlled & active
        out = np.zeros_like(state.position)
        if not deciding.any():
            return out
        n = state.num_agents
        reciprocal = active & controlled  # others that run ORCA too take half the avoidance
        share = np.where(reciprocal[:, None, :], 0.5, 1.0) * np.ones((1, n, 1))
        point, normal = orca_half_planes(
            state.position, state.velocity, state.radius + 0.5 * self.safety_margin, share,
            self.time_horizon, self.config.dt,
        )
        planes = np.concatenate([point, normal], axis=-1).tolist()  # [B, N, N, 4] as floats
        preferred = self.preferred_velocity(state).tolist()
        speed = state.pref_speed.tolist()
        active_l = active.tolist()
        for b, i in zip(*np.nonzero(deciding)):
            row = planes[b][i]
            hard = [row[j] for j in range(n) if j != i and not active_l[b][j]]
            soft = [row[j] for j in range(n) if j != i and active_l[b][j]]
            out[b, i] = orca_velocity(hard + soft, len(hard), speed[b][i], tuple(preferred[b][i]))
        return out

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        velocity = self.holonomic_velocity(state, controlled)
        speed = np.linalg.norm(velocity, axis=-1)
        # a stopped agent turns towards its goal so it is ready to leave
        preferred = self.preferred_velocity(state)
        aim = np.where((speed > 1e-6)[..., None], velocity, preferred)
        turn = wrap_angle(np.arctan2(aim[..., 1], aim[..., 0]) - state.heading)
        turn = np.where(np.linalg.norm(aim, axis=-1) > 1e-6, turn, 0.0)
        limit = self.config.limits.max_heading_change
        clipped = np.clip(turn, -limit, limit)
        unreached = turn if self.full_turn_slowdown else turn - clipped
        command_speed = speed * np.maximum(np.cos(unreached), 0.0)
        return np.stack([command_speed, clipped], axis=-1)
