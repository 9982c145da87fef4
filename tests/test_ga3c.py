"""GA3C-CADRL without TensorFlow: our checkpoint reader, our numpy network against TensorFlow's own
outputs (tests/data/ga3c_reference.npz, made by scripts/make_ga3c_fixture.py), our observation
against the package's sensor, and the policy in closed loop."""

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gym_collision_avoidance", reason="the GA3C-CADRL checkpoint's package is not installed")

from commgen_swarm.agent_model import AgentLimits  # noqa: E402
from commgen_swarm.evaluation import run_episodes, summarize  # noqa: E402
from commgen_swarm.generators import generate, pair_swap  # noqa: E402
from commgen_swarm.policies import make_policy  # noqa: E402
from commgen_swarm.policies import ga3c  # noqa: E402
from commgen_swarm.policies.noncooperative import NonCooperativePolicy  # noqa: E402
from commgen_swarm.simulator import SimConfig, Simulator  # noqa: E402
from commgen_swarm.tf_checkpoint import CheckpointError, read_checkpoint, read_footer, read_index  # noqa: E402

FIXTURE = Path(__file__).parent / "data" / "ga3c_reference.npz"

NETWORK_SHAPES = {
    "rnn/lstm_cell/kernel:0": (71, 256), "rnn/lstm_cell/bias:0": (256,),
    "layer1/kernel:0": (68, 256), "layer1/bias:0": (256,),
    "layer2/kernel:0": (256, 256), "layer2/bias:0": (256,),
    "fullyconnected1/kernel:0": (256, 256), "fullyconnected1/bias:0": (256,),
    "logits_p/kernel:0": (256, 11), "logits_p/bias:0": (11,),
    "logits_v/kernel:0": (256, 1), "logits_v/bias:0": (1,),
}


@pytest.fixture(scope="module")
def prefix():
    return ga3c.checkpoint_prefix()


@pytest.fixture(scope="module")
def policy():
    return ga3c.GA3CPolicy()


# ------------------------------------------------------------------------------- reader
def test_reader_reads_the_shipped_checkpoint(prefix):
    weights = read_checkpoint(prefix)
    assert len(weights) == 39  # the network, its Adam slots, beta powers and the step counter
    for name, shape in NETWORK_SHAPES.items():
        assert weights[name].shape == shape and weights[name].dtype == np.float32
        assert np.all(np.isfinite(weights[name]))
        assert weights[f"{name[:-2]}/Adam:0"].shape == shape
    assert weights["step:0"].dtype == np.int32 and weights["step:0"].shape == ()
    assert weights["beta1_power:0"].shape == ()


def test_reader_subset_and_missing_name(prefix):
    sub = read_checkpoint(prefix, names=["layer1/bias:0"])
    assert list(sub) == ["layer1/bias:0"]
    with pytest.raises(KeyError, match="no_such"):
        read_checkpoint(prefix, names=["no_such:0"])


def _copy_checkpoint(prefix: Path, folder: Path) -> Path:
    for suffix in (".index", ".data-00000-of-00001"):
        shutil.copy(f"{prefix}{suffix}", folder / f"ckpt{suffix}")
    return folder / "ckpt"


def test_reader_refuses_compressed_blocks_and_corruption(prefix, tmp_path):
    copy = _copy_checkpoint(prefix, tmp_path)
    index = bytearray(Path(f"{copy}.index").read_bytes())
    _, handle = read_footer(bytes(index))
    index[handle.offset + handle.size] = 1  # the index block's trailer now says "snappy"
    Path(f"{copy}.index").write_bytes(bytes(index))
    with pytest.raises(CheckpointError, match="compressed"):
        read_checkpoint(copy)

    copy = _copy_checkpoint(prefix, tmp_path)
    _, entries = read_index(copy)
    data = bytearray(Path(f"{copy}.data-00000-of-00001").read_bytes())
    data[entries["layer1/kernel:0"].offset] ^= 0xFF
    Path(f"{copy}.data-00000-of-00001").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum mismatch for variable 'layer1/kernel:0'"):
        read_checkpoint(copy)
    assert read_checkpoint(copy, verify_checksums=False)["layer1/kernel:0"].shape == (68, 256)


# ------------------------------------------------------------------------------- network
def test_network_reproduces_tensorflow():
    ref = np.load(FIXTURE)
    weights = ga3c.load_weights()
    assert set(ref["obs"][:, 0]) == set(range(20))  # 0 to 19 other agents
    np.testing.assert_array_equal(ga3c.OBS_MEAN, ref["graph_mean"])
    np.testing.assert_array_equal(ga3c.OBS_STD, ref["graph_std"])
    np.testing.assert_allclose(ga3c.policy_logits(weights, ref["obs"]), ref["logits"], rtol=1e-5, atol=1e-4)
    probs = ga3c.action_probabilities(weights, ref["obs"])
    np.testing.assert_allclose(probs, ref["probs"], atol=1e-5)
    np.testing.assert_array_equal(probs.argmax(axis=1), ref["probs"].argmax(axis=1))


def test_action_set_and_command_mapping():
    assert ga3c.ACTIONS.shape == (11, 2)
    sixth = math.pi / 6
    np.testing.assert_allclose(ga3c.ACTIONS[[0, 2, 4, 5, 8, 10]],
                               [[1, -sixth], [1, 0], [1, sixth], [0.5, -sixth], [0, -sixth], [0, sixth]])
    limits = AgentLimits(max_heading_change=0.4)
    cmd = ga3c.commands_from_actions(np.array([4, 6, 9]), np.array([1.2, 2.0, 0.8]), limits)
    np.testing.assert_allclose(cmd, [[1.2, 0.4], [1.0, 0.0], [0.0, 0.0]])


