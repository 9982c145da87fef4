"""The one simulator core: unicycle agents, vectorised over episodes and agents.

Data collection, evaluation, benchmarks and the runtime's world process all step this class;
there is no other copy of the dynamics.

Dynamics (paper Eq. 1, with gym-collision-avoidance's ``UnicycleDynamics`` convention: turn, then
move at the new heading for one step)::

    theta' = wrap(theta + dtheta)
    v'     = v_cmd [cos theta', sin theta']
    p'     = p + v' dt

Episode rules (defaults = the reference environment's evaluation settings):

* arrival: ``|p - g| <= goal_tolerance`` after the move;
* collision: ``|p_i - p_j| <= r_i + r_j`` checked at the discrete steps after all agents moved;
  an agent that has arrived is never marked collided, only the one that hits it;
* time-out: after ``timeout_ratio * max(|start - goal| - goal_tolerance, 0) / v_pref`` seconds
  (at least one step);
* a done agent (arrived, collided, timed out) stops with zero velocity and stays an obstacle;
* an episode ends when every agent is done.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from commgen_swarm.agent_model import AgentLimits, unicycle_step, wrap_angle
from commgen_swarm.episode import ACTIVE, ARRIVED, COLLIDED, STATUS_NAMES, TIMED_OUT, horizon_steps, time_limits
from commgen_swarm.observation import global_reference, local_observations

__all__ = ["ACTIVE", "ARRIVED", "COLLIDED", "STATUS_NAMES", "TIMED_OUT", "Cases", "SimConfig", "Simulator",
           "WorldState"]


@dataclass
class Cases:
    """Initial conditions of B episodes with N agents each.

    start, goal: [B, N, 2]; radius, pref_speed, heading: [B, N] (heading defaults to facing the goal);
    episode_ids: [B] int, each case's number in the set it came from (default 0..B-1). Sub-batches
    keep their cases' numbers, so a policy that keys its randomness on them
    (:mod:`commgen_swarm.model.noise`) gives every case the same outcome however the set is split.
    seeds: [B] int or None, the seed each case's random streams are keyed on, for a batch that
    joins cases of several evaluation seeds (None: the policy's own seed for all).
    blackout: [B] float or None, the fraction of each case's steps in which no message gets
    through (the learned policy's mask model, ``eval --dropout``), for a batch that joins cases of
    several levels (None: the policy's own setting for all).
    """

    start: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    pref_speed: np.ndarray
    heading: np.ndarray | None = None
    episode_ids: np.ndarray | None = None
    seeds: np.ndarray | None = None
    blackout: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.start = np.asarray(self.start, dtype=np.float64)
        self.goal = np.asarray(self.goal, dtype=np.float64)
        self.radius = np.asarray(self.radius, dtype=np.float64)
        self.pref_speed = np.asarray(self.pref_speed, dtype=np.float64)
        if self.start.ndim == 2:  # a single episode
            self.start, self.goal = self.start[None], self.goal[None]
            self.radius, self.pref_speed = self.radius[None], self.pref_speed[None]
            if self.heading is not None:
                self.heading = np.asarray(self.heading, dtype=np.float64)[None]
        b, n = self.start.shape[:2]
        for name, arr, shape in (
            ("start", self.start, (b, n, 2)),
            ("goal", self.goal, (b, n, 2)),
            ("radius", self.radius, (b, n)),
            ("pref_speed", self.pref_speed, (b, n)),
        ):
            if arr.shape != shape:
                raise ValueError(f"Cases.{name} must be {shape}, got {arr.shape}")
        if np.any(self.radius <= 0) or np.any(self.pref_speed <= 0):
            raise ValueError("radius and pref_speed must be positive")
        if self.heading is None:
            d = self.goal - self.start
            self.heading = np.arctan2(d[..., 1], d[..., 0])
        self.heading = np.asarray(self.heading, dtype=np.float64).reshape(b, n)
        self.episode_ids = (np.arange(b, dtype=np.int64) if self.episode_ids is None
                            else np.asarray(self.episode_ids, dtype=np.int64).reshape(b))
        if self.seeds is not None:
            self.seeds = np.asarray(self.seeds, dtype=np.int64).reshape(b)
        if self.blackout is not None:
            self.blackout = np.asarray(self.blackout, dtype=np.float64).reshape(b)
            if np.any((self.blackout < 0) | (self.blackout > 1)):
                raise ValueError("Cases.blackout: fractions must lie in [0, 1]")

    @property
    def batch_size(self) -> int:
        return self.start.shape[0]

    @property
    def num_agents(self) -> int:
        return self.start.shape[1]

    def select(self, index) -> "Cases":
        """Sub-batch of episodes (index: slice or int array)."""
        return Cases(
            self.start[index], self.goal[index], self.radius[index],
            self.pref_speed[index], self.heading[index], np.atleast_1d(self.episode_ids[index]),
            None if self.seeds is None else np.atleast_1d(self.seeds[index]),
            None if self.blackout is None else np.atleast_1d(self.blackout[index]),
        )

    @staticmethod
    def concatenate(parts: list["Cases"]) -> "Cases":
        return Cases(
            np.concatenate([p.start for p in parts]),
            np.concatenate([p.goal for p in parts]),
            np.concatenate([p.radius for p in parts]),
            np.concatenate([p.pref_speed for p in parts]),
            np.concatenate([p.heading for p in parts]),
        )  # a new set: its cases are numbered 0..B-1

    @staticmethod
    def join_seeds(parts: list["Cases"], seeds: list[int], blackout: list[float] | None = None) -> "Cases":
        """One batch of the case sets ``parts``, each generated with (and keyed on) its seed, and
        run with its blackout fraction (None: the policy's own): every case keeps its number and
        carries its set's seed, so a policy keyed on (seed, number) gives each the outcome it has
        in its own set."""
        joined = Cases.concatenate(parts)
        joined.episode_ids = np.concatenate([p.episode_ids for p in parts])
        per_case = lambda values, dtype: np.concatenate([np.full(p.batch_size, v, dtype=dtype)
                                                         for p, v in zip(parts, values)])
        joined.seeds = per_case([int(s) for s in seeds], np.int64)
        if blackout is not None:
            joined.blackout = per_case([float(d) for d in blackout], np.float64)
            Cases.__post_init__(joined)  # validated
        return joined


class SimConfig:
    """Plain holder for the episode rules (validated where it is built: the scenario schema)."""

    def __init__(
        self,
        dt: float = 0.1,
        goal_tolerance: float = 0.2,
        timeout_ratio: float = 8.0,
        limits: AgentLimits | None = None,
    ) -> None:
        if dt <= 0 or goal_tolerance < 0 or timeout_ratio <= 0:
            raise ValueError("dt and timeout_ratio must be positive, goal_tolerance >= 0")
        self.dt = float(dt)
        self.goal_tolerance = float(goal_tolerance)
        self.timeout_ratio = float(timeout_ratio)
        self.limits = limits or AgentLimits()


@dataclass
class WorldState:
    """Full (privileged) state of B episodes. Arrays are [B, N, ...] float64 unless noted.

    ``prev_velocity`` is the velocity one step earlier (used by SA-CADRL's velocity filter).
    """

    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    prev_velocity: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    pref_speed: np.ndarray
    status: np.ndarray  # [B, N] int8, ACTIVE/ARRIVED/COLLIDED/TIMED_OUT
    step: int = 0
    time: float = 0.0
    last_action: np.ndarray = field(default=None)  # [B, N, 2] as executed (after clipping)
    episode_id: np.ndarray = field(default=None)  # [B] int64, Cases.episode_ids (None: 0..B-1)
    episode_seed: np.ndarray | None = field(default=None)  # [B] int64, Cases.seeds (None: the policy's seed)
    episode_blackout: np.ndarray | None = field(default=None)  # [B] float64, Cases.blackout (None: the policy's)

    def episode_ids(self) -> np.ndarray:
        """[B] int64: each episode's case number (0..B-1 when the state was built without them)."""
        if self.episode_id is None:
            return np.arange(self.batch_size, dtype=np.int64)
        return np.asarray(self.episode_id, dtype=np.int64)

    @property
    def active(self) -> np.ndarray:
        """[B, N] bool: agents still moving."""
        return self.status == ACTIVE

    @property
    def batch_size(self) -> int:
        return self.position.shape[0]

    @property
    def num_agents(self) -> int:
        return self.position.shape[1]

    def copy(self) -> "WorldState":
        return dataclasses.replace(
            self, **{f.name: np.copy(getattr(self, f.name)) for f in dataclasses.fields(self)
                     if isinstance(getattr(self, f.name), np.ndarray)}
        )


class Simulator:
    """Vectorised multi-agent unicycle world.

    >>> sim = Simulator(cases)            # cases: Cases with [B, N, ...]
    >>> obs = sim.observations()          # [B, N, 8]
    >>> sim.step(actions)                 # actions: [B, N, 2] (speed, heading change)
    >>> sim.done                          # True when every agent of every episode is done
    """

    def __init__(self, cases: Cases, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.cases = cases
        b, n = cases.batch_size, cases.num_agents
        zeros2 = np.zeros((b, n, 2))
        self.state = WorldState(
            position=cases.start.copy(),
            heading=wrap_angle(cases.heading.copy()),
            velocity=zeros2.copy(),
            prev_velocity=zeros2.copy(),
            goal=cases.goal.copy(),
            radius=cases.radius.copy(),
            pref_speed=cases.pref_speed.copy(),
            status=np.zeros((b, n), dtype=np.int8),
            last_action=zeros2.copy(),
            episode_id=cases.episode_ids.copy(),
            episode_seed=None if cases.seeds is None else cases.seeds.copy(),
            episode_blackout=None if cases.blackout is None else cases.blackout.copy(),
        )
        self.time_limit = time_limits(cases.start, cases.goal, cases.pref_speed, self.config.goal_tolerance,
                                      self.config.timeout_ratio, self.config.dt)  # [B, N] s
        self.time_to_goal = np.full((b, n), np.nan)
        self.path_length = np.zeros((b, n))
        self.min_separation = np.full((b, n), np.inf)
        self.end_step = np.full((b, n), -1, dtype=np.int64)
        self._update_separation()
        # agents that start on their goal are done at t=0, as in the reference env's first check
        at_goal = self._distance_to_goal() <= self.config.goal_tolerance
        self._finish(at_goal, ARRIVED)

    # ------------------------------------------------------------------ views
    def observations(self) -> np.ndarray:
        """Local observations o_i (paper Sec. II-B): [B, N, 8]."""
        s = self.state
        return local_observations(s.position, s.velocity, s.heading, s.goal, s.radius, s.pref_speed)

    def global_reference(self) -> np.ndarray:
        """Privileged teacher input g_i: [B, N, 4] (world-frame ego and goal coordinates)."""
        return global_reference(self.state.position, self.state.goal)

    @property
    def done(self) -> bool:
        return not bool(np.any(self.state.active))

    @property
    def episode_done(self) -> np.ndarray:
        """[B] bool."""
        return ~np.any(self.state.active, axis=1)

    # ------------------------------------------------------------------ dynamics
    def step(self, actions: np.ndarray) -> WorldState:
        """Advance one dt. actions: [B, N, 2] = (speed, heading change); rows of done agents are
        ignored. Commands are clipped to the agent model first."""
        s, cfg = self.state, self.config
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != s.position.shape:
            raise ValueError(f"actions must be {s.position.shape}, got {actions.shape}")
        moving = s.active
        cmd = cfg.limits.clip(actions, s.pref_speed)
        cmd = np.where(moving[..., None], cmd, 0.0)

        # done agents get the zero command: they stay where they are (p + 0 dt), heading unchanged
        position, heading, velocity = unicycle_step(s.position, s.heading, cmd[..., 0], cmd[..., 1], cfg.dt)
        s.prev_velocity = s.velocity
        s.velocity = np.where(moving[..., None], velocity, 0.0)
        displacement = s.velocity * cfg.dt
        s.position = position
        s.heading = np.where(moving, heading, s.heading)
        s.last_action = cmd
        self.path_length += np.linalg.norm(displacement, axis=-1)
        s.step += 1
        s.time = s.step * cfg.dt
        self._apply_rules(moving)
        return s

    def _distance_to_goal(self) -> np.ndarray:
        return np.linalg.norm(self.state.goal - self.state.position, axis=-1)

    def _pair_collisions(self) -> np.ndarray:
        """[B, N] bool: touching (|p_i - p_j| <= r_i + r_j) some other agent."""
        s = self.state
        diff = s.position[:, :, None, :] - s.position[:, None, :, :]
        dist = np.linalg.norm(diff, axis=-1)
        touch = dist <= s.radius[:, :, None] + s.radius[:, None, :]
        n = s.num_agents
        touch[:, np.arange(n), np.arange(n)] = False
        return touch.any(axis=-1)

    def _update_separation(self) -> None:
        s = self.state
        n = s.num_agents
        if n < 2:
            return
        diff = s.position[:, :, None, :] - s.position[:, None, :, :]
        surface = np.linalg.norm(diff, axis=-1) - s.radius[:, :, None] - s.radius[:, None, :]
        surface[:, np.arange(n), np.arange(n)] = np.inf
        self.min_separation = np.minimum(self.min_separation, surface.min(axis=-1))

    def _apply_rules(self, moved: np.ndarray) -> None:
        s = self.state
        self._update_separation()
        arrived = moved & (self._distance_to_goal() <= self.config.goal_tolerance)
        self._finish(arrived, ARRIVED)
        collided = s.active & self._pair_collisions()
        self._finish(collided, COLLIDED)
        timed_out = s.active & (s.time >= self.time_limit - 1e-9)
        self._finish(timed_out, TIMED_OUT)

    def _finish(self, mask: np.ndarray, status: int) -> None:
        s = self.state
        mask = mask & s.active
        if not mask.any():
            return
        s.status = np.where(mask, np.int8(status), s.status)
        if status == ARRIVED:
            self.time_to_goal = np.where(mask, s.time, self.time_to_goal)
        self.end_step = np.where(mask, s.step, self.end_step)
        # a done agent stops and stays an obstacle
        s.velocity = np.where(mask[..., None], 0.0, s.velocity)

    # ------------------------------------------------------------------ outcome
    def agent_metrics(self) -> dict[str, np.ndarray]:
        """Per-agent outcome, each [B, N]: success, collision, timeout (bool), time_to_goal (s, nan
        if not arrived), path_length (m), min_separation (m, surface distance; negative = overlap),
        steps (int, the steps the agent was active: its decisions)."""
        st = self.state.status
        return {
            "steps": np.where(self.end_step >= 0, self.end_step, self.state.step),
            "success": st == ARRIVED,
            "collision": st == COLLIDED,
            "timeout": st == TIMED_OUT,
            "time_to_goal": self.time_to_goal.copy(),
            "path_length": self.path_length.copy(),
            "min_separation": self.min_separation.copy(),
        }

    def subset(self, index: np.ndarray) -> "Simulator":
        """A simulator of the episodes ``index`` [B'] only, continuing from their present state
        (the same rules, clock and metrics so far): the batched evaluator drops finished
        episodes with it, so they cost nothing while the last ones run on."""
        index = np.asarray(index, dtype=np.int64)
        sub = Simulator.__new__(Simulator)
        sub.config, sub.cases = self.config, self.cases.select(index)
        sub.state = dataclasses.replace(
            self.state, **{f.name: getattr(self.state, f.name)[index] for f in dataclasses.fields(self.state)
                           if isinstance(getattr(self.state, f.name), np.ndarray)}
        )
        for name in ("time_limit", "time_to_goal", "path_length", "min_separation", "end_step"):
            setattr(sub, name, getattr(self, name)[index].copy())
        return sub

    def max_steps(self) -> int:
        """Steps after which every agent must have timed out."""
        return horizon_steps(self.time_limit, self.config.dt)
