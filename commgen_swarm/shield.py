"""A local safety filter on the learned policy's command (beyond the paper; off by default).

The flow policy imitates an expert that saw every neighbour; our agent sees one (the nearest) plus
what the messages say, and at 8 agents most of its failures are collisions. The shield checks the
policy's command against the nearest neighbour of the agent's own 8-number observation, with
nothing else (no privileged state, no messages), and replaces it only when it would bring the two
discs closer than their radii plus a margin within a look-ahead time, assuming the neighbour keeps
its velocity (a velocity-obstacle test, the same test ORCA and classic VO planners build on).
The replacement is the safe candidate command whose velocity is nearest the policy's; when no
candidate is safe, the one whose closest approach is largest. With ``goal_tolerance`` set, a
candidate's look-ahead ends where it would bring the agent within that distance of its goal (an
agent that arrives stops, and the simulator never marks an arrived agent collided).

With ``messages`` set (a further option, for checkpoints whose messages carry the sender's pose:
``ModelConfig.message_pose``) the same test runs against more discs than the observed neighbour:
``"senders"`` adds every agent heard this step, at the position and velocity its message carries
(its radius from the observation in it); ``"seen"`` adds, besides, the nearest neighbour each
sender observes (its observation's neighbour block, placed by the sender's pose; radius unknown,
taken as ``neighbour_radius``), so a silent agent one peer sees is avoided by all who hear that
peer. Only what was heard this step counts (a held message's pose is old). Messages are the
learned network's wire format ``[M(o_j) (d), o_j (8), pose_j (5)]``: :func:`message_obstacles`.
With messages on, ``silent_horizon_s`` / ``silent_margin`` give the observed neighbour its own
look-ahead and clearance when no sender heard this step stands where it is
(:func:`silent_neighbour`) and it moves (``silent_min_speed``): an agent that does not talk is one
that may not yield; ``silent_radius``, the size assumed for such a neighbour, moving or not (a
message carries its sender's radius, the observation does not).

What the observation gives (ego frame, :mod:`commgen_swarm.observation`): the neighbour's relative
position ``p`` and relative velocity ``v_j - v_i``. The agent's own velocity ``v_i`` is its last
executed command (speed along the heading phi), which every agent knows; so the neighbour's
velocity is ``v_rel + v_i``. (In the process runtime a late action makes the world hold the
previous command, so for that step the agent's idea of its own speed is off by the difference.)
The neighbour's radius is not observed: the shield assumes ``neighbour_radius`` (None: the
agent's own radius). The candidates are clipped to the agent's limits before they are tested,
so what is tested is what the simulator executes.

Shapes: M agents; obs [M, 8]; commands [M, 2] (speed, heading change).
"""

from __future__ import annotations

import math

import numpy as np
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.observation import NO_NEIGHBOUR


