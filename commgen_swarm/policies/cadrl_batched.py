"""SA-CADRL decisions for many agents at once.

``find_next_actions`` answers, for M query rows together, what the pretrained package's legacy
query ``net.find_next_action(agent_state, other_states, other_actions)`` answers row by row (the
network as ``load_value_network`` loads it: mode ``no_constr``, passing side ``none``, no static
constraints). The per-row query spends nearly all of its ~1.4 ms in Python and NumPy overhead on
arrays of a few elements; here every step is one NumPy expression over [M, candidates, others]
and the value network runs once on all the rows that need it.

What one row computes (our reading of the package; the arithmetic below keeps its float64
operations and their order so that the chosen actions are the same):

1. 47 candidate actions (speed, absolute heading): the current one, 5 toward the goal
   (pref speed x 1, .8, .6, .4, .2), standing still, and a fan of 10 headings within +-60 deg of
   the current heading at pref speed x 1, .75, .5, .25; headings wrapped to [-pi, pi).
2. A look-ahead time: max(1, 0.5 / pref speed), but no longer than the time to reach the goal.
3. Each other agent is assumed to hold its (filtered) velocity. For every candidate and other,
   the smallest distance between the two straight segments swept in min(1, look-ahead), after
   halving the other's speed component along ours when it is ahead of us and moving our way
   (the package's "other agent in front" correction); agents that cannot meet keep a default.
4. Action reward: collision cost if already overlapping or if the segments touch; a shaped
   "getting close" penalty inside 0.2 m (now or in the future).
5. The value of the next state: a reached-goal term when the candidate lands within 0.05 m of
   the goal with room around it, otherwise the value network on the agent-centric state (others
   re-ordered so that the nearest, measured from the first candidate that needs the network, is
   first; empty slots filled from it), clipped to [-0.25, 1] and to the discount bound.
6. Total = reward + gamma ** (time x pref speed / 0.5) x next value; the first maximum wins.

The network runs once on all the rows that need it (``network_output``: the package's weights and
float64 operations, the biases broadcast instead of tiled). The BLAS product can round the last bit
differently with the number of rows, so a row whose best action and a different one score within
``tie_tol`` is re-scored on exactly the rows, in the order, that the package feeds its network for
that query (same shapes, same BLAS calls, same rounding); this keeps the first-maximum choice the
package's also on (near-)ties.

``act_batched(policy, state, controlled)`` is ``CADRLPolicy.act`` with one such query per step.
Not covered: static constraints, the rotate_constr network, passing sides other than none, zero
preferred speeds (the package divides by them too), and ``net.current_value`` (not updated).
"""

from __future__ import annotations

import numpy as np

NUM_CANDIDATES = 47
_FAN = 10
_TIE_TOL = 1e-10
_CHUNK = 1024  # network rows per BLAS call in the batched pass
_AGENTS_PER_QUERY = 1024  # agents per find_next_actions call of act_batched (memory: [M, 47, 31] float64 and kin)


def _constants():
    from gym_collision_avoidance.envs.policies.CADRL.scripts.multi import global_var as gb

    return gb


