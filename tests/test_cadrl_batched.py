"""The batched SA-CADRL query gives the package's per-row decisions (speed, heading) to 1e-9 on
realistic states: simulator rollouts driven by the expert (with non-cooperative agents in some
episodes), plus rows pushed into near-collision, onto the goal and cut to 1 or 2 others."""

import numpy as np
import pytest

pytest.importorskip("gym_collision_avoidance", reason="the SA-CADRL expert is not installed")

from commgen_swarm.agent_model import wrap_angle  # noqa: E402
from commgen_swarm.generators import generate  # noqa: E402
from commgen_swarm.policies.cadrl import (  # noqa: E402
    MAX_OBSERVED,
    CADRLPolicy,
    filtered_velocity,
    legacy_states,
    load_value_network,
    observed_neighbours,
)
from commgen_swarm.policies.cadrl_batched import (  # noqa: E402
    NUM_CANDIDATES,
    act_batched,
    candidate_actions,
    evaluate,
    find_next_actions,
    network_output,
)
from commgen_swarm.policies.noncooperative import NonCooperativePolicy  # noqa: E402
from commgen_swarm.simulator import Simulator  # noqa: E402

# (agents, episodes, seed, fraction of non-cooperative agents, steps)
ROLLOUTS = [(2, 4, 11, 0.0, 90), (3, 2, 12, 0.34, 80), (4, 2, 13, 0.0, 70), (5, 1, 14, 0.4, 70),
            (6, 1, 15, 0.0, 60), (7, 1, 17, 0.3, 60), (8, 1, 16, 0.25, 50)]


class Rows:
    """Query rows [M, ...] in the layout find_next_actions takes, with the package's answers."""

    def __init__(self):
        self.agent, self.others, self.actions, self.count, self.reference = [], [], [], [], []

    def add(self, net, agent, others, actions):
        k = len(others)
        o = np.zeros((MAX_OBSERVED, 10))
        a = np.zeros((MAX_OBSERVED, 2))
        o[:k], a[:k] = others, actions
        self.agent.append(np.array(agent, dtype=np.float64))
        self.others.append(o)
        self.actions.append(a)
        self.count.append(k)
        ref = np.asarray(net.find_next_action(agent, list(others), list(actions)), dtype=np.float64)
        self.reference.append(ref)
        return ref

    def arrays(self):
        return (np.array(self.agent), np.array(self.others), np.array(self.actions),
                np.array(self.count), np.array(self.reference))


def _rollout_rows(net, rows, n, episodes, seed, noncoop, steps):
    """Drive episodes with SA-CADRL (row by row through the package, as CADRLPolicy.decide does)
    and record every decision's inputs exactly as decide builds them."""
    sim = Simulator(generate("random", n, episodes, seed))
    rng = np.random.default_rng(seed)
    controlled = rng.uniform(size=(episodes, n)) >= noncoop
    controlled[:, 0] = True
    policy = CADRLPolicy()
    mover = NonCooperativePolicy()
    policy.reset(sim.state, controlled, sim.config)
    checked_act = False
    for _ in range(steps):
        if sim.done:
            break
        state = sim.state
        policy._track_turning(state)
        legacy = legacy_states(state, policy.turning_dir, policy.radius_margin)
        out = mover.act(state, ~controlled)
        for b, i in np.argwhere(controlled & state.active):
            nbrs = observed_neighbours(state, b, i, policy.max_observed)
            others = [legacy[b, j] for j in nbrs]
            acts = [filtered_velocity(state.velocity[b, j], state.prev_velocity[b, j]) for j in nbrs]
            speed, heading = rows.add(net, legacy[b, i], others, acts)
            out[b, i] = [speed, wrap_angle(heading - state.heading[b, i])]
        if not checked_act and state.step == 5:  # the recorder is the policy's own act
            np.testing.assert_array_equal(policy.act(state, controlled)[controlled], out[controlled])
            checked_act = True
        sim.step(out)


