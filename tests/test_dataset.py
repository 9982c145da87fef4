"""Demonstration dataset: shapes, padding, seeded reproducibility, on-disk round trip, resume."""

import numpy as np
import pytest

from commgen_swarm.dataset import (
    FIELDS, CollectSpec, collect, future_actions, load_dataset, record_episodes, save_dataset,
)
from commgen_swarm.generators import pair_swap
from commgen_swarm.policies.noncooperative import NonCooperativePolicy
from commgen_swarm.simulator import SimConfig


def test_future_actions_padding():
    executed = np.arange(5 * 1 * 2, dtype=float).reshape(5, 1, 2)
    acted = np.array([[True], [True], [True], [False], [False]])
    acts, mask = future_actions(executed, acted, horizon=3)
    assert acts.shape == (5, 1, 3, 2) and mask.shape == (5, 1, 3)
    np.testing.assert_array_equal(acts[0, 0], executed[0:3, 0])
    np.testing.assert_array_equal(mask[1, 0], [True, True, False])
    np.testing.assert_array_equal(acts[2, 0, 1:], 0.0)
    assert not mask[3].any()


def test_record_episodes_fields_and_alignment():
    cases = pair_swap(3.0, radius=0.3)
    names = np.array([["noncooperative", "noncooperative"]], dtype=object)
    data = record_episodes(cases, {"noncooperative": NonCooperativePolicy()}, names, SimConfig(), 4,
                           np.array([7]), expert_name="noncooperative")
    s = len(data)
    assert data.obs.shape == (s, 2, 8) and data.actions.shape == (s, 2, 4, 2)
    assert data.global_ref.shape == (s, 2, 4) and data.state.shape == (s, 2, 7)
    assert np.all(data.episode == 7) and np.array_equal(data.step, np.arange(s))
    np.testing.assert_allclose(data.next_obs[:-1], data.obs[1:], atol=1e-6)  # o_{t+1} is the next scene's o
    np.testing.assert_allclose(data.actions[:-1, :, 1], data.actions[1:, :, 0])  # chunks shift by one
    assert data.expert.all() and data.active[0].all()


def test_collect_is_seeded_round_trips_and_resumes(tmp_path):
    pytest.importorskip("gym_collision_avoidance", reason="the SA-CADRL expert is not installed")
    spec = CollectSpec(episodes=2, seed=11, chunk=1, noncooperative_fraction=0.5)
    a = collect(spec, tmp_path / "a", workers=1, progress=False)
    b = collect(spec, tmp_path / "b", workers=2, progress=False)
    for key in FIELDS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    loaded = load_dataset(tmp_path / "a")
    for key in FIELDS:
        np.testing.assert_array_equal(getattr(loaded, key), getattr(a, key))
    assert loaded.meta["horizon"] == 8 and loaded.meta["num_agents"] == 4
    assert set(np.unique(loaded.episode)) == {0, 1}
    assert loaded.actions.dtype == np.float32 and loaded.active.dtype == bool
    # drop one chunk: a rerun recomputes only that one and gives the same data
    (tmp_path / "a" / "parts" / "episodes_000001_000001.npz").unlink()
    again = collect(spec, tmp_path / "a", workers=1, progress=False)
    assert again.meta["resumed_chunks"] == 1
    np.testing.assert_array_equal(again.actions, a.actions)


def test_save_load_round_trip_and_errors(tmp_path):
    data = record_episodes(pair_swap(2.0), {"noncooperative": NonCooperativePolicy()},
                           np.array([["noncooperative"] * 2], dtype=object), SimConfig(), 3, np.array([0]),
                           expert_name="noncooperative")
    save_dataset(data, tmp_path / "d")
    back = load_dataset(tmp_path / "d")
    np.testing.assert_array_equal(back.obs, data.obs)
    with pytest.raises(FileNotFoundError, match="commgen-swarm collect"):
        load_dataset(tmp_path / "nothing")
