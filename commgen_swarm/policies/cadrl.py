"""SA-CADRL, the privileged expert, from the pretrained weights in ``gym-collision-avoidance``.

The package ships the 4-agent SA-CADRL value network of Chen et al. (2017) ("no_constr / none",
RL self-play iteration 1000) together with its legacy query code. We load that network through
the package and feed it from our own world state:

* every agent is described by the legacy 10-vector
  ``[x, y, vx, vy, heading, v_pref, goal_x, goal_y, radius, turning_dir]`` in the world frame;
* the expert sees the 3 nearest other agents (surface distance; done agents included: they are
  obstacles), ordered farthest first as the network was trained, with their velocities averaged over
  the last two steps (the velocity filter that was needed to reproduce SA-CADRL's results);
* ``turning_dir`` is the hysteresis state the reference dynamics keep for CADRL; this adapter keeps
  it per agent from the headings it observes;
* the network returns ``[speed, absolute heading]``; we turn it into ``[speed, heading change]``.

:meth:`CADRLPolicy.decide` asks the package's legacy query one agent at a time (~1.4 ms, nearly
all of it Python on tiny arrays); :meth:`CADRLPolicy.act` asks the same question of every agent
of a step at once (:mod:`commgen_swarm.policies.cadrl_batched`, our vectorised reading of that
query, equal to it decision for decision).

The package is an optional dependency of the library (``pip install --no-deps
gym-collision-avoidance==0.0.3 gym==0.26.2``; the project's install script does it); importing
this module without it raises an ImportError that says how to install it.
"""

from __future__ import annotations

import contextlib
import io
import os
import threading

import numpy as np

from commgen_swarm.agent_model import wrap_angle
from commgen_swarm.simulator import SimConfig, WorldState

MAX_OBSERVED = 3
_NET_LOCK = threading.Lock()
_NET_CACHE: dict[str, object] = {}

INSTALL_HINT = (
    "SA-CADRL needs the package gym-collision-avoidance: "
    "pip install --no-deps gym-collision-avoidance==0.0.3 gym==0.26.2 "
    "(or run scripts/install.sh)"
)


def load_value_network(mode: str = "no_constr", passing_side: str = "none", iteration: int = 1000):
    """The package's pretrained SA-CADRL value network (loaded once per process)."""
    key = f"{mode}_{passing_side}_{iteration}"
    with _NET_LOCK:
        if key not in _NET_CACHE:
            try:
                # gym prints an "unmaintained" notice on import; we never use gym's envs
                with contextlib.redirect_stderr(io.StringIO()):
                    import gym_collision_avoidance.envs.policies.CADRL.scripts.multi.nn_navigation_value_multi as nn_nav
            except ImportError as exc:  # pragma: no cover - exercised on machines without the expert
                raise ImportError(INSTALL_HINT) from exc
            folder = os.path.dirname(nn_nav.__file__)
            filename = f"4_agents_policy_iter_{iteration}.p"
            _NET_CACHE[key] = nn_nav.load_NN_navigation_value(
                folder, 4, mode, passing_side, filename=filename, ifPrint=False
            )
        return _NET_CACHE[key]


def update_turning_dir(turning_dir: np.ndarray, new_heading: np.ndarray) -> np.ndarray:
    """The reference dynamics' CADRL hysteresis term, vectorised (it is driven by the *absolute*
    new heading, exactly as the pretrained network saw it in training)."""
    small = np.abs(turning_dir) < 1e-5
    flips = turning_dir * new_heading < 0
    out = np.where(
        small,
        0.11 * np.sign(new_heading),
        np.where(
            flips,
            np.clip(-turning_dir + new_heading, -np.pi, np.pi),
            np.sign(turning_dir) * np.maximum(0.0, np.abs(turning_dir) - 0.1),
        ),
    )
    return out


