"""The SA-CADRL adapter: same decisions as the package's own policy, and it solves a swap."""

import numpy as np
import pytest

pytest.importorskip("gym_collision_avoidance", reason="the SA-CADRL expert is not installed")

from commgen_swarm.evaluation import run_episodes, summarize  # noqa: E402
from commgen_swarm.generators import generate, pair_swap  # noqa: E402
from commgen_swarm.policies.cadrl import CADRLPolicy, legacy_states, update_turning_dir  # noqa: E402
from commgen_swarm.policies.noncooperative import NonCooperativePolicy  # noqa: E402
from commgen_swarm.simulator import Simulator  # noqa: E402


@pytest.fixture(scope="module")
def expert():
    return CADRLPolicy()


def test_two_agent_swap_reaches_goals_without_collision(expert):
    result = run_episodes(pair_swap(6.0, radius=0.5, pref_speed=1.0), {"cadrl": expert}, "cadrl")
    stats = summarize(result)
    assert stats["success"] == 1.0 and stats["collision"] == 0.0
    assert result.metrics["min_separation"].min() > 0.0


def _package_agents(state, b=0):
    from gym_collision_avoidance.envs.agent import Agent
    from gym_collision_avoidance.envs.dynamics.UnicycleDynamics import UnicycleDynamics
    from gym_collision_avoidance.envs.policies.CADRLPolicy import CADRLPolicy as PackagePolicy

    agents = []
    for i in range(state.num_agents):
        a = Agent(*state.position[b, i], *state.goal[b, i], state.radius[b, i], state.pref_speed[b, i],
                  state.heading[b, i], PackagePolicy, UnicycleDynamics, [], i)
        a.vel_global_frame = state.velocity[b, i].copy()
        a.past_global_velocities = np.stack([state.velocity[b, i], state.prev_velocity[b, i]])
        agents.append(a)
    return agents


@pytest.mark.parametrize("num_agents, seed", [(3, 0), (5, 3)])
def test_adapter_matches_the_package_policy(expert, num_agents, seed):
    """Our world state -> legacy state conversion gives the package's own decisions."""
    sim = Simulator(generate("random", num_agents, 1, seed=seed))
    mover = NonCooperativePolicy()
    controlled = np.ones((1, num_agents), dtype=bool)
    for _ in range(6):  # move somewhere with non-zero, changing velocities
        sim.step(mover.act(sim.state, controlled) * np.array([0.6, 0.4]))
    expert.reset(sim.state, controlled, sim.config)
    legacy = legacy_states(sim.state, expert.turning_dir)
    agents = _package_agents(sim.state)
    for i in range(num_agents):
        theirs = agents[i].policy.find_next_action({}, agents, i)
        ours = expert.decide(sim.state, legacy, 0, i)
        np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_turning_dir_hysteresis():
    td = update_turning_dir(np.array([0.0, 0.5, 0.5]), np.array([1.0, -0.2, 0.3]))
    np.testing.assert_allclose(td, [0.11, -0.7, 0.4])


def test_a_cut_view_sees_the_nearest_agent_only():
    """max_observed=1: the decision is the one made with every agent but the nearest sent far away;
    the expert's own view (3) keeps the three nearest."""
    from commgen_swarm.policies.cadrl import observed_neighbours

    sim = Simulator(generate("random", 6, 1, 3))
    state = sim.state
    assert len(observed_neighbours(state, 0, 0)) == 3
    (nearest,) = observed_neighbours(state, 0, 0, max_observed=1)
    assert nearest == observed_neighbours(state, 0, 0)[-1]
    alone = type(state)(**{**vars(state), "position": state.position.copy()})
    for j in range(1, 6):
        if j != nearest:
            alone.position[0, j] += [50.0 + 5 * j, 50.0]
    controlled = np.zeros((1, 6), dtype=bool)
    controlled[0, 0] = True
    cut, full_alone = CADRLPolicy(max_observed=1), CADRLPolicy()
    cut.reset(state, controlled, sim.config)
    full_alone.reset(alone, controlled, sim.config)
    np.testing.assert_allclose(cut.act(state, controlled)[0, 0], full_alone.act(alone, controlled)[0, 0])
    with pytest.raises(ValueError, match="max_observed"):
        CADRLPolicy(max_observed=0)


