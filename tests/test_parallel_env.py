"""The PettingZoo-style adapter follows the Parallel API and the simulator's rules."""

import numpy as np

from commgen_swarm.parallel_env import SwarmParallelEnv


def go_to_goal(obs):
    return np.array([obs[2], -obs[1]])  # v_pref, turn to the goal


def test_api_and_rewards():
    env = SwarmParallelEnv("pair_swap", 2, distance=6.0)
    obs, infos = env.reset(seed=0)
    assert set(obs) == {"agent_0", "agent_1"} and obs["agent_0"].shape == (8,)
    assert infos["agent_0"]["global_reference"].shape == (4,)
    total = {a: 0.0 for a in env.possible_agents}
    steps = 0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: go_to_goal(obs[a]) for a in env.agents})
        for a, r in rewards.items():
            total[a] += r
        steps += 1
        assert steps < 500
    # two agents driving head-on into each other both collide
    assert total == {"agent_0": -0.25, "agent_1": -0.25}


def test_seeded_reset():
    env = SwarmParallelEnv("random", 4)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_pettingzoo_parallel_api():
    from pettingzoo.test import parallel_api_test

    parallel_api_test(SwarmParallelEnv("random", 4), num_cycles=200)
    env = SwarmParallelEnv("random", 3)
    env.reset(seed=1)
    assert env.observation_space("agent_0").shape == (8,)
    assert env.action_space("agent_2").contains(np.array([1.0, 0.1], np.float32))


def test_the_shipped_policy_drives_the_env_with_the_pose_from_infos():
    """``infos[agent]["pose"]`` is what the shipped network's messages carry: with it, the
    shipped policy solves the head-on swap that go-to-goal crashes in."""
    from commgen_swarm.model.policy import SwarmPolicy

    env = SwarmParallelEnv("pair_swap", 2, distance=6.0)
    obs, infos = env.reset(seed=0)
    policy = SwarmPolicy.from_pretrained("checkpoints/commgen-default")
    policy.reset(2, seed=0)
    total = {a: 0.0 for a in env.possible_agents}
    for _ in range(300):
        if not env.agents:
            break
        names = env.possible_agents
        o = np.stack([obs.get(a, np.zeros(8, np.float32)) for a in names])
        pose = np.stack([infos[a]["pose"] if a in infos else np.zeros(5) for a in names])
        actions = policy.act(o, pose=pose, active=np.array([a in env.agents for a in names]))
        obs, rewards, _, _, infos = env.step({a: actions[i] for i, a in enumerate(names) if a in env.agents})
        for a, r in rewards.items():
            total[a] += r
    assert total == {"agent_0": 1.0, "agent_1": 1.0}
