import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from _commgen_fixtures import demo_dataset, random_observations
from commgen_swarm.evaluation import run_episodes, summarize
from commgen_swarm.executor import ExecutedPolicy, ExecutorConfig
from commgen_swarm.generators import generate
from commgen_swarm.policies.bc import BCConfig, BCModel, BCPolicy, load_bc, save_bc
from commgen_swarm.simulator import SimConfig, Simulator
from commgen_swarm.training.baselines import BaselineTrainConfig, train_baseline

HORIZON = 4


def tiny(kind: str, **kw) -> BCConfig:
    return BCConfig(kind=kind, horizon=HORIZON, hidden=32, layers=2, message_dim=8, attention_dim=8,
                    attention_heads=2, comm_hidden=16, **kw)


def tiny_train_config(tmp_path, kind: str, **kw) -> BaselineTrainConfig:
    base = dict(output_dir=str(tmp_path / kind), model=tiny(kind), steps=40, batch_scenes=32, lr=3e-3,
                warmup_steps=4, log_every=10, checkpoint_every=20, num_threads=1)
    base.update(kw)
    return BaselineTrainConfig(**base)


@pytest.fixture(scope="module")
def data():
    return demo_dataset(episodes=3, num_agents=4, horizon=HORIZON)


def read_metrics(folder):
    return [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("kind", ["decentralized", "attention", "centralized"])
def test_each_baseline_trains_a_few_steps_and_evaluates(tmp_path, data, kind):
    config = tiny_train_config(tmp_path, kind, eval_every=40, eval_agent_counts=[4], eval_episodes=1)
    train_baseline(config, data=data, progress=False)
    records = read_metrics(tmp_path / kind)
    losses = [r["loss_bc"] for r in records if r["kind"] == "train"]
    assert [r["step"] for r in records if r["kind"] == "train"] == [10, 20, 30, 40]
    assert losses[-1] < losses[0]
    evals = [r for r in records if r["kind"] == "eval"]
    assert len(evals) == 1 and (4 * evals[0]["success_4"]).is_integer()  # 4 agents of one episode
    final = tmp_path / kind / "final"
    assert sorted(p.name for p in final.iterdir()) == ["config.json", "model.safetensors"]
    policy = BCPolicy.from_pretrained(final)
    result = run_episodes(generate("random", 4, 2, 7), {"bc": policy}, "bc")
    summary = summarize(result)
    assert summary["agents"] == 8 and (8 * summary["success"]).is_integer()
    np.testing.assert_equal(summarize(run_episodes(generate("random", 4, 2, 7), {"bc": policy}, "bc")), summary)
    # receding horizon: the last chunks are kept for the executor
    assert policy.current_plans().shape == (2, 4, HORIZON, 2)


def test_centralized_bc_rejects_other_agent_counts(tmp_path, data):
    model = BCModel(tiny("centralized"))
    policy = BCPolicy(model)
    for n in (3, 8):
        cases = generate("random", n, 1, 0)
        with pytest.raises(ValueError, match=r"centralized BC is defined for exactly 4 agents.*got N=" + str(n)):
            run_episodes(cases, {"bc": policy}, "bc")
        with pytest.raises(ValueError, match="exactly 4 agents"):
            model(torch.zeros(1, n, 8))
    three = demo_dataset(episodes=1, num_agents=3, horizon=HORIZON)
    with pytest.raises(ValueError, match="exactly 4 agents"):
        train_baseline(tiny_train_config(tmp_path, "centralized", steps=2), data=three, progress=False)


@pytest.mark.parametrize("kind", ["decentralized", "attention"])
def test_decentralized_baselines_run_at_any_agent_count(kind):
    policy = BCPolicy(BCModel(tiny(kind)))
    for n in (1, 2, 8):
        sim = Simulator(generate("random", n, 2, 1))
        policy.reset(sim.state, np.ones((2, n), bool), sim.config)
        actions = policy.act(sim.state, np.ones((2, n), bool))
        assert actions.shape == (2, n, 2) and np.isfinite(actions).all()
        assert np.all(actions[..., 0] >= 0) and np.all(actions[..., 0] <= sim.state.pref_speed + 1e-9)


@pytest.mark.parametrize("pair_geometry", [False, True])
def test_attention_is_permutation_equivariant_and_uses_messages(pair_geometry):
    torch.manual_seed(0)
    model = BCModel(tiny("attention", pair_geometry=pair_geometry)).eval()
    obs = torch.as_tensor(random_observations(np.random.default_rng(0), 2, 5), dtype=torch.float32)
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        out = model(obs)
        out_perm = model(obs[:, perm])
        torch.testing.assert_close(out[:, perm], out_perm, atol=1e-5, rtol=1e-5)
        silent = model(obs, torch.zeros(2, 5, 5, dtype=torch.bool))
        assert not torch.allclose(out, silent)
        # a lone agent (nothing received) reads the same as a silent one
        torch.testing.assert_close(model(obs[:, :1]), silent[:, :1], atol=1e-5, rtol=1e-5)


def test_attention_pair_geometry_reads_the_pair_features():
    """Same weights for messages and heads: the pair branch alone changes the output, and a peer's
    observation changes a receiver's output only through the links it received."""
    torch.manual_seed(0)
    with_pair = BCModel(tiny("attention", pair_geometry=True)).eval()
    plain = BCModel(tiny("attention")).eval()
    plain.load_state_dict({k: v for k, v in with_pair.state_dict().items() if "pair" not in k})
    obs = torch.as_tensor(random_observations(np.random.default_rng(3), 2, 4), dtype=torch.float32)
    received = torch.ones(2, 4, 4, dtype=torch.bool)
    received[:, 0, 3] = False  # agent 0 does not hear agent 3
    moved = obs.clone()
    moved[:, 3, 4:] += 0.5  # agent 3's own neighbour block changes
    with torch.no_grad():
        out = with_pair(obs, received)
        assert not torch.allclose(out, plain(obs, received), atol=1e-4)
        out_moved = with_pair(moved, received)
        torch.testing.assert_close(out_moved[:, 0], out[:, 0])
        assert not torch.allclose(out_moved[:, 1], out[:, 1], atol=1e-4)
        with pytest.raises(ValueError, match="pair features"):
            with_pair.attention(torch.zeros(1, 2, 8), torch.ones(1, 2, 2, dtype=torch.bool))


def test_decentralized_bc_ignores_peers():
    model = BCModel(tiny("decentralized")).eval()
    obs = torch.as_tensor(random_observations(np.random.default_rng(1), 1, 4), dtype=torch.float32)
    with torch.no_grad():
        torch.testing.assert_close(model(obs)[:, :1], model(obs[:, :1]))


def test_checkpoint_round_trip_without_pickle(tmp_path):
    model = BCModel(tiny("attention")).eval()
    with torch.no_grad():
        model.normalizer.action_std.copy_(torch.tensor([0.3, 0.2]))
    save_bc(model, tmp_path / "ckpt", extra={"note": "test"})
    meta = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert meta["format"] == "commgen-swarm/bc-policy/v1" and meta["model"]["kind"] == "attention"
    assert set(load_file(str(tmp_path / "ckpt" / "model.safetensors"))) == set(model.state_dict())
    loaded = load_bc(tmp_path / "ckpt")
    obs = torch.as_tensor(random_observations(np.random.default_rng(2), 3, 4), dtype=torch.float32)
    with torch.no_grad():
        torch.testing.assert_close(model(obs), loaded(obs))
    with pytest.raises(ValueError, match="not a BC checkpoint"):
        (tmp_path / "other").mkdir()
        (tmp_path / "other" / "config.json").write_text(json.dumps({"format": "x", "model": {}}))
        load_bc(tmp_path / "other")


def test_resume_reproduces_an_uninterrupted_run(tmp_path, data):
    train_baseline(tiny_train_config(tmp_path / "a", "attention", steps=20, checkpoint_every=10), data=data,
                   progress=False)
    # a second run that "crashed" after step 10: give it that checkpoint and resume
    (tmp_path / "b" / "attention").mkdir(parents=True)
    shutil.copytree(tmp_path / "a" / "attention" / "checkpoints" / "step_0000010",
                    tmp_path / "b" / "attention" / "latest")
    train_baseline(tiny_train_config(tmp_path / "b", "attention", steps=20, checkpoint_every=10), data=data,
                   progress=False)
    assert [r["step"] for r in read_metrics(tmp_path / "b" / "attention")] == [20]
    a = load_file(str(tmp_path / "a" / "attention" / "final" / "model.safetensors"))
    b = load_file(str(tmp_path / "b" / "attention" / "final" / "model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=1e-5)


def test_executor_wraps_a_bc_policy():
    policy = ExecutedPolicy(BCPolicy(BCModel(tiny("decentralized"))), ExecutorConfig(mode="waypoint"))
    result = run_episodes(generate("diagonal_swap", 4, 1, 0), {"p": policy}, "p", SimConfig(timeout_ratio=1.0))
    assert result.metrics["success"].shape == (1, 4)
