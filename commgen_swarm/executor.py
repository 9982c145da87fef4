"""Real-robot-style execution of a plan-producing policy (paper Section IV-D).

On the robots the paper does not apply the raw predicted controls. It treats the predicted
chunk ``A = [a_1 .. a_K]`` as a local plan: the commands are forward-propagated through the
unicycle dynamics (Eq. 1) from the robot's estimated pose to a look-ahead waypoint, and a
proportional controller tracks that waypoint. :class:`ExecutedPolicy` does this in the batched
harness around any policy that exposes its current plans, and adds the two disturbances a real
robot has:

* sensing noise -- the wrapped policy (and the waypoint controller) see a noisy copy of the
  world state: Gaussian noise on every agent's position, heading and velocity (so the neighbour
  block of the local observation is noisy too);
* actuation noise -- the command actually applied differs from the one sent: speed scaled by
  ``1 + N(0, speed_noise)``, heading change offset by ``N(0, turn_noise)``; the simulator then
  clips to the agent model as for any command.

Modes: ``"raw"`` executes the policy's first action (the harness default, plus the noise);
``"waypoint"`` tracks the look-ahead waypoint::

    (p_w, theta_w) = propagate(p_hat, theta_hat, a_1 .. a_L)        L = lookahead steps <= K
    e      = wrap(atan2(p_w - p_hat) - theta_hat)                    bearing error
    dtheta = clip(k_heading * e, +-max_heading_change)
    v      = clip(k_speed * |p_w - p_hat| / (L dt) * max(cos e, 0), 0, v_pref)

so with ``k_speed = 1`` a straight plan at speed v is tracked at speed v. A waypoint closer than
``min_waypoint_distance`` (the plan says stop) gives ``v = 0`` and keeps the heading.

Plans come from ``policy.current_plans(pref_speed)`` or, for the harness's commgen policy,
``policy.swarm.current_plans(pref_speed)``: [B, N, K, 2] in physical units, the chunk whose first
action is the one decided at this step.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from commgen_swarm.agent_model import unicycle_step, wrap_angle
from commgen_swarm.simulator import SimConfig, WorldState


class NoiseConfig(BaseModel):
    """Sensing and actuation noise (standard deviations; 0 = none)."""

    model_config = ConfigDict(extra="forbid")

    position: float = Field(0.0, ge=0.0, description="m, on every agent's sensed position")
    heading: float = Field(0.0, ge=0.0, description="rad, on every agent's sensed heading")
    velocity: float = Field(0.0, ge=0.0, description="m/s, on every agent's sensed velocity")
    speed_noise: float = Field(0.0, ge=0.0, description="relative: applied speed = v (1 + N(0, s))")
    turn_noise: float = Field(0.0, ge=0.0, description="rad, added to the applied heading change")

    @property
    def any(self) -> bool:
        return any(v > 0 for v in self.model_dump().values())


class ExecutorConfig(BaseModel):
    """How commands reach the robot."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["raw", "waypoint"] = "waypoint"
    lookahead: int = Field(4, ge=1, description="L: plan steps propagated to the waypoint (capped at K)")
    k_heading: float = Field(1.0, gt=0.0, le=1.0, description="heading gain: fraction of the bearing error corrected per step")
    k_speed: float = Field(1.0, gt=0.0, description="speed gain; 1 reproduces the plan's speed on a straight plan")
    min_waypoint_distance: float = Field(0.01, ge=0.0, description="m; closer waypoints mean stop")
    noise: NoiseConfig = Field(default_factory=NoiseConfig)
    seed: int = 0


