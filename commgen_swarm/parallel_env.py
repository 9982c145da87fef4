"""A PettingZoo ``ParallelEnv`` over the simulator, for people who train their own policies.

    env = SwarmParallelEnv(generator="random", num_agents=4)
    obs, infos = env.reset(seed=0)              # {"agent_0": o [8], ...}
    while env.agents:
        actions = {a: my_policy(o) for a, o in obs.items()}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Observations are the paper's 8-number local observations; actions are ``[speed, heading
change]`` (clipped by the agent model). Rewards follow the reference environment: +1 on arrival,
-0.25 on collision, 0 otherwise. ``infos[agent]["global_reference"]`` carries the privileged g_i,
``infos[agent]["pose"]`` the agent's own shared-frame pose (what ``checkpoints/commgen-default``'s
messages carry: ``SwarmPolicy.act(obs, mask, pose=...)``).
Spaces are Gymnasium ``Box`` es: observations unbounded float32 [8]; actions
``[0, max_speed] x [-max_heading_change, max_heading_change]`` (a command above an agent's own
v_pref is clipped by the simulator). Needs the ``env`` extra (pettingzoo, gymnasium); passes
``pettingzoo.test.parallel_api_test``.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from commgen_swarm.generators import generate
from commgen_swarm.observation import shared_pose
from commgen_swarm.simulator import ACTIVE, ARRIVED, COLLIDED, TIMED_OUT, SimConfig, Simulator

REWARD_AT_GOAL = 1.0
REWARD_COLLISION = -0.25


class SwarmParallelEnv(ParallelEnv):
    metadata = {"name": "commgen_swarm_v0", "render_modes": []}

    def __init__(self, generator: str = "random", num_agents: int = 4, config: SimConfig | None = None,
                 max_speed: float = 2.0, **generator_params) -> None:
        self.generator, self.n, self.config = generator, int(num_agents), config or SimConfig()
        self.generator_params = generator_params
        self.max_speed = float(max_speed)
        self.possible_agents = [f"agent_{i}" for i in range(self.n)]
        self.agents: list[str] = []
        self.sim: Simulator | None = None
        self.render_mode = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape=(8,), dtype=np.float32)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        turn = float(self.config.limits.max_heading_change)
        return spaces.Box(np.array([0.0, -turn], np.float32), np.array([self.max_speed, turn], np.float32),
                          dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = 0 if seed is None else int(seed)
        self.sim = Simulator(generate(self.generator, self.n, 1, seed, **self.generator_params), self.config)
        self.agents = [a for i, a in enumerate(self.possible_agents) if self.sim.state.status[0, i] == ACTIVE]
        return self._obs(self.agents), self._infos(self.agents)

    def step(self, actions: dict):
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise KeyError(f"unknown agents {sorted(unknown)}")
        before = self.sim.state.status[0].copy()
        cmd = np.zeros((1, self.n, 2))
        for i, name in enumerate(self.possible_agents):
            if name in actions:
                cmd[0, i] = np.asarray(actions[name], dtype=np.float64).reshape(2)
        self.sim.step(cmd)
        after = self.sim.state.status[0]
        acted = list(self.agents)
        obs = self._obs(acted)
        rewards, terms, truncs = {}, {}, {}
        for i, name in enumerate(self.possible_agents):
            if name not in self.agents:
                continue
            changed = before[i] == ACTIVE and after[i] != ACTIVE
            rewards[name] = (REWARD_AT_GOAL if after[i] == ARRIVED else REWARD_COLLISION if after[i] == COLLIDED
                             else 0.0) if changed else 0.0
            terms[name] = bool(changed and after[i] in (ARRIVED, COLLIDED))
            truncs[name] = bool(changed and after[i] == TIMED_OUT)
        infos = self._infos(acted)
        self.agents = [a for a in acted if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def _obs(self, agents: list[str]) -> dict:
        """Observations of ``agents`` (those that act this step, or acted in it)."""
        o = self.sim.observations()[0].astype(np.float32)
        return {a: o[i] for i, a in enumerate(self.possible_agents) if a in agents}

    def _infos(self, agents: list[str]) -> dict:
        g = self.sim.global_reference()[0]
        st = self.sim.state
        pose = shared_pose(st.position[0], st.heading[0], st.velocity[0])
        return {a: {"global_reference": g[i], "pose": pose[i]}
                for i, a in enumerate(self.possible_agents) if a in agents}