def _wrap(angle):
    """The package's angle wrapping (to [-pi, pi)), same operations."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _norm(x, y):
    return np.sqrt(x * x + y * y)


def candidate_actions(agent_states: np.ndarray) -> np.ndarray:
    """[M, 47, 2] (speed, absolute heading) candidates the no_constr query scores, in its order."""
    s = np.asarray(agent_states, dtype=np.float64)
    m = s.shape[0]
    pref = s[:, 5]
    out = np.zeros((m, NUM_CANDIDATES, 2))
    out[:, 0, 0] = _norm(s[:, 2], s[:, 3])
    out[:, 0, 1] = s[:, 4]
    toward_goal = np.arctan2(s[:, 7] - s[:, 1], s[:, 6] - s[:, 0])
    out[:, 1, 0] = pref
    for k, factor in enumerate((0.80, 0.60, 0.40, 0.20)):
        out[:, 2 + k, 0] = pref * factor
    out[:, 1:6, 1] = toward_goal[:, None]
    # row 6: standing still (0, 0)
    fan = s[:, 4, None] + np.linspace(-np.pi / 3.0, np.pi / 3.0, num=_FAN)
    start = 7
    for k, factor in enumerate((None, 0.75, 0.50, 0.25)):
        block = slice(start + k * _FAN, start + (k + 1) * _FAN)
        out[:, block, 0] = (pref if factor is None else pref * factor)[:, None]
        out[:, block, 1] = fan
    out[..., 1] = _wrap(out[..., 1])
    return out


def network_output(nn, rows: np.ndarray) -> np.ndarray:
    """[R, 1] raw output of the package's value network (``net.nn``) on agent-centric rows [R, 31].

    The same float64 operations as the package's ``make_prediction_raw`` (and the same BLAS
    calls, so the same rounding for the same rows), without its per-call tiling of the biases."""
    h = (rows - nn.avg_vec) / nn.std_vec
    kinds = nn.multiagent_net_param.layers_type
    shapes = nn.multiagent_net_param.layers_info
    last = nn.num_hidden_layers
    for layer in range(last):
        if kinds[layer] == "conn":
            h = np.dot(h, nn.W[layer])
            h += nn.b[layer]
            np.maximum(h, 0.0, out=h)
        elif kinds[layer] == "max":  # max over the agents of each group, group by group
            parts, start = [], 0
            for count, width in shapes[layer]:
                stop = start + count * width
                parts.append(np.max(h[:, start:stop].reshape(h.shape[0], count, width), axis=1))
                start = stop
            h = np.concatenate(parts, axis=1)
        else:  # pragma: no cover - not in the shipped network
            raise NotImplementedError(f"layer type {kinds[layer]!r}")
    y = np.dot(h, nn.W[last]) + nn.b[last]
    return y * nn.output_std_vec + nn.output_avg_vec


def _state_values(net, rows: np.ndarray, gb, chunk: int | None = None) -> np.ndarray:
    """Clipped, discount-bounded network values of agent-centric rows [R, 31] (in blocks of
    ``chunk`` rows, which keeps the layers in cache; None: one block, as the package does)."""
    if chunk is None or len(rows) <= chunk:
        out = network_output(net.nn, rows)
    else:
        out = np.concatenate([network_output(net.nn, rows[i : i + chunk]) for i in range(0, len(rows), chunk)])
    raw = np.squeeze(out.clip(min=-0.25, max=1.0))
    return np.minimum(gb.RL_gamma ** (rows[:, 0] / gb.RL_dt_normal), raw)


def evaluate(net, agent_states, other_states, other_actions, n_others, tie_tol: float | None = _TIE_TOL):
    """Everything ``find_next_actions`` computes, as a dict of arrays (for tests and diagnostics):
    actions [M, 47, 2], values / rewards / state_values / min_dists [M, 47], collide / reached /
    needs_net [M, 47] bool, cur_dist [M], dt [M], best [M] int, rescored [M] bool (re-scored
    because of a near-tie) and the chosen ``action`` [M, 2]."""
    if getattr(net, "mode", "no_constr") != "no_constr":
        raise NotImplementedError("only the no_constr value network is batched")
    if getattr(net, "passing_side", "none") != "none":
        raise NotImplementedError("only passing_side='none' is batched (its passing cost is zero)")
    gb = _constants()
    eps, close_range = gb.EPS, gb.GETTING_CLOSE_RANGE
    gamma, dt_normal, coll_cost = gb.RL_gamma, gb.RL_dt_normal, gb.COLLISION_COST
    n_slots = net.num_agents - 1

    s = np.asarray(agent_states, dtype=np.float64).reshape(-1, 10)
    o = np.asarray(other_states, dtype=np.float64)
    oa = np.asarray(other_actions, dtype=np.float64)
    n = np.asarray(n_others, dtype=np.int64).reshape(-1)
    m = s.shape[0]
    k_in = o.shape[1] if o.ndim == 3 else -1
    if o.shape != (m, k_in, 10) or oa.shape != (m, k_in, 2) or not 1 <= k_in <= n_slots or n.shape != (m,):
        raise ValueError(f"expected [M, <= {n_slots}, 10] others, [M, K, 2] actions and [M] counts")
    if m and (n.min() < 1 or n.max() > k_in):
        raise ValueError("n_others must be in 1..K")
    valid = np.arange(k_in)[None, :] < n[:, None]  # [M, K]

    acts = candidate_actions(s)
    sp, th = acts[..., 0], acts[..., 1]  # [M, A]
    px, py, pref, rad = s[:, 0], s[:, 1], s[:, 5], s[:, 8]
    gx, gy = s[:, 6], s[:, 7]

    # look-ahead time
    dist_goal = _norm(gx - px, gy - py)
    dt = np.minimum(np.maximum(net.dt_forward, 0.5 / pref), dist_goal / pref)
    seg_t = np.minimum(1.0, dt)

    # the others under their constant-velocity assumption
    ovx = oa[..., 0] * np.cos(oa[..., 1])  # [M, K]
    ovy = oa[..., 0] * np.sin(oa[..., 1])
    onx = o[..., 0] + ovx * dt[:, None]
    ony = o[..., 1] + ovy * dt[:, None]
    orad = o[..., 8]

    # our candidate velocities
    avx = sp * np.cos(th)  # [M, A]
    avy = sp * np.sin(th)

    # ---- pairwise collision check: [M, A, K]
    radius = rad[:, None] + orad + net.radius_buffer  # [M, K]
    with np.errstate(divide="ignore", invalid="ignore"):
        sep = _norm(px[:, None] - o[..., 0], py[:, None] - o[..., 1])  # [M, K]
        far = sep > (pref[:, None] + oa[..., 0]) * dt[:, None] + radius
        rel_angle = np.arctan2(o[..., 1] - py[:, None], o[..., 0] - px[:, None])  # [M, K]
        our_angle = np.arctan2(avy, avx)  # [M, A]
        their_angle = np.arctan2(ovy, ovx)  # [M, K]
        heading_diff = _wrap(our_angle[:, :, None] - their_angle[:, None, :])
        toward_other = _wrap(our_angle[:, :, None] - rel_angle[:, None, :])
        reach = rad[:, None] + orad + close_range
        cone = np.abs(np.arcsin(np.minimum(0.95, reach / sep)))  # [M, K]
        ahead = (np.abs(toward_other) < cone[:, None, :]) & (np.abs(heading_diff) < np.pi / 2.0)

        a_x, a_y = avx[:, :, None], avy[:, :, None]
        dot = a_x * ovx[:, None, :] + a_y * ovy[:, None, :]
        dot = np.where(a_x > eps, dot / _norm(a_x, a_y), dot)
        bvx = np.where(ahead, ovx[:, None, :] - dot * a_x / 2.0, ovx[:, None, :])
        bvy = np.where(ahead, ovy[:, None, :] - dot * a_y / 2.0, ovy[:, None, :])

        # closest approach of the segments x1 -> x2 (us) and y1 -> y2 (them)
        x1x, x1y = px[:, None, None], py[:, None, None]
        y1x, y1y = o[..., 0][:, None, :], o[..., 1][:, None, :]
        t_seg = seg_t[:, None, None]
        x2x, x2y = x1x + t_seg * a_x, x1y + t_seg * a_y
        y2x, y2y = y1x + t_seg * bvx, y1y + t_seg * bvy
        end = _norm(x2x - y2x, x2y - y2y)
        zx = (x2x - x1x) - (y2x - y1x)
        zy = (x2y - x1y) - (y2y - y1y)
        moving = _norm(zx, zy) > 0
        t_bar = -((x1x - y1x) * zx + (x1y - y1y) * zy) / (zx * zx + zy * zy)
        bar = _norm(
            x1x + (x2x - x1x) * t_bar - y1x - (y2x - y1x) * t_bar,
            x1y + (x2y - x1y) * t_bar - y1y - (y2y - y1y) * t_bar,
        )
        inside = moving & (t_bar > 0) & (t_bar < 1.0)
        pair_min = np.minimum(end, np.where(inside, bar, end))

    r3 = radius[:, None, :]
    pair_hit = np.where((sep < radius)[:, None, :], True, pair_min < r3)
    pair_min = pair_min - r3
    far3 = far[:, None, :]
    pair_min = np.where(far3, (r3 + close_range + eps) * 1.0, pair_min)
    pair_hit = np.where(far3, False, pair_hit)
    valid3 = valid[:, None, :]
    min_dists = np.min(np.where(valid3, pair_min, np.inf), axis=2)  # [M, A]
    collide = np.any(valid3 & pair_hit, axis=2)
    cur_dist = np.min(np.where(valid, sep - radius, np.inf), axis=1)  # [M]

    # ---- action rewards
    close_pen = gamma ** (dist_goal / dt_normal) * (1.0 - gamma ** (-pref / dt_normal))  # [M]
    cp = close_pen[:, None]
    base = np.where(cur_dist < close_range, close_pen, 0.0)[:, None]
    near = (min_dists > 0) & (min_dists < close_range)
    shaped = np.clip(2 * (base + cp) + 5 * cp * (close_range - min_dists), coll_cost + 0.01, 0.0)
    rewards = np.where(near, shaped, np.where(min_dists < 0, coll_cost, base))
    rewards = np.where((cur_dist < 0)[:, None], coll_cost, rewards)
    rewards = rewards + 0.0  # the (zero) passing-side cost

    # ---- our next states
    nx = px[:, None] + avx * dt[:, None]
    ny = py[:, None] + avy * dt[:, None]
    to_goal_next = _norm(nx - gx[:, None], ny - gy[:, None])
    free = ~collide
    reached = free & (to_goal_next < gb.DIST_2_GOAL_THRES) & (min_dists > close_range)
    needs_net = free & ~reached

    # others re-ordered per row: the nearest to the first candidate that needs the network first
    first = np.argmax(needs_net, axis=1)
    rows = np.arange(m)
    fx, fy = nx[rows, first], ny[rows, first]
    d_first = np.where(valid, _norm(onx - fx[:, None], ony - fy[:, None]), np.inf)
    nearest = np.argmin(d_first, axis=1)
    order = np.tile(np.arange(k_in), (m, 1))
    order[rows, 0] = nearest
    order[rows, nearest] = 0
    qx, qy, qvx, qvy, qrad = (np.take_along_axis(a, order, axis=1)[:, None, :] for a in (onx, ony, ovx, ovy, orad))

    # agent-centric rows [M, A, 31]
    gdx, gdy = gx[:, None] - nx, gy[:, None] - ny
    dist = np.clip(_norm(gdx, gdy), 0, 30)
    has_dir = dist > eps
    with np.errstate(divide="ignore", invalid="ignore"):
        ex = np.where(has_dir, gdx / dist, np.cos(th))
        ey = np.where(has_dir, gdy / dist, np.sin(th))
    fx_o, fy_o = -ey, ex
    heading = _wrap(th - np.arctan2(ey, ex))
    speed = _norm(avx, avy)
    width = 7 + 8 * n_slots
    x = np.zeros((m, NUM_CANDIDATES, width))
    x[..., 0] = dist
    x[..., 1] = pref[:, None]
    x[..., 2] = speed
    x[..., 3] = heading
    x[..., 4] = speed * np.cos(heading)
    x[..., 5] = speed * np.sin(heading)
    x[..., 6] = rad[:, None]
    e3x, e3y, o3x, o3y = ex[..., None], ey[..., None], fx_o[..., None], fy_o[..., None]
    relx, rely = qx - nx[..., None], qy - ny[..., None]
    vpar = qvx * e3x + qvy * e3y
    vort = qvx * o3x + qvy * o3y
    slots = np.stack(
        np.broadcast_arrays(
            vpar,
            vort,
            np.clip(relx * e3x + rely * e3y, -8, 8),
            np.clip(relx * o3x + rely * o3y, -8, 8),
            qrad,
            rad[:, None, None] + qrad,
            np.clip(_norm(nx[..., None] - qx, ny[..., None] - qy) - rad[:, None, None] - qrad, -3, 10),
            np.where(vpar**2 + vort**2 < eps, 2.0, 1.0),
        ),
        axis=-1,
    )  # [M, A, K, 8]
    x[..., 7 : 7 + 8 * k_in] = slots.reshape(m, NUM_CANDIDATES, 8 * k_in)
    for j in range(n_slots):  # empty slots: a copy of the first (nearest) one, "off"
        empty = np.broadcast_to((j >= n)[:, None], (m, NUM_CANDIDATES))
        lo = 7 + 8 * j
        x[..., lo : lo + 7] = np.where(empty[..., None], x[..., 7:14], x[..., lo : lo + 7])
        x[..., lo + 7] = np.where(empty, 0.0, x[..., lo + 7])

    state_values = np.zeros((m, NUM_CANDIDATES))
    if needs_net.any():
        state_values[needs_net] = _state_values(net, x[needs_net], gb, chunk=_CHUNK)
    state_values = np.where(reached, gamma ** (to_goal_next / dt_normal), state_values)

    horizon = 0.2 * dt[:, None] + 0.8 * sp / pref[:, None] * dt[:, None]
    discount = gamma ** (horizon * pref[:, None] / dt_normal)
    values = rewards + discount * state_values
    best = np.argmax(values, axis=1) if m else np.zeros(0, dtype=np.int64)
    rescored = np.zeros(m, dtype=bool)
    if tie_tol is not None and m:
        # a near-tie between actions that differ (beyond the last bits) and that the network scored
        chosen = acts[rows, best]
        other_action = np.any(np.abs(acts - chosen[:, None, :]) > 1e-9, axis=2)
        contenders = values >= (values[rows, best] - tie_tol)[:, None]
        rescored = np.any(other_action & contenders, axis=1) & np.any(contenders & needs_net, axis=1)
        for r in np.flatnonzero(rescored):
            sel = needs_net[r]
            state_values[r, sel] = _state_values(net, np.ascontiguousarray(x[r, sel]), gb)
            values[r] = rewards[r] + discount[r] * state_values[r]
            best[r] = int(np.argmax(values[r]))
    return {
        "actions": acts,
        "values": values,
        "rewards": rewards,
        "state_values": state_values,
        "min_dists": min_dists,
        "collide": collide,
        "reached": reached,
        "needs_net": needs_net,
        "cur_dist": cur_dist,
        "dt": dt,
        "best": best,
        "rescored": rescored,
        "net_input": x,
        "action": acts[rows, best],
    }


def find_next_actions(net, agent_states, other_states, other_actions, n_others,
                      tie_tol: float | None = _TIE_TOL) -> np.ndarray:
    """[M, 2] (speed, absolute heading): for each row m, what
    ``net.find_next_action(agent_states[m], [other_states[m, k] for k < n_others[m]],
    [other_actions[m, k] for k < n_others[m]])`` returns.

    agent_states [M, 10] and other_states [M, K, 10] are legacy CADRL vectors
    ``[x, y, vx, vy, heading, v_pref, goal_x, goal_y, radius, turning_dir]``; other_actions
    [M, K, 2] are (speed, angle); n_others [M] in 1..K (K <= 3) counts the valid others, stored in
    the first slots in the order the per-row query would get them. Unused slots may hold anything
    finite. ``net.current_value`` is not updated. tie_tol: see the module doc (None: no re-scoring).
    """
    return evaluate(net, agent_states, other_states, other_actions, n_others, tie_tol)["action"]


def act_batched(policy, state, controlled: np.ndarray) -> np.ndarray:
    """What ``policy.act(state, controlled)`` returns for a ``CADRLPolicy``: [B, N, 2] (speed,
    heading change), with one batched query for every controlled active agent of the step (the
    neighbour choice and the legacy vectors are the policy's own; it advances the policy's
    turning state as ``act`` does)."""
    from commgen_swarm.agent_model import wrap_angle
    from commgen_swarm.policies.cadrl import filtered_velocity, observed_neighbours

    policy._track_turning(state)
    legacy = policy.planning_states(state, controlled)
    visible = policy.visible_agents(state, controlled)
    out = np.zeros(state.position.shape)
    todo = np.argwhere(controlled & state.active)
    if not len(todo):
        return out
    filtered: dict[tuple[int, int], np.ndarray] = {}  # the expert's velocity filter, once per agent seen

    def velocity(b: int, j: int) -> np.ndarray:
        if (b, j) not in filtered:  # decide's own function: the same numbers to the last bit
            filtered[b, j] = filtered_velocity(state.velocity[b, j], state.prev_velocity[b, j])
        return filtered[b, j]

    k = policy.max_observed
    agents, others, actions, counts, where, alone = [], [], [], [], [], []
    for b, i in todo:
        nbrs = observed_neighbours(state, int(b), int(i), k, None if visible is None else visible[b, i])
        if not nbrs:
            alone.append((b, i))
            continue
        o = np.zeros((k, 10))
        a = np.zeros((k, 2))
        o[: len(nbrs)] = legacy[b, nbrs]
        a[: len(nbrs)] = [velocity(int(b), j) for j in nbrs]
        agents.append(legacy[b, i])
        others.append(o)
        actions.append(a)
        counts.append(len(nbrs))
        where.append((b, i))
    for b, i in alone:  # nobody else in the episode: straight to the goal, as decide does
        to_goal = state.goal[b, i] - state.position[b, i]
        out[b, i] = [state.pref_speed[b, i],
                     float(wrap_angle(np.arctan2(to_goal[1], to_goal[0]) - state.heading[b, i]))]
    if where:
        agents, others, actions, counts = np.array(agents), np.array(others), np.array(actions), np.array(counts)
        best = np.concatenate([  # in blocks of agents: a block's arrays stay ~60 MB (7,200 at once: 450 MB)
            find_next_actions(policy.net, agents[lo:lo + _AGENTS_PER_QUERY], others[lo:lo + _AGENTS_PER_QUERY],
                              actions[lo:lo + _AGENTS_PER_QUERY], counts[lo:lo + _AGENTS_PER_QUERY])
            for lo in range(0, len(where), _AGENTS_PER_QUERY)])
        bi = np.array(where)
        out[bi[:, 0], bi[:, 1], 0] = best[:, 0]
        out[bi[:, 0], bi[:, 1], 1] = wrap_angle(best[:, 1] - state.heading[bi[:, 0], bi[:, 1]])
    return out
