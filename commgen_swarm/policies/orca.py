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

   ``share_ij = 1/2`` against an active agent (the reciprocal share: every agent is assumed to
   run ORCA) and ``1`` against a done agent (arrived, collided, timed out: a static obstacle).
   With ``reciprocal_agents="controlled"`` only the agents driven in the same call get 1/2.
   Pairs already overlapping use the cut-off disc ``D(p / dt, r / dt)`` instead, i.e. they
   resolve the overlap within one step.
3. **2-D linear program** (paper Sec. 5.3): the velocity closest to ``v_pref_i`` inside every
   half-plane and the speed disc ``|v| <= v_pref``, by the incremental LP scheme (constraints in
   agent order, so runs are deterministic).
4. **3-D fallback** when the half-planes have no common point: the velocity in the speed disc
   that minimises the largest violation of any half-plane, as a sequence of 2-D programs on the
   bisectors of pairs of half-planes. Done agents' half-planes are softened like the others: kept
   hard, they pushed squeezed agents into active ones (1 collision in 100 random 8-agent cases,
   measured before the convention of item 5 was added).
5. **Pass on the right** (our addition, :func:`sidestep_velocity`): when the half-planes slow an
   agent's progress, its preferred velocity leans clockwise and the program is solved again.
   Textbook ORCA only ever decelerates agents that meet exactly head-on, so symmetric scenes
   (circle swaps) end in a standstill; ``sidestep_angle=0`` restores it.

**Unicycle conversion.** The simulator turns first and then moves at the new heading, so the
heading change ``wrap(angle(v) - theta)`` followed by the speed ``|v|`` executes ``v`` exactly
whenever the turn is within ``max_heading_change`` (always, with the default limit of pi); no
slow-down for turning is needed. When the turn must be clipped, the agent drives along the
heading ``e`` it does reach, at the speed closest to ``max(v . e, 0) = |v| max(cos(unreached
turn), 0)`` (the least-squares match of ``v``) that keeps ``s e`` inside every half-plane
(:func:`speed_on_heading`), so ORCA's guarantee survives the turn limit whenever that ray meets
the feasible set. ``full_turn_slowdown=True`` targets the common ``|v| max(cos(turn), 0)``
instead; at ``max_heading_change = pi/6`` the two are within one episode of each other on the
random cases (see ``benchmarks/orca_random_cases.py``).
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
    lines: list[HalfPlane], start: int, speed: float, result: tuple[float, float],
) -> tuple[float, float]:
    """3-D fallback: the velocity in ``|v| <= speed`` minimising the largest violation
    ``max_k (point_k - v) . normal_k`` (paper Sec. 5.3).

    Incremental in the violation depth: whenever half-plane k is violated more than the best depth
    so far, maximise its signed distance subject to every earlier half-plane j being violated no
    more than k (``v . (n_j - n_k) >= q_j . n_j - p_k . n_k``), which is a 2-D program.
    ``start``: the index at which :func:`solve_lp2` failed, ``result`` its partial optimum.
    """
    depth = 0.0
    for k in range(start, len(lines)):
        px, py, nx, ny = lines[k]
        if (px - result[0]) * nx + (py - result[1]) * ny <= depth:
            continue
        offset_k = px * nx + py * ny
        projected = []
        for qx, qy, mx, my in lines[:k]:
            ax, ay = mx - nx, my - ny
            a2 = ax * ax + ay * ay
            if a2 <= _EPS:  # same orientation: the depths differ by a constant, j never binds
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
    lines: list[HalfPlane], speed: float, preferred: tuple[float, float],
) -> tuple[float, float]:
    """The ORCA velocity: the 2-D program, or the 3-D fallback when it is infeasible."""
    fail, result = solve_lp2(lines, speed, preferred)
    if fail < len(lines):
        result = solve_lp3(lines, fail, speed, result)
    return result