class ShieldConfig(BaseModel):
    """Settings of the local safety filter."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    horizon_s: float = Field(1.0, gt=0.0, description="look-ahead time of the collision test (s)")
    margin: float = Field(0.05, ge=0.0, description="clearance kept beyond the two radii (m)")
    neighbour_radius: float | None = Field(None, gt=0.0, description="assumed radius of the neighbour "
                                           "(m; None: the agent's own radius)")
    headings: int = Field(24, ge=1, description="candidate heading changes, evenly over the turn limit")
    speed_fractions: tuple[float, ...] = Field((1.0, 0.5, 0.0), min_length=1, description="candidate "
                                               "speeds as fractions of v_pref, each in [0, 1] (0: stop, "
                                               "keeping the policy's heading change)")
    goal_tolerance: float | None = Field(
        None, ge=0.0, description="the task's arrival radius (m; the simulator's goal_tolerance): a "
        "candidate's look-ahead ends where it would reach the agent's goal, since an agent that arrives "
        "stops there and is never the one that collides (None: the whole horizon)")
    messages: Literal["off", "senders", "seen"] = Field(
        "off", description="also test against the agents heard this step ('senders', at the pose their "
        "messages carry) and the neighbours those agents observe ('seen'); needs a message_pose checkpoint")

    silent_horizon_s: float | None = Field(
        None, gt=0.0, description="with messages: the look-ahead against an observed neighbour that no "
        "message heard this step places (a silent agent: non-cooperative, or its message lost) (s; None: "
        "horizon_s)")
    silent_margin: float | None = Field(None, ge=0.0, description="with messages: the clearance kept from "
                                        "such a silent neighbour (m; None: margin)")
    silent_min_speed: float = Field(0.05, ge=0.0, description="a silent neighbour slower than this (m/s; an "
                                    "arrived agent standing) gets the usual look-ahead and clearance")
    silent_match: float = Field(0.2, gt=0.0, description="a heard sender within this distance of the observed "
                                "neighbour is taken to be it (m)")
    silent_radius: float | None = Field(
        None, gt=0.0, description="with messages: the radius assumed for an observed neighbour that no message "
        "heard this step places, moving or standing (the observation does not carry it; a sender's message "
        "does) (m; None: as neighbour_radius)")

    @model_validator(mode="after")
    def _silent_needs_messages(self) -> "ShieldConfig":
        silent = (self.silent_horizon_s, self.silent_margin, self.silent_radius)
        if any(v is not None for v in silent) and self.messages == "off":
            raise ValueError("silent_horizon_s / silent_margin / silent_radius tell a silent neighbour from the "
                             "senders heard: set messages to 'senders' or 'seen'")
        return self

    @field_validator("speed_fractions")
    @classmethod
    def _fractions_in_range(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0.0 <= f <= 1.0 for f in v):
            raise ValueError(f"speed fractions must lie in [0, 1], got {v}")
        return v


def shield_setting(value: "bool | dict | ShieldConfig | None") -> "ShieldConfig | None":
    """An option's filter: True -> the defaults, a dict -> its fields, False/None -> off."""
    if isinstance(value, ShieldConfig) or value is None:
        return value
    if isinstance(value, bool):
        return ShieldConfig() if value else None
    if isinstance(value, dict):
        return ShieldConfig(**value)
    raise TypeError(f"shield must be true/false, a ShieldConfig or its fields, got {value!r}")


