"""The batched evaluator's fast path gives each episode the outcome it has when run alone.

``run_to_end`` drops finished episodes from the batch and the learned policy computes only the
episodes and receivers that act; its randomness is keyed per (episode, agent), so neither the
batch an episode shares nor the moment its neighbours end may change its outcome."""

from __future__ import annotations

import numpy as np
import pytest

from commgen_swarm.evaluation import assignment_array, rollout, run_episodes, run_to_end
from commgen_swarm.generators import generate
from commgen_swarm.model.noise import NoiseStream, agent_keys, link_uniforms, plan_noise
from commgen_swarm.policies.commgen import CommgenPolicy
from commgen_swarm.policies.noncooperative import NonCooperativePolicy
from commgen_swarm.simulator import Simulator

KEYS = ("success", "collision", "timeout", "steps")


def _policies(dropout=0.3, link_loss=0.2):
    return {"commgen": CommgenPolicy.from_options(shield=False, dropout=dropout, link_loss=link_loss, seed=7),
            "noncooperative": NonCooperativePolicy()}


def _assert_same(a: dict, b: dict) -> None:
    """Every metric bit for bit: outcomes, and the distances, which would show the last bits of
    any computation that depended on the rows beside it (as the one-receiver pair geometry in
    plain floats did in the batched form until 2026-12-22)."""
    for k in KEYS + ("time_to_goal", "path_length", "min_separation"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_fast_path_matches_each_episode_alone_and_the_plain_rollout():
    cases = generate("random", 4, 6, seed=11)
    names = assignment_array(["commgen", "commgen", "commgen", "noncooperative"], 6, 4)
    fast, _ = run_to_end(Simulator(cases), _policies(), names)
    # the plain rollout (no compaction) over the whole batch
    sim = Simulator(cases)
    rollout(sim, _policies(), names)
    _assert_same(fast, sim.agent_metrics())
    # every episode on its own
    for e in range(6):
        alone, _ = run_to_end(Simulator(cases.select(np.array([e]))), _policies(), names[e:e + 1])
        _assert_same({k: v[e:e + 1] for k, v in fast.items()}, alone)
    # episodes end at different steps, so the batch was compacted on the way
    assert len(np.unique(fast["steps"].max(axis=1))) > 1


def test_chunking_does_not_change_outcomes():
    cases = generate("random", 4, 6, seed=3)
    whole = run_episodes(cases, _policies(0.5, 0.0), "commgen").metrics
    chunked = run_episodes(cases, _policies(0.5, 0.0), "commgen", chunk_size=4).metrics
    _assert_same(whole, chunked)


def test_a_batch_with_first_and_later_decisions_and_no_kept_plan():
    """Rows deciding for the first time beside rows refining their plan, none executing a plan
    unrefined (the shipped S = 1 refines every decision): each episode as it is alone. Until
    2026-12-25 such a batch failed (it never arose: every episode of a batch starts together)."""
    policy = CommgenPolicy.from_options(shield=False, seed=0).swarm
    obs = np.random.default_rng(0).normal(size=(2, 3, policy.input_dim)) * 0.3
    obs[..., 2:4] = np.abs(obs[..., 2:4]) + 0.3
    policy.reset(3, seed=0, batch_size=2)
    policy.act_batch(obs, active=np.array([[True] * 3, [False] * 3]))  # episode 1 has not decided yet
    both = policy.act_batch(obs)
    alone = CommgenPolicy.from_options(shield=False, seed=0).swarm
    alone.reset(3, seed=0, batch_size=1, episodes=[1])
    np.testing.assert_array_equal(alone.act_batch(obs[1:]), both[1:])


def test_noise_is_a_function_of_its_key_and_counter():
    keys = agent_keys(5, [0, 1, 2], [0, 1])
    assert len(np.unique(keys)) == 6
    a = plan_noise(keys.reshape(-1), np.array([0, 0, 3, 1, 0, 2]), 8)
    assert a.shape == (6, 8, 2) and a.dtype == np.float32
    # row by row alone gives the same numbers
    for r, (k, c) in enumerate(zip(keys.reshape(-1), [0, 0, 3, 1, 0, 2])):
        np.testing.assert_array_equal(plan_noise(np.array([k]), np.array([c]), 8)[0], a[r])
    # the per-agent stream draws counter 0, 1, 2, ... of the same function
    stream = NoiseStream(5, 2, 1, 8)
    for c in range(70):  # across a block boundary
        np.testing.assert_array_equal(stream.next(), plan_noise(np.array([keys[2, 1]]), np.array([c]), 8)[0])
    # standard normal to the eye of a few thousand draws
    many = plan_noise(np.repeat(keys[0, :1], 4000), np.arange(4000), 8)
    assert abs(many.mean()) < 0.02 and abs(many.std() - 1.0) < 0.02


def test_link_uniforms_depend_on_the_episode_not_the_batch():
    both = link_uniforms(3, [4, 9], 12, 5)
    np.testing.assert_array_equal(link_uniforms(3, [9], 12, 5)[0], both[1])
    assert not np.array_equal(link_uniforms(3, [9], 13, 5), both[1:])
    assert 0.0 < both.min() and both.max() < 1.0


@pytest.mark.parametrize("compact_below", [0.0, 0.5, 1.0])
def test_compaction_threshold_does_not_change_outcomes(compact_below):
    cases = generate("random", 3, 5, seed=2)
    ref, _ = run_to_end(Simulator(cases), _policies(0.0, 0.3), "commgen", compact_below=0.0)
    got, _ = run_to_end(Simulator(cases), _policies(0.0, 0.3), "commgen", compact_below=compact_below)
    _assert_same(ref, got)


def test_cases_of_several_seeds_and_blackouts_in_one_batch_keep_the_outcomes_of_their_own_runs():
    """``Cases.join_seeds``: each case keyed on its own set's seed (noise, blackout and link draws)
    and run with its own blackout fraction, so ``eval`` may run every cell of one N as one batch
    and report each (cell, seed) as its own run did."""
    from commgen_swarm.simulator import Cases

    names = ["commgen", "commgen", "commgen", "noncooperative"]
    seeds, blackout = [21, 22, 23], [0.0, 0.5, 0.95]
    parts = [generate("random", 4, 4, seed=s) for s in seeds]

    def policies(seed, dropout=0.0):
        return {"commgen": CommgenPolicy.from_options(shield=False, dropout=dropout, link_loss=0.2, seed=seed),
                "noncooperative": NonCooperativePolicy()}

    alone = [run_to_end(Simulator(c), policies(s, d), assignment_array(names, 4, 4))[0]
             for c, s, d in zip(parts, seeds, blackout)]
    joined_cases = Cases.join_seeds(parts, seeds, blackout)
    assert joined_cases.seeds.tolist() == [21] * 4 + [22] * 4 + [23] * 4
    assert joined_cases.episode_ids.tolist() == [0, 1, 2, 3] * 3
    assert joined_cases.select(slice(4, 6)).blackout.tolist() == [0.5, 0.5]
    joined, _ = run_to_end(Simulator(joined_cases), policies(0), assignment_array(names, 12, 4))
    _assert_same({k: np.concatenate([a[k] for a in alone]) for k in joined}, joined)
    # the seed and the blackout matter: the same cases keyed on one seed, or without blackout, end otherwise
    for other in (Cases.join_seeds(parts, [21] * 3, blackout), Cases.join_seeds(parts, seeds)):
        changed, _ = run_to_end(Simulator(other), policies(0), assignment_array(names, 12, 4))
        assert not np.array_equal(changed["path_length"], joined["path_length"])
    with pytest.raises(ValueError, match="blackout"):
        Cases.join_seeds(parts, seeds, [0.0, 1.5, 0.0])


def test_two_inference_threads_give_every_episode_the_same_outcome(monkeypatch):
    """``COMMGEN_INFERENCE_THREADS`` (compute.inference_threads): large calls of the graphs on two
    threads and the pair products split over two threads by receivers; 40 episodes x 4 agents
    (160 receivers, above the split's threshold) and 60 steps, every metric bit for bit."""
    from commgen_swarm.compute import INFERENCE_THREADS_VARIABLE
    from commgen_swarm.model.fast import SPLIT_RECEIVERS
    from commgen_swarm.model.graph import PARALLEL_ROWS

    cases = generate("random", 4, 40, seed=5)
    assert 40 * 4 >= SPLIT_RECEIVERS and 40 * 4 >= PARALLEL_ROWS
    names = assignment_array(["commgen", "commgen", "commgen", "noncooperative"], 40, 4)
    runs = []
    for threads in ("1", "2"):
        monkeypatch.setenv(INFERENCE_THREADS_VARIABLE, threads)
        policies = _policies(0.3, 0.2)
        net = policies["commgen"].swarm.fast_network()
        assert net._threads == int(threads) and net._field.threads == int(threads)
        runs.append(run_to_end(Simulator(cases), policies, names, max_steps=60)[0])
    _assert_same(*runs)