def speed_on_heading(
    lines: list[HalfPlane], heading: tuple[float, float], target: float, max_speed: float,
) -> float:
    """Speed ``s`` in ``[0, max_speed]`` for a velocity ``s e`` along the unit vector ``heading``
    (the heading a turn-limited agent can reach): the one closest to ``target`` that keeps
    ``s e`` in every half-plane, else the one that violates them least.

    On the ray each half-plane is ``s (e . n) >= q . n``, so the feasible speeds form an interval.
    """
    ex, ey = heading
    lo, hi = 0.0, max_speed
    slopes, offsets = [], []
    for qx, qy, nx, ny in lines:
        a, c = ex * nx + ey * ny, qx * nx + qy * ny
        slopes.append(a)
        offsets.append(c)
        if a > _EPS:
            lo = max(lo, c / a)
        elif a < -_EPS:
            hi = min(hi, c / a)
        elif c > _EPS:
            lo, hi = max_speed, 0.0  # parallel and outside: no speed satisfies it
    if lo <= hi:
        return min(max(target, lo), hi)
    # least violation max_k (c_k - s a_k): convex piecewise linear, optimal at an end or a crossing
    candidates = [0.0, max_speed]
    for k in range(len(lines)):
        for m in range(k):
            if abs(slopes[k] - slopes[m]) > _EPS:
                s = (offsets[k] - offsets[m]) / (slopes[k] - slopes[m])
                if 0.0 < s < max_speed:
                    candidates.append(s)
    return min(candidates, key=lambda s: max(c - s * a for a, c in zip(slopes, offsets)))


# ---------------------------------------------------------------------------- policy
def sidestep_velocity(
    lines: list[HalfPlane], speed: float, preferred: tuple[float, float], sidestep_angle: float,
) -> tuple[float, float]:
    """ORCA velocity with the pass-on-the-right convention.

    Solve ORCA for ``preferred``; if the half-planes cost the agent a fraction
    ``deficit = 1 - max(v . v_pref, 0) / |v_pref|^2`` of its progress, solve again for
    ``v_pref`` rotated clockwise by ``deficit * sidestep_angle``. The half-planes are unchanged,
    so the reciprocal collision-avoidance guarantee is too; only the objective leans right.
    """
    result = orca_velocity(lines, speed, preferred)
    px, py = preferred
    pref2 = px * px + py * py
    if sidestep_angle == 0.0 or pref2 <= _EPS:
        return result
    deficit = 1.0 - max(result[0] * px + result[1] * py, 0.0) / pref2
    if deficit <= 1e-4:
        return result
    c, s = math.cos(-deficit * sidestep_angle), math.sin(-deficit * sidestep_angle)
    return orca_velocity(lines, speed, (c * px - s * py, s * px + c * py))