def _edge_rows(net, rows, base, rng):
    """Rows derived from recorded ones: fewer others, a neighbour pushed to touching / overlapping
    / just inside the 0.2 m range, the goal moved next to (or onto) the agent."""
    agent, others, actions, count, _ = base
    three = np.flatnonzero(count == 3)
    for m in rng.choice(three, size=min(60, len(three)), replace=False):
        for k in (1, 2):  # a shorter view keeps the nearest, as max_observed does
            rows.add(net, agent[m], others[m, 3 - k:3], actions[m, 3 - k:3])
    for m in rng.choice(len(count), size=min(150, len(count)), replace=False):
        k = count[m]
        o = others[m, :k].copy()
        gap = rng.choice([-0.3, -0.05, 0.0, 0.02, 0.1, 0.19, 0.25, 0.5])
        angle = rng.uniform(-np.pi, np.pi)
        reach = agent[m, 8] + o[-1, 8] + gap
        o[-1, 0:2] = agent[m, 0:2] + reach * np.array([np.cos(angle), np.sin(angle)])
        rows.add(net, agent[m], o, actions[m, :k])
    for m in rng.choice(len(count), size=min(60, len(count)), replace=False):
        k = count[m]
        a = agent[m].copy()
        d = rng.choice([0.0, 1e-6, 0.03, 0.1, 0.3, 0.7])
        angle = rng.uniform(-np.pi, np.pi)
        a[6:8] = a[0:2] + d * np.array([np.cos(angle), np.sin(angle)])
        rows.add(net, a, others[m, :k], actions[m, :k])


@pytest.fixture(scope="module")
def net():
    return load_value_network()


@pytest.fixture(scope="module")
def dataset(net):
    rows = Rows()
    for spec in ROLLOUTS:
        _rollout_rows(net, rows, *spec)
    rng = np.random.default_rng(7)
    _edge_rows(net, rows, rows.arrays(), rng)
    return rows.arrays()


def test_candidates_are_the_package_feasible_actions(net, dataset):
    agent = dataset[0]
    ours = candidate_actions(agent[:200])
    assert ours.shape == (200, NUM_CANDIDATES, 2)
    for m in range(200):
        np.testing.assert_array_equal(ours[m], net.find_feasible_actions(agent[m]))


def test_network_output_is_the_package_forward_bit_for_bit(net, dataset):
    agent, others, actions, count, _ = dataset
    rows = evaluate(net, agent[:40], others[:40], actions[:40], count[:40])["net_input"].reshape(-1, 31)
    for batch in (rows, rows[:47], rows[3:4], rows[:0]):
        np.testing.assert_array_equal(network_output(net.nn, batch), net.nn.make_prediction_raw(batch))


def test_batched_actions_match_the_package_row_by_row(net, dataset):
    agent, others, actions, count, reference = dataset
    info = evaluate(net, agent, others, actions, count)
    ours = info["action"]
    assert ours.shape == reference.shape
    match = np.all(np.abs(ours - reference) <= 1e-9, axis=1)
    bad = np.flatnonzero(~match)
    detail = [(int(m), agent[m].tolist(), others[m, :count[m]].tolist(), actions[m, :count[m]].tolist(),
               reference[m].tolist(), ours[m].tolist()) for m in bad[:3]]
    assert match.all(), f"{len(bad)} of {len(match)} rows differ: {detail}"
    # the rows exercise every branch of the query
    for k in (1, 2, 3):
        assert np.sum(count == k) >= 50, k
    assert np.any(info["cur_dist"] < 0)  # already overlapping
    assert np.any((info["cur_dist"] >= 0) & (info["cur_dist"] < 0.2))  # close now
    near = (info["min_dists"] > 0) & (info["min_dists"] < 0.2)
    assert near.any() and info["collide"].any() and info["reached"].any()
    assert np.any(info["dt"] < 1.0)  # near the goal: look-ahead cut to the time to reach it
    assert np.any(~info["needs_net"].any(axis=1))  # nothing left for the network
    print(f"\n{match.sum()} of {len(match)} rows match; rows by number of others "
          f"{np.bincount(count, minlength=4)[1:].tolist()}; re-scored for a near-tie: {info['rescored'].sum()}")


def test_rescoring_path_gives_the_same_actions(net, dataset):
    """tie_tol=1 sends nearly every row through the per-row re-scoring (the package's own shapes)."""
    agent, others, actions, count, reference = dataset
    sel = np.arange(0, len(count), 7)
    info = evaluate(net, agent[sel], others[sel], actions[sel], count[sel], tie_tol=1.0)
    assert info["rescored"].mean() > 0.5
    np.testing.assert_allclose(info["action"], reference[sel], rtol=0, atol=1e-9)


