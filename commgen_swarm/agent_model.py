"""The agent model: what a robot is and which commands it accepts.

Every agent is a disc with a radius ``r``, a preferred (and maximum) speed ``v_pref`` and a goal.
It is driven by the unicycle command of the paper's Eq. (3): ``a = [v, dtheta]``,

* ``v``      -- commanded speed in m/s, limited to ``[0, v_pref]`` (no reversing);
* ``dtheta`` -- heading change applied at the start of the step, in rad, limited to
  ``[-max_heading_change, +max_heading_change]``.

The limits belong to the agent, not to a policy, so the simulator enforces them on every
command it receives (expert, learned or from the network).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

ACTION_DIM = 2
"""``[speed, heading change]``."""


class AgentLimits(BaseModel):
    """Command limits of the agent model.

    ``max_heading_change`` defaults to pi (any new heading in one step). That is the reference
    environment's behaviour (gym-collision-avoidance enforces no turn limit, and SA-CADRL picks
    headings from a full circle). Lower it (e.g. ``pi/6``) for robots with a real turn-rate limit;
    ``benchmarks/expert_fidelity.py --max-heading-change`` measures what that costs the expert.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_heading_change: float = Field(math.pi, gt=0.0, le=math.pi, description="rad per step")
    min_speed: float = Field(0.0, ge=0.0, description="m/s; speeds below are clipped up")

    def clip(self, actions: np.ndarray, pref_speed: np.ndarray) -> np.ndarray:
        """Clip commands to the agent model.

        actions: [..., 2] (speed, heading change); pref_speed: [...] -> [..., 2] (new array).
        Non-finite commands become "stop, keep heading".
        """
        actions = np.asarray(actions, dtype=np.float64)
        out = np.where(np.isfinite(actions), actions, 0.0)
        speed = np.clip(out[..., 0], self.min_speed, np.maximum(pref_speed, self.min_speed))
        turn = np.clip(out[..., 1], -self.max_heading_change, self.max_heading_change)
        return np.stack([speed, turn], axis=-1)

    def clip_one(self, speed: float, turn: float, pref_speed: float) -> np.ndarray:
        """:meth:`clip` for one command in plain floats (the per-agent hot path) -> [2] float64."""
        speed, turn = float(speed), float(turn)
        speed = speed if math.isfinite(speed) else 0.0
        turn = turn if math.isfinite(turn) else 0.0
        lo, h = self.min_speed, self.max_heading_change
        return np.array([min(max(speed, lo), max(float(pref_speed), lo)), min(max(turn, -h), h)])


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_step(position: np.ndarray, heading: np.ndarray, speed: np.ndarray, turn: np.ndarray,
                  dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the unicycle dynamics (paper Eq. 1): turn first, then move at the new heading::

        theta' = wrap(theta + dtheta)
        v'     = v_cmd [cos theta', sin theta']
        p'     = p + v' dt

    position [..., 2]; heading, speed, turn [...] (commands as given: clipping is the caller's)
    -> (position' [..., 2], heading' [...], velocity' [..., 2]). The simulator, the executor's
    waypoint roll-out and the recorder's drawn plans all step through this function."""
    heading = wrap_angle(np.asarray(heading, dtype=np.float64) + turn)
    velocity = np.asarray(speed, dtype=np.float64)[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    return position + velocity * dt, heading, velocity