def own_velocity(obs: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The agent's velocity in its ego frame from its last speed: obs [M, 8], speed [M] -> [M, 2]."""
    phi = obs[:, 1]
    return speed[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)


def command_velocity(obs: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """Ego-frame velocity a command gives: obs [M, 8], commands [M, C, 2] -> [M, C, 2]."""
    heading = obs[:, 1, None] + commands[..., 1]
    return commands[..., 0, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)


def arrival_time(d_goal: np.ndarray, v: np.ndarray, tolerance: float | None) -> np.ndarray:
    """When moving at v (ego frame, the goal at (d_goal, 0)) first brings the agent within
    ``tolerance`` of its goal: d_goal [M], v [M, C, 2] -> [M, C] seconds (inf: never, or no
    tolerance given). Solves |v t - g| = tolerance for its smaller root."""
    if tolerance is None:
        return np.full(v.shape[:-1], np.inf)
    d = np.asarray(d_goal, dtype=np.float64)[:, None]
    vv = np.sum(v * v, axis=-1)
    along = v[..., 0] * d
    disc = along * along - vv * (d * d - tolerance * tolerance)
    t = (along - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(vv, 1e-12)
    return np.where(d <= tolerance, 0.0, np.where((disc >= 0.0) & (along > 0.0) & (vv > 0.0), t, np.inf))


def _arrival_time_one(d_goal: float, v_x: float, v_y: float, tolerance: float | None) -> float:
    """:func:`arrival_time` for one agent's one command, in plain floats."""
    if tolerance is None:
        return math.inf
    if d_goal <= tolerance:
        return 0.0
    vv, along = v_x * v_x + v_y * v_y, v_x * d_goal
    disc = along * along - vv * (d_goal * d_goal - tolerance * tolerance)
    if disc < 0.0 or along <= 0.0 or vv <= 0.0:
        return math.inf
    return (along - math.sqrt(disc)) / max(vv, 1e-12)


def closest_approach(p: np.ndarray, w: np.ndarray, horizon: float) -> np.ndarray:
    """Smallest |p + w t| over t in [0, horizon]: p [M, 1, 2] (neighbour minus self), w [M, C, 2]
    (neighbour's velocity minus ours) -> [M, C]."""
    ww = np.sum(w * w, axis=-1)
    t = np.clip(-np.sum(p * w, axis=-1) / np.maximum(ww, 1e-12), 0.0, horizon)
    return np.linalg.norm(p + w * t[..., None], axis=-1)


def candidate_turns(limits: AgentLimits, config: ShieldConfig) -> np.ndarray:
    """Candidate heading changes: ``headings`` evenly over the turn limit, and always 0 -> [H]."""
    h = limits.max_heading_change
    turns = np.linspace(-h, h, config.headings, endpoint=h < np.pi)
    return np.union1d(turns, [0.0])


def candidate_commands(obs: np.ndarray, commands: np.ndarray, limits: AgentLimits,
                       config: ShieldConfig) -> np.ndarray:
    """The policy's command first, then every (moving speed, heading change) of the grid, then
    "stop" with the policy's own heading change (one stop: all stops have the same velocity), all
    within the agent's limits: [M, C, 2]."""
    turns = candidate_turns(limits, config)
    moving = np.asarray([f for f in config.speed_fractions if f > 0.0], dtype=np.float64)
    speeds = obs[:, 2, None, None] * moving[None, :, None]                 # [M, S, 1]
    grid = np.stack(np.broadcast_arrays(speeds, np.broadcast_to(turns, speeds.shape[:2] + turns.shape)),
                    axis=-1).reshape(len(obs), -1, 2)
    parts = [commands[:, None, :], grid]
    if any(f == 0.0 for f in config.speed_fractions):
        parts.append(np.stack([np.zeros(len(obs)), commands[:, 1]], axis=-1)[:, None, :])
    return limits.clip(np.concatenate(parts, axis=1), obs[:, 2, None])


def _alone(obs: np.ndarray) -> np.ndarray:
    """Rows whose neighbour block is the observation's "nobody around" placeholder: [M] bool."""
    return np.all(obs[:, 4:8] == NO_NEIGHBOUR, axis=-1)


def command_is_safe(obs: np.ndarray, speed: float, turn: float, last_speed: float, config: ShieldConfig) -> bool:
    """The test of :func:`shield_commands` for one agent's one command, in plain floats (the
    per-agent hot path runs it first and builds the candidate grid only when it fails).
    obs: [8]."""
    if (obs[4] == NO_NEIGHBOUR[0] and obs[5] == NO_NEIGHBOUR[1] and obs[6] == NO_NEIGHBOUR[2]
            and obs[7] == NO_NEIGHBOUR[3]):
        return True  # nobody around (the placeholder _alone tests for)
    phi, r, p_x, p_y = float(obs[1]), float(obs[3]), float(obs[4]), float(obs[5])
    r_j = r if config.neighbour_radius is None else config.neighbour_radius
    reach = r + r_j + config.margin
    c, s = math.cos(phi), math.sin(phi)
    vj_x, vj_y = float(obs[6]) + last_speed * c, float(obs[7]) + last_speed * s
    u_x, u_y = speed * math.cos(phi + turn), speed * math.sin(phi + turn)
    w_x, w_y = vj_x - u_x, vj_y - u_y
    pw = p_x * w_x + p_y * w_y
    if math.hypot(p_x, p_y) < reach:
        return pw >= 0.0
    horizon = min(config.horizon_s, _arrival_time_one(float(obs[0]), u_x, u_y, config.goal_tolerance))
    t = min(max(-pw / max(w_x * w_x + w_y * w_y, 1e-12), 0.0), horizon)
    return math.hypot(p_x + w_x * t, p_y + w_y * t) >= reach


def _room(p: np.ndarray, v: np.ndarray, reach: np.ndarray, valid: np.ndarray, v_cand: np.ndarray,
          horizon: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The collision test of every candidate against J discs: p [M, J, 2] their positions relative
    to the agent, v [M, J, 2] their velocities, reach [M, J] radii sum + margin, valid [M, J]
    (False: no disc there); v_cand [M, C, 2] the candidates' velocities, all in the agent's ego
    frame; horizon a float, [M, C] (each candidate's look-ahead) or [M, J, C] (per disc too) -> (safe [M, C] bool: safe from
    every disc, room [M, C]: the smallest closest approach minus reach over the discs, +inf with none)."""
    w = v[:, :, None, :] - v_cand[:, None, :, :]                           # [M, J, C, 2]
    pj = p[:, :, None, :]
    pw = np.sum(pj * w, axis=-1)                                           # [M, J, C]
    horizon = np.asarray(horizon, dtype=np.float64)
    horizon = horizon[:, None, :] if horizon.ndim == 2 else horizon        # [M, C], or [M, J, C] per disc
    t = np.clip(-pw / np.maximum(np.sum(w * w, axis=-1), 1e-12), 0.0, horizon)
    approach = np.linalg.norm(pj + w * t[..., None], axis=-1)
    inside = (np.linalg.norm(p, axis=-1) < reach)[..., None]               # [M, J, 1]
    safe = np.where(inside, pw >= 0.0, approach >= reach[..., None]) | ~valid[..., None]
    room = np.where(valid[..., None], approach - reach[..., None], np.inf)
    return safe.all(axis=1), room.min(axis=1)


def shield_commands(obs: np.ndarray, commands: np.ndarray, last_speed: np.ndarray, limits: AgentLimits,
                    config: ShieldConfig, others: tuple[np.ndarray, ...] | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Filter commands. obs [M, 8]; commands [M, 2] (within limits); last_speed [M] (the speed
    executed last step); others: further discs to keep clear of, (p [M, J, 2], v [M, J, 2],
    radius [M, J], valid [M, J]) in each agent's ego frame (:func:`message_obstacles`), or None
    -> (commands [M, 2], replaced [M] bool)."""
    obs = np.asarray(obs, dtype=np.float64).reshape(-1, 8)
    commands = np.asarray(commands, dtype=np.float64).reshape(-1, 2)
    if len(obs) == 0:
        return commands.copy(), np.zeros(0, dtype=bool)
    # the filter tests commands as the simulator will execute them
    commands = limits.clip(commands, obs[:, 2])
    p = obs[:, None, 4:6]
    v = (obs[:, 6:8] + own_velocity(obs, np.asarray(last_speed, dtype=np.float64).reshape(-1)))[:, None]
    r_j = obs[:, 3] if config.neighbour_radius is None else np.full(len(obs), config.neighbour_radius)
    radius, valid = r_j[:, None], ~_alone(obs)[:, None]
    if others is not None and config.silent_radius is not None:  # a silent neighbour's size is not known
        radius = np.where(silent_neighbour(obs, others, config), config.silent_radius, r_j)[:, None]
    if others is not None:
        p, v, radius, valid = (np.concatenate([a, np.asarray(b, dtype=a.dtype)], axis=1)
                               for a, b in zip((p, v, radius, valid), others))
    reach = obs[:, 3, None] + radius + config.margin                       # [M, J]
    cand = candidate_commands(obs, commands, limits, config)               # [M, C, 2]
    v_cand = command_velocity(obs, cand)                                   # [M, C, 2]
    arrival = arrival_time(obs[:, 0], v_cand, config.goal_tolerance)       # [M, C]
    horizon = np.minimum(config.horizon_s, arrival)
    if others is not None and (config.silent_horizon_s is not None or config.silent_margin is not None):
        silent = silent_neighbour(obs, others, config) & (np.linalg.norm(v[:, 0], axis=-1) >= config.silent_min_speed)
        if config.silent_margin is not None:
            reach[:, 0] += np.where(silent, config.silent_margin - config.margin, 0.0)
        if config.silent_horizon_s is not None:
            per_disc = np.broadcast_to(horizon[:, None, :], (len(obs), p.shape[1], horizon.shape[1])).copy()
            per_disc[:, 0] = np.where(silent[:, None], np.minimum(config.silent_horizon_s, arrival), horizon)
            horizon = per_disc                                             # [M, J, C]
    safe, room = _room(p, v, reach, valid, v_cand, horizon)
    if safe[:, 0].all():
        return commands.copy(), np.zeros(len(obs), dtype=bool)
    cost = np.sum((v_cand - v_cand[:, :1]) ** 2, axis=-1)
    cost = np.where(safe, cost, 1e6 - room)                                # unsafe: keep the most room
    best = np.argmin(cost, axis=1)
    replaced = ~safe[:, 0]
    chosen = cand[np.arange(len(obs)), best]
    out = np.where(replaced[:, None], chosen, commands)
    return out, replaced


def silent_neighbour(obs: np.ndarray, others: tuple[np.ndarray, ...], config: ShieldConfig) -> np.ndarray:
    """Whether each agent's observed neighbour is silent: no sender heard this step stands within
    ``config.silent_match`` of it. obs [M, 8]; others :func:`message_obstacles`' discs (the senders
    first: with "seen" the second half are the neighbours they observe, who need not talk) -> [M] bool
    (False with no neighbour in view)."""
    p, _, _, valid = others
    senders = p.shape[1] // 2 if config.messages == "seen" else p.shape[1]
    gap = np.linalg.norm(p[:, :senders] - obs[:, None, 4:6], axis=-1)     # [M, J]
    heard_there = np.any(valid[:, :senders] & (gap < config.silent_match), axis=1)
    return ~_alone(obs) & ~heard_there


def _to_ego(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """World-frame vectors [M, J, 2] into frames turned by angle [M] -> [M, J, 2]."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x + s * y, c * y - s * x], axis=-1)


def _to_world(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """The inverse of :func:`_to_ego`: vectors [M, J, 2] in frames turned by angle [M, J]."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def message_obstacles(own: np.ndarray, messages: np.ndarray, heard: np.ndarray, learned_dim: int,
                      config: ShieldConfig) -> tuple[np.ndarray, ...] | None:
    """The discs ``config.messages`` adds, from what each agent heard this step.

    own [M, 13] the deciding agents' inputs (observation 8 + shared-frame pose 5: x, y, heading,
    v_x, v_y); messages [M, J, learned_dim + 13] what they could hear, heard [M, J] bool which
    they did -> (p [M, J', 2], v [M, J', 2], radius [M, J'], valid [M, J']) in each agent's ego
    frame (x towards its goal), J' = J ("senders") or 2 J ("seen"); None when the option is off.
    A seen neighbour that is the agent itself (within a quarter of its radius) is left out."""
    if config.messages == "off":
        return None
    own = np.asarray(own, dtype=np.float64)
    if own.shape[-1] != 13:
        raise ValueError("the filter's messages option needs the shared-frame pose (a message_pose checkpoint)")
    m = np.asarray(messages, dtype=np.float64)
    heard = np.asarray(heard, dtype=bool)
    obs_j, pose_j = m[..., learned_dim:learned_dim + 8], m[..., learned_dim + 8:learned_dim + 13]
    frame = own[:, 8 + 2] - own[:, 1]                    # world angle of the agent's x axis (heading - phi)
    p_i = own[:, None, 8:10]
    p = _to_ego(pose_j[..., 0:2] - p_i, frame)
    v = _to_ego(pose_j[..., 3:5], frame)
    radius = obs_j[..., 3]
    valid = heard
    if config.messages == "seen":
        frame_j = pose_j[..., 2] - obs_j[..., 1]         # each sender's own x axis in the world
        at = pose_j[..., 0:2] + _to_world(obs_j[..., 4:6], frame_j)
        vel = pose_j[..., 3:5] + _to_world(obs_j[..., 6:8], frame_j)
        seen = heard & ~np.all(obs_j[..., 4:8] == NO_NEIGHBOUR, axis=-1)
        seen &= np.linalg.norm(at - p_i, axis=-1) > 0.25 * own[:, None, 3]
        r_seen = own[:, None, 3] if config.neighbour_radius is None else config.neighbour_radius
        p = np.concatenate([p, _to_ego(at - p_i, frame)], axis=1)
        v = np.concatenate([v, _to_ego(vel, frame)], axis=1)
        radius = np.concatenate([radius, np.broadcast_to(r_seen, seen.shape)], axis=1)
        valid = np.concatenate([valid, seen], axis=1)
    return p, v, radius, valid