def legacy_states(state: WorldState, turning_dir: np.ndarray, radius_margin: float = 0.0) -> np.ndarray:
    """[B, N, 10] legacy CADRL state vectors of every agent (radii grown by radius_margin)."""
    s = state
    return np.concatenate(
        [
            s.position,
            s.velocity,
            s.heading[..., None],
            s.pref_speed[..., None],
            s.goal,
            s.radius[..., None] + radius_margin,
            turning_dir[..., None],
        ],
        axis=-1,
    )


def observed_neighbours(state: WorldState, b: int, i: int, max_observed: int = MAX_OBSERVED,
                        visible: np.ndarray | None = None) -> list[int]:
    """Indices of the (up to ``max_observed``, the expert's 3) agents SA-CADRL considers for agent i
    of episode b, ordered as the network expects: farthest first, nearest last (ties by lateral
    offset in i's goal frame); only those ``visible`` [N] bool marks, if given."""
    s = state
    n = s.num_agents
    pos_i, r_i = s.position[b, i], s.radius[b, i]
    to_goal = s.goal[b, i] - pos_i
    dist_goal = np.linalg.norm(to_goal)
    e_par = to_goal / dist_goal if dist_goal > 1e-8 else to_goal
    e_perp = np.array([-e_par[1], e_par[0]])
    keyed = []
    for j in range(n):
        if j == i or (visible is not None and not visible[j]):
            continue
        rel = s.position[b, j] - pos_i
        surface = round(float(np.linalg.norm(rel) - r_i - s.radius[b, j]), 2)
        keyed.append((-surface, float(rel @ e_perp), j))
    keyed.sort()
    return [j for _, _, j in keyed[-max_observed:]]


def filtered_velocity(velocity: np.ndarray, prev_velocity: np.ndarray) -> np.ndarray:
    """[speed, angle] of the mean of the last two velocities (the expert's velocity filter)."""
    mean = 0.5 * (velocity + prev_velocity)
    return np.array([np.linalg.norm(mean), np.arctan2(mean[1], mean[0])])