# ------------------------------------------------------------------------------- observation
def _package_observation(state, b, i, max_observed):
    """The package's own observation vector for agent i (Agent + OtherAgentsStatesSensor as in its
    GA3C-CADRL-10 evaluation)."""
    from gym_collision_avoidance.envs.agent import Agent
    from gym_collision_avoidance.envs.dynamics.UnicycleDynamics import UnicycleDynamics
    from gym_collision_avoidance.envs.policies.NonCooperativePolicy import NonCooperativePolicy as Noncoop
    from gym_collision_avoidance.envs.sensors.OtherAgentsStatesSensor import OtherAgentsStatesSensor

    agents = []
    for j in range(state.num_agents):
        a = Agent(*state.position[b, j], *state.goal[b, j], state.radius[b, j], state.pref_speed[b, j],
                  state.heading[b, j], Noncoop, UnicycleDynamics, [], j)
        a.vel_global_frame = state.velocity[b, j].copy()
        agents.append(a)
    sensor = OtherAgentsStatesSensor()
    sensor.set_args({"agent_sorting_method": "closest_last", "max_num_other_agents_observed": max_observed})
    others = sensor.sense(agents, i)
    host = agents[i]
    head = [host.num_other_agents_observed, host.dist_to_goal, host.heading_ego_frame, host.pref_speed, host.radius]
    return np.array(head), others[:host.num_other_agents_observed]


@pytest.mark.parametrize("num_agents, seed", [(4, 0), (7, 2)])
def test_observation_matches_the_package_sensor(num_agents, seed):
    from gym_collision_avoidance.envs import Config

    sim = Simulator(generate("random", num_agents, 1, seed=seed))
    mover = NonCooperativePolicy()
    controlled = np.ones((1, num_agents), dtype=bool)
    for _ in range(8):  # somewhere with non-zero velocities and headings off the goal direction
        sim.step(mover.act(sim.state, controlled) * np.array([0.7, 0.3]))
    room = Config.MAX_NUM_OTHER_AGENTS_OBSERVED  # the package's default config has room for 3
    for i in range(num_agents):
        ours = ga3c.observation_vector(sim.state, 0, i)
        head, theirs = _package_observation(sim.state, 0, i, min(room, ga3c.MAX_OBSERVED))
        n = int(ours[0])
        assert n == num_agents - 1
        np.testing.assert_allclose(ours[1:5], head[1:], atol=1e-12)
        rows = ours[5:5 + 7 * n].reshape(n, 7)
        # the package keeps the nearest `room` agents, nearest last: the tail of our (farthest-first) rows
        np.testing.assert_allclose(rows[n - len(theirs):], theirs, atol=1e-12)
        assert np.all(ours[5 + 7 * n:] == 0.0)


def test_observation_keeps_the_19_nearest():
    sim = Simulator(generate("random", 24, 1, seed=5))
    obs = ga3c.observation_vector(sim.state, 0, 0)
    assert obs[0] == 19 and obs.shape == (ga3c.OBS_SIZE,)
    surface = obs[5:].reshape(19, 7)[:, 6]
    assert np.all(np.diff(np.round(surface, 2)) <= 0)  # farthest first
    s = sim.state
    all_surface = np.linalg.norm(s.position[0, 1:] - s.position[0, 0], axis=1) - s.radius[0, 0] - s.radius[0, 1:]
    np.testing.assert_allclose(np.sort(surface), np.sort(all_surface)[:19])


# ------------------------------------------------------------------------------- closed loop
def test_make_policy_and_reproduce_availability():
    from commgen_swarm.training.reproduce import METHOD, method_unavailable

    assert isinstance(make_policy("ga3c"), ga3c.GA3CPolicy)
    assert method_unavailable(METHOD["ga3c"]) is None


def test_two_agent_head_on_swap(policy):
    result = run_episodes(pair_swap(6.0, radius=0.5, pref_speed=1.0), {"ga3c": policy}, "ga3c")
    stats = summarize(result)
    assert stats["success"] == 1.0 and stats["collision"] == 0.0
    assert result.metrics["min_separation"].min() > 0.0


def test_four_agent_random_cases(policy):
    result = run_episodes(generate("random", 4, 4, seed=1), {"ga3c": policy}, "ga3c")
    stats = summarize(result)
    assert stats["success"] == 1.0 and stats["collision"] == 0.0


def test_turn_limit_is_respected(policy):
    cfg = SimConfig(limits=AgentLimits(max_heading_change=math.pi / 12))
    sim = Simulator(generate("random", 4, 2, seed=3), cfg)
    controlled = np.ones((2, 4), dtype=bool)
    policy.reset(sim.state, controlled, cfg)
    for _ in range(20):
        cmd = policy.act(sim.state, controlled)
        assert np.all(np.abs(cmd[..., 1]) <= math.pi / 12 + 1e-12)
        assert np.all((cmd[..., 0] >= 0) & (cmd[..., 0] <= sim.state.pref_speed + 1e-12))
        sim.step(cmd)


def test_missing_package_gives_the_install_hint(monkeypatch):
    from commgen_swarm.training.reproduce import METHOD, method_unavailable

    monkeypatch.setattr(ga3c.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ImportError, match="pip install --no-deps gym-collision-avoidance"):
        ga3c.checkpoint_prefix()
    assert method_unavailable(METHOD["ga3c"]).startswith("not available: GA3C-CADRL needs the package")