def test_values_match_the_package(net, dataset):
    """The whole value array, not just its argmax, on a subset of rows."""
    agent, others, actions, count, _ = dataset
    pick = np.arange(0, len(count), max(1, len(count) // 300))
    info = evaluate(net, agent[pick], others[pick], actions[pick], count[pick])
    for r, m in enumerate(pick):
        k = count[m]
        theirs = net.find_next_states_values(agent[m], net.find_feasible_actions(agent[m]),
                                             list(others[m, :k]), list(actions[m, :k]))
        np.testing.assert_allclose(info["values"][r], theirs, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kwargs", [{}, {"radius_margin": 0.05, "others_margin": 0.1},
                                    {"radius_margin": 0.1, "others_radius": 0.8}, {"max_observed": 1},
                                    {"learner_view": True, "others_radius": 0.5}])
def test_act_batched_is_the_policy_act(kwargs):
    """The whole step, batched (CADRLPolicy.act), equals the package's query agent by agent
    (CADRLPolicy.act_row_by_row), bit for bit, non-cooperative agents present."""
    n, episodes = 4, 2
    sim = Simulator(generate("random", n, episodes, 21))
    controlled = np.ones((episodes, n), dtype=bool)
    controlled[1, 3] = False
    ours, theirs, mover = CADRLPolicy(**kwargs), CADRLPolicy(**kwargs), NonCooperativePolicy()
    ours.reset(sim.state, controlled, sim.config)
    theirs.reset(sim.state, controlled, sim.config)
    for _ in range(25 if not kwargs else 12):
        if sim.done:
            break
        a = ours.act(sim.state, controlled)  # the batched query (act_batched)
        b = theirs.act_row_by_row(sim.state, controlled)  # the package's, agent by agent
        np.testing.assert_array_equal(a, b)  # bit for bit: CADRLPolicy.act may take either path
        np.testing.assert_array_equal(ours.turning_dir, theirs.turning_dir)
        sim.step(np.where(controlled[..., None], b, mover.act(sim.state, ~controlled)))


def test_unused_slots_and_input_checks(net, dataset):
    agent, others, actions, count, reference = dataset
    sel = np.flatnonzero(count < 3)[:100]
    junk_o, junk_a = others[sel].copy(), actions[sel].copy()
    for r, m in enumerate(sel):
        junk_o[r, count[m]:] = 1e3
        junk_a[r, count[m]:] = 5.0
    np.testing.assert_allclose(find_next_actions(net, agent[sel], junk_o, junk_a, count[sel]),
                               reference[sel], rtol=0, atol=1e-9)
    one = np.flatnonzero(count == 1)[:20]  # K = 1 arrays
    np.testing.assert_allclose(find_next_actions(net, agent[one], others[one, :1], actions[one, :1], count[one]),
                               reference[one], rtol=0, atol=1e-9)
    assert find_next_actions(net, agent[:0], others[:0], actions[:0], count[:0]).shape == (0, 2)
    with pytest.raises(ValueError):
        find_next_actions(net, agent[:2], others[:2], actions[:2], np.array([0, 1]))


def test_a_step_queried_in_blocks_of_agents_gives_the_same_commands(monkeypatch):
    """act_batched asks in blocks of _AGENTS_PER_QUERY agents (memory); any block size gives the
    package's commands."""
    import commgen_swarm.policies.cadrl_batched as cb

    sim = Simulator(generate("random", 5, 3, 31))
    controlled = np.ones((3, 5), dtype=bool)
    driver = CADRLPolicy()
    driver.reset(sim.state, controlled, sim.config)
    for _ in range(4):
        sim.step(driver.act(sim.state, controlled))
    reference = CADRLPolicy()
    reference.reset(sim.state, controlled, sim.config)
    expected = reference.act_row_by_row(sim.state, controlled)
    monkeypatch.setattr(cb, "_AGENTS_PER_QUERY", 4)  # 15 agents: blocks of 4, 4, 4, 3
    blocks = CADRLPolicy()
    blocks.reset(sim.state, controlled, sim.config)
    np.testing.assert_array_equal(blocks.act(sim.state, controlled), expected)