class CADRLPolicy:
    """Privileged SA-CADRL expert over the batched world state."""

    name = "cadrl"
    privileged = True

    def __init__(self, radius_margin: float = 0.0, max_observed: int = MAX_OBSERVED,
                 others_margin: float = 0.0, others_radius: float | None = None, learner_view: bool = False) -> None:
        """radius_margin (m): the expert plans as if every agent were this much larger, so it keeps
        2 x margin more clearance than it was trained to (0 = the pretrained expert as is).
        others_margin (m): besides, the agents it does not control (in a DAgger round: the
        non-cooperative ones) look this much larger still, so it keeps more room from agents that
        will not yield (beyond the paper: a warier relabelling expert, ``dagger --expert-others-margin``).
        others_radius (m): instead, every agent it does not control is planned as this large (before
        the margins), whatever its size: the learner's 8 numbers do not carry a neighbour's radius,
        and a silent agent's message cannot, so labels that assume the worst case are ones the
        learner can follow (beyond the paper, ``dagger --expert-others-radius``).
        max_observed: how many nearest agents it considers (3, the expert's own; 1 is the learner's
        local view, a diagnostic: benchmarks/expert_local_view.py).
        learner_view: it considers only what the learner can know, its nearest neighbour (its
        8-number observation) and the agents it controls (they talk: the learner hears them), so
        an agent it does not control counts only while it is the nearest (a diagnostic of the
        learner's information, with ``others_radius`` for the radius the learner cannot see:
        benchmarks/expert_local_view.py)."""
        if radius_margin < 0:
            raise ValueError(f"radius_margin must be >= 0, got {radius_margin}")
        if not 1 <= max_observed <= MAX_OBSERVED:
            raise ValueError(f"max_observed must be in 1..{MAX_OBSERVED}, got {max_observed}")
        if others_margin < 0:
            raise ValueError(f"others_margin must be >= 0, got {others_margin}")
        if others_radius is not None and others_radius <= 0:
            raise ValueError(f"others_radius must be > 0, got {others_radius}")
        self.radius_margin = float(radius_margin)
        self.others_margin = float(others_margin)
        self.others_radius = None if others_radius is None else float(others_radius)
        self.max_observed = int(max_observed)
        self.learner_view = bool(learner_view)
        self.net = load_value_network()
        self.turning_dir: np.ndarray | None = None
        self._last_step = 0
        self._was_active: np.ndarray | None = None

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        self.turning_dir = np.zeros(state.heading.shape)
        self._last_step = state.step
        self._was_active = state.active.copy()

    def _track_turning(self, state: WorldState) -> None:
        """Advance turning_dir for the agents that moved since the last call, as the reference
        dynamics do after every step."""
        fresh = self.turning_dir is None or self.turning_dir.shape != state.heading.shape
        if fresh or state.step < self._last_step:
            self.turning_dir = np.zeros(state.heading.shape)
        elif state.step > self._last_step:
            updated = update_turning_dir(self.turning_dir, state.heading)
            self.turning_dir = np.where(self._was_active, updated, self.turning_dir)
        self._last_step = state.step
        self._was_active = state.active.copy()

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """Commands [B, N, 2] of every controlled active agent, in one batched query of the value
        network (:func:`commgen_swarm.policies.cadrl_batched.act_batched`): the numbers of
        :meth:`act_row_by_row` bit for bit, 4-6x faster end to end (tests/test_cadrl_batched.py)."""
        from commgen_swarm.policies.cadrl_batched import act_batched

        return act_batched(self, state, controlled)

    def planning_states(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """[B, N, 10] legacy state vectors as this expert plans with them: the radii grown by
        ``radius_margin``, the uncontrolled agents' taken as ``others_radius`` (if set) and grown
        by ``others_margin`` too (call after :meth:`_track_turning`)."""
        legacy = legacy_states(state, self.turning_dir, self.radius_margin)
        if self.others_radius is not None:
            legacy[..., 8] = np.where(controlled, legacy[..., 8], self.others_radius + self.radius_margin)
        if self.others_margin:
            legacy[..., 8] += np.where(controlled, 0.0, self.others_margin)
        return legacy

    def visible_agents(self, state: WorldState, controlled: np.ndarray) -> np.ndarray | None:
        """``learner_view``: [B, N, N] bool, whom agent i may consider (the controlled agents, and
        its nearest neighbour by surface distance as the observation defines it); None: everyone."""
        if not self.learner_view:
            return None
        from commgen_swarm.observation import nearest_neighbours

        nearest, has, _ = nearest_neighbours(state.position, state.radius, None)
        b, n = controlled.shape
        visible = np.broadcast_to(controlled[:, None, :], (b, n, n)).copy()
        eb, ei = np.nonzero(has)
        visible[eb, ei, nearest[eb, ei]] = True
        return visible

    def act_row_by_row(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        """:meth:`act` through the package's own per-agent query (:meth:`decide`): the reference."""
        self._track_turning(state)
        legacy = self.planning_states(state, controlled)
        visible = self.visible_agents(state, controlled)
        out = np.zeros(state.position.shape)
        todo = np.argwhere(controlled & state.active)
        for b, i in todo:
            out[b, i] = self.decide(state, legacy, int(b), int(i), None if visible is None else visible[b, i])
        return out

    def decide(self, state: WorldState, legacy: np.ndarray, b: int, i: int,
               visible: np.ndarray | None = None) -> np.ndarray:
        """One decision for agent i of episode b: [speed, heading change] (considering only the
        agents ``visible`` [N] marks, if given)."""
        others = observed_neighbours(state, b, i, self.max_observed, visible)
        if not others:
            to_goal = state.goal[b, i] - state.position[b, i]
            return np.array([
                state.pref_speed[b, i],
                float(wrap_angle(np.arctan2(to_goal[1], to_goal[0]) - state.heading[b, i])),
            ])
        other_states = [legacy[b, j] for j in others]
        other_actions = [
            filtered_velocity(state.velocity[b, j], state.prev_velocity[b, j]) for j in others
        ]
        speed, heading = self.net.find_next_action(legacy[b, i], other_states, other_actions)
        return np.array([float(speed), float(wrap_angle(heading - state.heading[b, i]))])