class ORCAPolicy:
    """ORCA for every controlled, active agent; privileged (it reads every agent's state).

    >>> policy = ORCAPolicy(time_horizon=2.5)
    >>> policy.reset(sim.state, controlled, sim.config)   # controlled: [B, N] bool
    >>> actions = policy.act(sim.state, controlled)       # [B, N, 2] (speed, heading change)

    time_horizon: tau in s, how far ahead collisions are avoided (paper Sec. 5.2).
    safety_margin: m added to every pair's combined radius. ORCA's optimum lies on a half-plane's
        boundary, i.e. on a trajectory that grazes the other disc, and the simulator counts
        touching (``<=``) as a collision: without a margin 16% of 8-agent random cases collide.
    sidestep_angle: rad, the pass-on-the-right convention of :func:`sidestep_velocity`; 0 gives
        textbook ORCA, which stops for good in symmetric scenes (every ``circle_swap`` of 3 to 10
        agents times out) because head-on half-planes only ever slow agents down.
    full_turn_slowdown: use ``speed = |v| max(cos(turn), 0)`` for the whole required turn instead
        of only for its part beyond ``max_heading_change`` (see the module doc).
    reciprocal_agents: which other active agents are trusted to take half of the avoidance:
        ``"active"`` (all of them, textbook ORCA; the runtime's agent processes each call with only
        their own agent controlled, and distrusting the others there made 31% of 8-agent random
        cases collide: both sides of a pair avoided fully and overshot) or ``"controlled"`` (only
        the agents driven in the same call, for batches mixed with agents that do not avoid).
    """

    name = "orca"
    privileged = True

    def __init__(self, time_horizon: float = 2.5, safety_margin: float = 0.05,
                 sidestep_angle: float = math.pi / 2, full_turn_slowdown: bool = False,
                 reciprocal_agents: str = "active") -> None:
        if time_horizon <= 0 or safety_margin < 0 or not 0 <= sidestep_angle <= math.pi:
            raise ValueError(
                "need time_horizon > 0, safety_margin >= 0, 0 <= sidestep_angle <= pi. Got "
                f"{time_horizon=}, {safety_margin=}, {sidestep_angle=}"
            )
        if reciprocal_agents not in ("controlled", "active"):
            raise ValueError(
                f"reciprocal_agents must be 'controlled' or 'active'. Got {reciprocal_agents=}"
            )
        self.reciprocal_agents = reciprocal_agents
        self.time_horizon = float(time_horizon)
        self.safety_margin = float(safety_margin)
        self.sidestep_angle = float(sidestep_angle)
        self.full_turn_slowdown = bool(full_turn_slowdown)
        self.config = SimConfig()

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        self.config = config

    def preferred_velocity(self, state: WorldState) -> np.ndarray:
        """[B, N, 2]: towards the goal at v_pref, but no further than the goal in one step."""
        to_goal = state.goal - state.position
        dist = np.linalg.norm(to_goal, axis=-1)
        speed = np.minimum(state.pref_speed, dist / self.config.dt)
        return to_goal * (speed / np.where(dist > _EPS, dist, 1.0))[..., None]

    def _half_planes(self, state: WorldState, controlled: np.ndarray) -> list:
        """Nested lists [B][N][N] of :data:`HalfPlane` (the diagonal is meaningless)."""
        active = state.status == ACTIVE
        n = state.num_agents
        # agents trusted to run ORCA take half of the avoidance; done or foreign agents take none
        reciprocal = active & controlled if self.reciprocal_agents == "controlled" else active
        share = np.where(reciprocal[:, None, :], 0.5, 1.0)
        share = np.broadcast_to(share, (state.batch_size, n, n))
        point, normal = orca_half_planes(
            state.position, state.velocity, state.radius + 0.5 * self.safety_margin, share,
            self.time_horizon, self.config.dt,
        )
        return np.concatenate([point, normal], axis=-1).tolist()

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """Commands [B, N, 2] = (speed, heading change) for every controlled, active agent (zero
        elsewhere): the ORCA velocity, turned into a unicycle command as in the module doc."""
        controlled = np.asarray(controlled, dtype=bool)
        deciding = controlled & (state.status == ACTIVE)
        commands = np.zeros_like(state.position)
        if not deciding.any():
            return commands
        planes = self._half_planes(state, controlled)
        preferred = self.preferred_velocity(state).tolist()
        max_speed = state.pref_speed.tolist()
        heading = state.heading.tolist()
        limit = self.config.limits.max_heading_change
        for b, i in zip(*np.nonzero(deciding)):
            b, i = int(b), int(i)
            lines = [plane for j, plane in enumerate(planes[b][i]) if j != i]
            pref = tuple(preferred[b][i])
            vx, vy = sidestep_velocity(lines, max_speed[b][i], pref, self.sidestep_angle)
            speed = math.hypot(vx, vy)
            # a stopped agent still turns towards its goal, so it is ready to leave
            ax, ay = (vx, vy) if speed > 1e-6 else pref
            if math.hypot(ax, ay) <= 1e-6:
                continue
            turn = float(wrap_angle(math.atan2(ay, ax) - heading[b][i]))
            clipped = min(max(turn, -limit), limit)
            if clipped != turn:
                new_heading = heading[b][i] + clipped
                ex, ey = math.cos(new_heading), math.sin(new_heading)
                if self.full_turn_slowdown:
                    target = speed * max(math.cos(turn), 0.0)
                else:
                    target = max(vx * ex + vy * ey, 0.0)
                speed = speed_on_heading(lines, (ex, ey), target, max_speed[b][i])
            commands[b, i] = speed, clipped
        return commands
