"""training/hard_scenes.py: which scenes of a DAgger round lead up to a learner's failure."""

import numpy as np

from commgen_swarm.dataset import SceneDataset, load_dataset, save_dataset
from commgen_swarm.training.hard_scenes import failure_windows, main


def _round() -> SceneDataset:
    """Two episodes of 2 learners. Episode 0 (steps 0-9, the round's cap): learner 0 collides with
    learner 1 after step 6, learner 1 still runs at the cap. Episode 1 (steps 0-4, ended): learner 0
    arrives after step 2, learner 1 stops after step 3 far from everyone and from its goal (a
    time-out)."""
    episode = np.array([0] * 10 + [1] * 5, dtype=np.int32)
    step = np.array(list(range(10)) + list(range(5)), dtype=np.int32)
    s, n = len(step), 2
    state = np.zeros((s, n, 8), np.float32)
    state[..., 5] = 0.3  # radius
    state[..., 6] = 1.0  # preferred speed
    ref = np.zeros((s, n, 4), np.float32)
    active = np.ones((s, n), dtype=bool)
    # episode 0: far apart, then touching in the scene after learner 0's last active step (6)
    state[:10, 1, :2] = [5.0, 0.0]
    state[7, 1, :2] = [0.5, 0.0]
    active[7:10, 0] = False
    ref[:10, :, 2:] = [[20.0, 0.0], [-20.0, 0.0]]
    # episode 1: learner 0 at its goal after step 2; learner 1 stopped after step 3, 10 m from anyone
    ref[10:, 0, 2:] = [1.0, 1.0]
    state[13:, 0, :2] = [1.0, 1.0]
    state[10:, 1, :2] = [10.0, 10.0]
    ref[10:, 1, 2:] = [30.0, 30.0]
    active[13:, 0] = False
    active[14:, 1] = False
    zeros = lambda *shape: np.zeros((s, n) + shape, np.float32)
    return SceneDataset(obs=zeros(8), next_obs=zeros(8), actions=zeros(8, 2), action_mask=np.zeros((s, n, 8), bool),
                        global_ref=ref, state=state, active=active, expert=np.ones((s, n), bool),
                        episode=episode, step=step, meta={"labels": "first_action"})


def test_keeps_the_window_before_a_collision_only():
    keep, counts = failure_windows(_round(), window=3)
    assert counts == {"learners": 4, "collided": 1, "timed_out": 1, "arrived": 1, "scenes": 3}
    assert np.flatnonzero(keep).tolist() == [4, 5, 6]  # episode 0, steps 4-6


def test_time_outs_when_asked():
    keep, counts = failure_windows(_round(), window=3, timeouts=True)
    assert counts["scenes"] == 6
    assert np.flatnonzero(keep).tolist() == [4, 5, 6, 11, 12, 13]  # + episode 1, steps 1-3


def test_cli_writes_the_subset(tmp_path):
    save_dataset(_round(), tmp_path / "round")
    assert main([str(tmp_path / "round"), "--out", str(tmp_path / "hard"), "--window", "2"]) == 0
    hard = load_dataset(tmp_path / "hard")
    assert hard.step.tolist() == [5, 6] and hard.episode.tolist() == [0, 0]
    assert hard.meta["hard_scenes"]["collided"] == 1