def propagate_plan(position: np.ndarray, heading: np.ndarray, plan: np.ndarray, dt: float,
                   steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Roll commands through Eq. (1) (turn, then move at the new heading).

    position [..., 2], heading [...], plan [..., K, 2] (speed, heading change; already clipped to
    the agent model) -> (waypoint [..., 2], heading there [...]) after ``steps`` commands."""
    p, th = np.array(position, dtype=np.float64), np.array(heading, dtype=np.float64)
    for k in range(steps):
        p, th, _ = unicycle_step(p, th, plan[..., k, 0], plan[..., k, 1], dt)
    return p, th


def track_waypoint(position: np.ndarray, heading: np.ndarray, waypoint: np.ndarray, pref_speed: np.ndarray,
                   horizon_s: float, config: ExecutorConfig, max_heading_change: float) -> np.ndarray:
    """The proportional controller (module doc). Arrays [...]; returns commands [..., 2]."""
    delta = waypoint - position
    dist = np.linalg.norm(delta, axis=-1)
    bearing = wrap_angle(np.arctan2(delta[..., 1], delta[..., 0]) - heading)
    turn = np.clip(config.k_heading * bearing, -max_heading_change, max_heading_change)
    speed = config.k_speed * dist / horizon_s * np.maximum(np.cos(bearing), 0.0)
    speed = np.clip(speed, 0.0, pref_speed)
    stop = dist < config.min_waypoint_distance
    return np.stack([np.where(stop, 0.0, speed), np.where(stop, 0.0, turn)], axis=-1)


def plans_of(policy, pref_speed: np.ndarray) -> np.ndarray:
    """A plan-producing policy's current plans [B, N, K, 2] (physical units)."""
    if hasattr(policy, "current_plans"):
        return policy.current_plans(pref_speed)
    swarm = getattr(policy, "swarm", None)
    if swarm is not None and hasattr(swarm, "current_plans"):
        return swarm.current_plans(pref_speed)
    raise TypeError(f"{type(policy).__name__} exposes no current_plans(pref_speed); waypoint execution "
                    "needs a plan-producing policy (commgen, BC)")


def noisy_state(state: WorldState, noise: NoiseConfig, rng: np.random.Generator) -> WorldState:
    """A copy of the state as the robots sense it (sensing noise only)."""
    s = state.copy()
    if noise.position > 0:
        s.position = s.position + rng.normal(0.0, noise.position, s.position.shape)
    if noise.heading > 0:
        s.heading = wrap_angle(s.heading + rng.normal(0.0, noise.heading, s.heading.shape))
    if noise.velocity > 0:
        moving = np.linalg.norm(s.velocity, axis=-1, keepdims=True) > 0  # a stopped robot reads zero
        s.velocity = s.velocity + moving * rng.normal(0.0, noise.velocity, s.velocity.shape)
    return s


class ExecutedPolicy:
    """Wrap a harness policy: sense with noise, decide, execute raw or by waypoint tracking,
    actuate with noise. Itself a :class:`commgen_swarm.policies.base.Policy`."""

    def __init__(self, policy, config: ExecutorConfig | None = None, name: str | None = None) -> None:
        self.policy = policy
        self.config = config or ExecutorConfig()
        swarm = getattr(policy, "swarm", None)
        if self.config.mode == "waypoint" and getattr(getattr(swarm, "inference", None), "shield", None):
            raise ValueError("waypoint execution tracks the policy's plan, which the safety filter does not "
                             "change: turn the filter off (shield=False) to evaluate it, or use mode 'raw'")
        self.name = name or f"{policy.name}+{self.config.mode}"
        self.privileged = getattr(policy, "privileged", False)
        self._batch = 0
        self._rng = np.random.default_rng(self.config.seed)
        self._sim_config = SimConfig()

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        self._sim_config = config
        self._rng = np.random.default_rng([self.config.seed, self._batch])  # fresh stream per batch
        self._batch += 1
        self.policy.reset(state, controlled, config)

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        cfg, noise = self.config, self.config.noise
        sensed = noisy_state(state, noise, self._rng) if noise.any else state
        raw = self.policy.act(sensed, controlled)
        if cfg.mode == "raw":
            command = raw
        else:
            limits = self._sim_config.limits
            plans = limits.clip(plans_of(self.policy, state.pref_speed), state.pref_speed[..., None])
            steps = min(cfg.lookahead, plans.shape[-2])
            waypoint, _ = propagate_plan(sensed.position, sensed.heading, plans, self._sim_config.dt, steps)
            command = track_waypoint(sensed.position, sensed.heading, waypoint, state.pref_speed,
                                     steps * self._sim_config.dt, cfg, limits.max_heading_change)
        return self.actuate(command)

    def actuate(self, command: np.ndarray) -> np.ndarray:
        """Actuation noise on commands [B, N, 2] (the simulator clips afterwards)."""
        noise = self.config.noise
        out = np.array(command, dtype=np.float64)
        if noise.speed_noise > 0:
            out[..., 0] *= 1.0 + self._rng.normal(0.0, noise.speed_noise, out.shape[:-1])
        if noise.turn_noise > 0:
            out[..., 1] += self._rng.normal(0.0, noise.turn_noise, out.shape[:-1])
        return out