def test_others_margin_grows_only_the_agents_it_does_not_control():
    """others_margin: the expert decides as the plain expert does when the agents it does not drive
    are that much larger in fact, and its own radius stays as it is."""
    sim = Simulator(generate("random", 4, 8, 5))
    mover = NonCooperativePolicy()
    for _ in range(15):  # on their way, some of them close to each other
        sim.step(mover.act(sim.state, np.ones((8, 4), dtype=bool)))
    state = sim.state
    controlled = np.broadcast_to([True, True, False, False], (8, 4))
    wary, plain = CADRLPolicy(others_margin=0.3), CADRLPolicy()
    wary.reset(state, controlled, sim.config)
    plain.reset(state, controlled, sim.config)
    bigger = type(state)(**{**vars(state), "radius": state.radius + np.where(controlled, 0.0, 0.3)})
    ours = wary.act(state, controlled)
    np.testing.assert_allclose(ours, plain.act(bigger, controlled))
    assert not np.allclose(ours, CADRLPolicy().act(state, controlled))  # the margin changes something here
    with pytest.raises(ValueError, match="others_margin"):
        CADRLPolicy(others_margin=-0.1)


def test_others_radius_plans_every_uncontrolled_agent_at_that_size():
    """others_radius: the expert decides as the plain expert does when every agent it does not
    drive is in fact that large (plus the radius margin), whatever its own size."""
    sim = Simulator(generate("random", 4, 8, 5))
    mover = NonCooperativePolicy()
    for _ in range(15):
        sim.step(mover.act(sim.state, np.ones((8, 4), dtype=bool)))
    state = sim.state
    controlled = np.broadcast_to([True, True, False, False], (8, 4))
    wary, plain = CADRLPolicy(0.1, others_radius=0.8), CADRLPolicy(0.1)
    wary.reset(state, controlled, sim.config)
    plain.reset(state, controlled, sim.config)
    worst = type(state)(**{**vars(state), "radius": np.where(controlled, state.radius, 0.8)})
    ours = wary.act(state, controlled)
    np.testing.assert_allclose(ours, plain.act(worst, controlled))
    assert not np.allclose(ours, CADRLPolicy(0.1).act(state, controlled))
    with pytest.raises(ValueError, match="others_radius"):
        CADRLPolicy(others_radius=0.0)


def test_learner_view_sees_the_talkers_and_the_nearest_only():
    """learner_view: an agent the expert does not control counts only while it is the nearest
    neighbour, so moving one that is not far away changes nothing; the controlled agents count
    wherever they are."""
    sim = Simulator(generate("random", 4, 8, 5))
    mover = NonCooperativePolicy()
    for _ in range(15):
        sim.step(mover.act(sim.state, np.ones((8, 4), dtype=bool)))
    state = sim.state
    controlled = np.broadcast_to([True, True, False, False], (8, 4))
    view = CADRLPolicy(learner_view=True)
    visible = view.visible_agents(state, controlled)
    assert visible[:, :, :2].all()  # the talkers, everyone sees (itself too: observed_neighbours skips i)
    from commgen_swarm.observation import nearest_neighbours
    nearest = nearest_neighbours(state.position, state.radius, None)[0]
    for b in range(8):
        for i in range(4):
            for j in (2, 3):
                assert visible[b, i, j] == (nearest[b, i] == j)
    assert CADRLPolicy().visible_agents(state, controlled) is None
    # episodes where neither silent agent is agent 0's nearest: moving them far away changes nothing for agent 0
    quiet = [b for b in range(8) if nearest[b, 0] in (1,) and nearest[b, 1] == 0]
    assert quiet, "the scene should have an episode whose agents 0 and 1 see each other"
    far = state.position.copy()
    far[:, 2:] += 100.0
    moved = type(state)(**{**vars(state), "position": far})
    a, b = CADRLPolicy(learner_view=True), CADRLPolicy(learner_view=True)
    a.reset(state, controlled, sim.config)
    b.reset(moved, controlled, sim.config)
    np.testing.assert_allclose(a.act(state, controlled)[quiet, :2], b.act(moved, controlled)[quiet, :2])
