import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from safetensors.torch import load_file

from _commgen_fixtures import TINY, demo_dataset
from commgen_swarm.dataset import save_dataset
from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.training.config import TrainConfig
from commgen_swarm.training.train import main, train


@pytest.fixture(scope="module")
def data():
    return demo_dataset(episodes=3, num_agents=3, horizon=TINY.horizon)


def tiny_config(tmp_path, **kw) -> TrainConfig:
    base = dict(output_dir=str(tmp_path / "run"), model=TINY.model_dump(), batch_scenes=32, steps=60,
                lr=3e-3, warmup_steps=5, log_every=10, eval_every=0, checkpoint_every=30,
                num_threads=1, seed=0)
    base.update(kw)
    return TrainConfig(**base)


def read_metrics(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_config_is_validated():
    with pytest.raises(ValueError):
        TrainConfig(lambda_1=1.0)  # the paper's lambdas are < 1
    with pytest.raises(ValueError):
        TrainConfig(unknown_field=3)


def test_tiny_training_run_lowers_the_loss(tmp_path, data):
    config = tiny_config(tmp_path)
    train(config, data=data, progress=False)
    run = tmp_path / "run"
    logs = [r for r in read_metrics(run) if r["kind"] == "train"]
    assert [r["step"] for r in logs] == [10, 20, 30, 40, 50, 60]
    assert logs[-1]["loss_total"] < 0.8 * logs[0]["loss_total"]
    assert logs[-1]["loss_cfm"] < logs[0]["loss_cfm"]
    for folder in (run / "final", run / "latest", run / "checkpoints" / "step_0000030"):
        assert (folder / "config.json").exists() and (folder / "model.safetensors").exists()
    policy = SwarmPolicy.from_pretrained(run / "final")
    policy.reset(3, seed=0)
    assert policy.act(data.obs[0]).shape == (3, 2)


def test_resume_reproduces_an_uninterrupted_run(tmp_path, data):
    full = tiny_config(tmp_path / "a", steps=40, checkpoint_every=20)
    train(full, data=data, progress=False)
    # a second run that "crashed" after step 20: give it the checkpoint and resume
    resumed = tiny_config(tmp_path / "b", steps=40, checkpoint_every=20)
    (tmp_path / "b" / "run").mkdir(parents=True)
    import shutil

    shutil.copytree(tmp_path / "a" / "run" / "checkpoints" / "step_0000020", tmp_path / "b" / "run" / "latest")
    train(resumed, data=data, progress=False)
    steps = [r["step"] for r in read_metrics(tmp_path / "b" / "run")]
    assert steps[0] == 30  # started after the checkpoint
    a = load_file(str(tmp_path / "a" / "run" / "final" / "model.safetensors"))
    b = load_file(str(tmp_path / "b" / "run" / "final" / "model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=1e-5)


def test_main_with_yaml_and_closed_loop_eval(tmp_path, data):
    save_dataset(data, tmp_path / "data")
    cfg = tiny_config(tmp_path, data=str(tmp_path / "data"), steps=10, eval_every=10,
                      eval_agent_counts=[2], eval_episodes=1).model_dump(mode="json")
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    assert main([str(tmp_path / "cfg.yaml"), "--set", "steps=10", "--no-progress"]) == 0
    evals = [r for r in read_metrics(tmp_path / "run") if r["kind"] == "eval"]
    assert len(evals) == 1 and 0.0 <= evals[0]["success_2"] <= 1.0


def test_main_trains_several_configs_side_by_side(tmp_path, data, capsys):
    """Two configs train at once, each in its own process: the same weights each gives alone."""
    save_dataset(data, tmp_path / "data")
    paths = []
    for seed in (0, 1):
        cfg = tiny_config(tmp_path, data=str(tmp_path / "data"), steps=6, seed=seed,
                          output_dir=str(tmp_path / f"run{seed}")).model_dump(mode="json")
        paths.append(tmp_path / f"cfg{seed}.yaml")
        paths[-1].write_text(yaml.safe_dump(cfg))
    assert main([str(p) for p in paths] + ["--no-progress"]) == 0
    assert capsys.readouterr().out.count("run") >= 2
    alone = train(tiny_config(tmp_path, data=str(tmp_path / "data"), steps=6, seed=1, output_dir=str(tmp_path / "alone")),
                  progress=False)
    assert alone
    ours, theirs = load_file(str(tmp_path / "run1" / "final" / "model.safetensors")), \
        load_file(str(tmp_path / "alone" / "final" / "model.safetensors"))
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)
    with pytest.raises(SystemExit):  # two runs cannot share a folder
        main([str(paths[0]), str(paths[0])])


def test_dagger_relabels_first_actions_and_trains(tmp_path):
    pytest.importorskip("gym_collision_avoidance")
    from _commgen_fixtures import tiny_model
    from commgen_swarm.training.dagger import relabel

    swarm = SwarmPolicy(tiny_model())
    data = relabel(swarm, episodes=2, seed=5, horizon=TINY.horizon, batch=2, max_steps=4, progress=False)
    assert data.meta["labels"] == "first_action"
    assert len(data) == 8 and data.actions.shape[2] == TINY.horizon
    assert not data.action_mask[:, :, 1:].any()
    np.testing.assert_array_equal(data.action_mask[:, :, 0], data.active & data.expert)
    from commgen_swarm.training.train import SceneTensors

    scenes = SceneTensors([data, demo_dataset(episodes=1, num_agents=4, horizon=TINY.horizon)])
    assert not scenes.tensors["full_plan"][:8].any() and scenes.tensors["full_plan"][8:].all()
    train(tiny_config(tmp_path, steps=5, log_every=5, checkpoint_every=5), data=[data], progress=False)


def test_dagger_relabelling_does_not_depend_on_the_workers():
    """The batches run in worker processes (fork), joined in order: the same dataset as in one process."""
    pytest.importorskip("gym_collision_avoidance")
    from _commgen_fixtures import tiny_model
    from commgen_swarm.training.dagger import relabel

    swarm = SwarmPolicy(tiny_model())
    kw = dict(episodes=6, seed=5, horizon=TINY.horizon, batch=2, max_steps=4, progress=False,
              noncooperative_fraction=0.5)
    one, two = relabel(swarm, workers=1, **kw), relabel(swarm, workers=2, **kw)
    assert len(one) == len(two) > 0 and sorted(set(one.episode.tolist())) == list(range(6))
    for key, value in one.arrays().items():
        np.testing.assert_array_equal(value, two.arrays()[key], err_msg=key)


def test_dagger_with_another_expert_labels_with_that_expert():
    from _commgen_fixtures import tiny_model
    from commgen_swarm.policies.orca import ORCAPolicy
    from commgen_swarm.training.dagger import make_expert, relabel

    swarm = SwarmPolicy(tiny_model())
    data = relabel(swarm, episodes=2, seed=5, horizon=TINY.horizon, batch=2, max_steps=3, progress=False,
                   noncooperative_fraction=0.0, expert="orca")
    assert data.meta["relabel_expert"] == "ORCA"
    # the first scene of each episode is the starting state: ORCA's own command there is the label
    first = data.step == 0
    from commgen_swarm.dataset import CollectSpec, episode_setup
    from commgen_swarm.simulator import Cases, Simulator

    spec = CollectSpec(episodes=2, seed=5, horizon=TINY.horizon, noncooperative_fraction=0.0)
    sim = Simulator(Cases.concatenate([episode_setup(spec, e)[0] for e in range(2)]), spec.sim_config())
    orca, everyone = ORCAPolicy(), np.ones(sim.state.position.shape[:2], dtype=bool)
    orca.reset(sim.state, everyone, sim.config)
    expected = sim.config.limits.clip(orca.act(sim.state, everyone), sim.state.pref_speed)
    np.testing.assert_allclose(data.actions[first][:, :, 0], expected, atol=1e-5)
    with pytest.raises(ValueError, match="cadrl expert only"):
        make_expert("orca", radius_margin=0.1)


def test_training_without_communication_never_touches_the_messages(tmp_path, data):
    with pytest.raises(ValueError, match="guidance_weight"):
        tiny_config(tmp_path, communication=False)  # a conditioned field it never trained
    config = tiny_config(tmp_path, communication=False, steps=20, checkpoint_every=10,
                         inference={**TrainConfig().inference.model_dump(), "guidance_weight": 0.0})
    torch.manual_seed(0)
    train(config, data=data, progress=False)
    run = tmp_path / "run"
    logs = [r for r in read_metrics(run) if r["kind"] == "train"]
    assert all(r["loss_cfm"] == 0.0 and r["loss_aux"] == 0.0 for r in logs)
    assert logs[-1]["loss_ufm"] < logs[0]["loss_ufm"]
    # the communication module keeps its initial weights (same seed, zero steps of it)
    trained = load_file(run / "final" / "model.safetensors")
    start = load_file(run / "checkpoints" / "step_0000010" / "model.safetensors")
    comm = [k for k in trained if k.startswith("communication.")]
    field = [k for k in trained if k.startswith("velocity_field.")]
    assert comm and field
    assert all(torch.equal(trained[k], start[k]) for k in comm)
    assert any(not torch.equal(trained[k], start[k]) for k in field)
    policy = SwarmPolicy.from_pretrained(run / "final")
    assert policy.inference.guidance_weight == 0.0


def test_ship_checkpoint_copies_weights_and_the_filter_stays_outside(tmp_path):
    import json

    from _commgen_fixtures import tiny_model
    from commgen_swarm.model.config import InferenceConfig
    from commgen_swarm.shield import ShieldConfig
    from commgen_swarm.training.ship_checkpoint import main as ship_main

    # a run saved with a filter setting (as checkpoints of older versions were)
    SwarmPolicy(tiny_model(), InferenceConfig(guidance_weight=1.5, shield=ShieldConfig())).save_pretrained(tmp_path / "run")
    assert ship_main([str(tmp_path / "run"), str(tmp_path / "ship")]) == 0
    assert json.loads((tmp_path / "ship" / "config.json").read_text())["inference"].get("shield") is None
    shipped = SwarmPolicy.from_pretrained(tmp_path / "ship")
    assert shipped.inference.shield is None and shipped.guidance_weight == 1.5
    assert (tmp_path / "run" / "model.safetensors").read_bytes() == (tmp_path / "ship" / "model.safetensors").read_bytes()
    # from_pretrained is the network alone even where a filter was stored; the filter on request
    assert SwarmPolicy.from_pretrained(tmp_path / "run").inference.shield is None
    assert SwarmPolicy.from_pretrained(tmp_path / "run", shield=True).inference.shield == ShieldConfig()
    assert SwarmPolicy.from_pretrained(tmp_path / "run", shield={"margin": 0.2}).inference.shield.margin == 0.2
    ship_main([str(tmp_path / "ship"), str(tmp_path / "off"), "--no-refine-without-messages"])
    off = SwarmPolicy.from_pretrained(tmp_path / "off").inference
    assert off.shield is None and off.refine_without_messages is False
    ship_main([str(tmp_path / "ship"), str(tmp_path / "cool"), "--noise-scale", "0.5", "--message-hold", "3"])
    cool = SwarmPolicy.from_pretrained(tmp_path / "cool").inference
    assert (cool.noise_scale, cool.message_hold, cool.guidance_weight) == (0.5, 3, 1.5)
    with pytest.raises(SystemExit, match="--noise-scale -1.0: .*greater than or equal to 0"):
        ship_main([str(tmp_path / "ship"), str(tmp_path / "bad"), "--noise-scale", "-1"])
    with pytest.raises(SystemExit, match="not a checkpoint folder"):
        ship_main([str(tmp_path / "nothing"), str(tmp_path / "x")])


def test_weight_average_follows_its_closed_form():
    from commgen_swarm.training.train import WeightAverage
    from _commgen_fixtures import tiny_model

    model = tiny_model()
    start = [p.detach().clone() for p in model.parameters()]
    average = WeightAverage(model, decay=0.9)
    targets = []
    for k in range(3):  # move the weights, then average: d_k = min(0.9, (1 + k) / (10 + k))
        with torch.no_grad():
            for p in model.parameters():
                p.add_(1.0)
        targets.append([p.detach().clone() for p in model.parameters()])
        average.update(model)
    expected = start
    for k, weights in enumerate(targets):
        d = min(0.9, (1 + k) / (10 + k))
        expected = [d * e + (1 - d) * w for e, w in zip(expected, weights)]
    for got, want in zip(average.shadow.parameters(), expected):
        torch.testing.assert_close(got, want)
    assert not any(p.requires_grad for p in average.shadow.parameters())


def test_weight_average_is_what_is_saved_and_resumes_exactly(tmp_path, data):
    full = tiny_config(tmp_path / "a", steps=40, checkpoint_every=20, ema_decay=0.95)
    train(full, data=data, progress=False)
    plain = tiny_config(tmp_path / "p", steps=40, checkpoint_every=20)
    train(plain, data=data, progress=False)
    a = load_file(str(tmp_path / "a" / "run" / "final" / "model.safetensors"))
    p = load_file(str(tmp_path / "p" / "run" / "final" / "model.safetensors"))
    # the same optimisation (same seed): the average lags the plain weights it averages
    raw = {k[4:]: v for k, v in load_file(str(tmp_path / "a" / "run" / "latest" / "trainer_state.safetensors")).items()
           if k.startswith("raw.")}
    for k in p:
        torch.testing.assert_close(raw[k], p[k], atol=1e-6, rtol=1e-5)
    moved = [k for k in p if k.startswith("velocity_field.") and not torch.allclose(a[k], p[k])]
    assert moved, "the saved weights are the plain ones, not their average"
    # resumed after step 20 with the average: the same final average
    import shutil

    (tmp_path / "b" / "run").mkdir(parents=True)
    shutil.copytree(tmp_path / "a" / "run" / "checkpoints" / "step_0000020", tmp_path / "b" / "run" / "latest")
    train(tiny_config(tmp_path / "b", steps=40, checkpoint_every=20, ema_decay=0.95), data=data, progress=False)
    b = load_file(str(tmp_path / "b" / "run" / "final" / "model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=1e-5)
    # a plain checkpoint cannot silently resume as an averaged run, nor the reverse
    (tmp_path / "c" / "run").mkdir(parents=True)
    shutil.copytree(tmp_path / "p" / "run" / "checkpoints" / "step_0000020", tmp_path / "c" / "run" / "latest")
    with pytest.raises(ValueError, match="without a weight average"):
        train(tiny_config(tmp_path / "c", steps=40, ema_decay=0.95), data=data, progress=False)


def test_link_dropout_loses_messages_only_in_the_scenes_it_is_meant_for(tmp_path, data):
    """link_dropout changes the losses of a 3-agent batch; with link_dropout_max_agents 2 the
    same batch is trained as without it (the messages of larger scenes all arrive)."""
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.training.train import SceneTensors, compute_losses, fit_normalizer

    scenes = SceneTensors([data])
    model = CommGenModel(TINY)
    fit_normalizer(model, scenes)

    def losses(**kw):
        config = tiny_config(tmp_path, **kw)
        batch = scenes.sample(16, torch.Generator().manual_seed(1))
        return compute_losses(model, batch, config, torch.Generator().manual_seed(2))["cfm"].item()

    plain = losses()
    assert losses(link_dropout=0.9) != plain
    assert losses(link_dropout=0.9, link_dropout_max_agents=2) == plain
    assert losses(link_dropout=0.9, link_dropout_max_agents=3) != plain


def test_clearance_loss_is_an_option_of_the_s1_policy_and_adds_its_term(tmp_path, data):
    """clearance_weight (beyond the paper) needs the S = 1 inference; on a batch it adds
    weight x the clearance term to Eq. (15)'s total and leaves the paper's terms as they were,
    and its gradient reaches the field and the messages."""
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.training.train import SceneTensors, compute_losses, fit_normalizer

    with pytest.raises(ValueError, match="euler_steps 1"):
        tiny_config(tmp_path, clearance_weight=1.0, inference={"euler_steps": 5})
    scenes = SceneTensors([data])
    model = CommGenModel(TINY)
    fit_normalizer(model, scenes)
    s1 = {"euler_steps": 1, "guidance_weight": 2.0, "noise_scale": 0.5}

    def losses(**kw):
        batch = scenes.sample(16, torch.Generator().manual_seed(1))
        return compute_losses(model, batch, tiny_config(tmp_path, inference=s1, **kw), torch.Generator().manual_seed(2))

    plain, judged = losses(), losses(clearance_weight=10.0, clearance_margin=1.0)
    assert "clearance" not in plain and judged["clearance"] > 0  # a 1 m margin: the plans come that close
    for term in ("cfm", "ufm", "aux", "intent"):
        assert judged[term].item() == plain[term].item()
    assert judged["total"].item() == pytest.approx(plain["total"].item() + 10.0 * judged["clearance"].item(), rel=1e-5)
    model.zero_grad(set_to_none=True)
    judged["clearance"].backward()
    for part in (model.velocity_field, model.communication):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    silent = losses(clearance_weight=10.0, clearance_margin=1.0, clearance_silent_weight=5.0)
    assert silent["clearance"].item() == judged["clearance"].item() and silent["clearance_silent"] > 0
    assert silent["total"].item() == pytest.approx(judged["total"].item() + 5.0 * silent["clearance_silent"].item(),
                                                   rel=1e-5)
    model.zero_grad(set_to_none=True)
    silent["clearance_silent"].backward()  # the unconditioned field alone: nothing reaches the messages
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.velocity_field.parameters())
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.communication.parameters())
    with pytest.raises(ValueError, match="clearance_weight > 0"):
        tiny_config(tmp_path, clearance_silent_weight=1.0, inference=s1)
    further = losses(clearance_weight=10.0, clearance_margin=1.0, clearance_hold_steps=12)
    assert further["clearance"].item() != judged["clearance"].item()  # the walk goes on past the plan
    for term in ("cfm", "ufm", "aux", "intent"):
        assert further[term].item() == plain[term].item()


def test_the_clearance_look_ahead_holds_the_plans_last_command():
    from commgen_swarm.training.train import hold_last_command

    x = torch.tensor([[1.0, 2.0, 3.0]])
    assert hold_last_command(x, 0) is x
    assert hold_last_command(x, 2).tolist() == [[1.0, 2.0, 3.0, 3.0, 3.0]]


def test_ignore_arrived_in_training_leaves_out_exactly_the_arrived_senders(tmp_path, data):
    """TrainConfig.ignore_arrived: the encoder's comm mask drops every sender whose own d_goal is
    within the tolerance (as the run time reads it from the message), and nobody else."""
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.training.train import SceneTensors, compute_losses, fit_normalizer

    scenes = SceneTensors([data])
    model = CommGenModel(TINY)
    fit_normalizer(model, scenes)
    batch = scenes.sample(16, torch.Generator().manual_seed(1))
    batch["obs"] = batch["obs"].clone()
    batch["obs"][:8, 1, 0] = 0.1  # agent 1 within 0.2 m of its goal in half the scenes
    seen = {}
    encode = model.encode

    def spy(inputs, comm_mask):
        seen["mask"] = comm_mask.clone()
        return encode(inputs, comm_mask)

    model.encode = spy
    compute_losses(model, batch, tiny_config(tmp_path), torch.Generator().manual_seed(2))
    plain = seen["mask"]
    compute_losses(model, batch, tiny_config(tmp_path, ignore_arrived=0.2), torch.Generator().manual_seed(2))
    arrived = batch["obs"][..., 0] <= 0.2                           # [B, N] senders
    assert arrived[:8, 1].all() and arrived.any(dim=1).sum() >= 8
    expected = plain & ~arrived[:, None, :]
    assert torch.equal(seen["mask"], expected) and not torch.equal(expected, plain)


def test_guidance_distillation_matches_the_teachers_guided_decision(tmp_path, data):
    """distill_guidance (beyond the paper): a student equal to its teacher scores the teacher's
    distance between w = 1 and w = 2, the loss's gradient reaches only the student's field, and a
    short run from the teacher brings the student's unguided decision closer to the guided one."""
    from commgen_swarm.model.losses import guidance_distillation_loss, one_step_decision
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.model.policy import save_checkpoint
    from commgen_swarm.training.train import SceneTensors, fit_normalizer

    with pytest.raises(ValueError, match="init_checkpoint"):
        tiny_config(tmp_path, distill_guidance=2.0, inference={"euler_steps": 1, "guidance_weight": 1.0})
    with pytest.raises(ValueError, match="guidance_weight 1"):
        tiny_config(tmp_path, distill_guidance=2.0, init_checkpoint="x",
                    inference={"euler_steps": 1, "guidance_weight": 2.0})
    scenes = SceneTensors([data])
    teacher = CommGenModel(TINY)
    fit_normalizer(teacher, scenes)
    with torch.no_grad():  # a field whose two branches differ, so guidance matters
        teacher.velocity_field.null_embedding.add_(1.0)
    student = CommGenModel(TINY)
    student.load_state_dict(teacher.state_dict())
    g = torch.Generator().manual_seed(0)
    b, n, k = 8, 3, TINY.horizon
    noise = torch.randn(b, n, k, 2, generator=g) * 0.5
    features = torch.randn(b, n, teacher.velocity_field.input.in_features - 2 * k
                           - TINY.tau_embed_dim - TINY.comm_dim, generator=g)
    m_bar = torch.randn(b, n, TINY.comm_dim, generator=g)
    has = torch.rand(b, n, generator=g) > 0.3
    valid = torch.ones(b, n, dtype=torch.bool)
    loss = guidance_distillation_loss(student.velocity_field, teacher.velocity_field, noise, features, m_bar,
                                      has, 2.0, valid)
    with torch.no_grad():
        gap = one_step_decision(teacher.velocity_field, noise, features, m_bar, has, 2.0) - \
            one_step_decision(teacher.velocity_field, noise, features, m_bar, has, 1.0)
    assert loss.item() == pytest.approx(float((gap ** 2).mean()), rel=1e-5) and loss.item() > 0
    assert guidance_distillation_loss(student.velocity_field, teacher.velocity_field, noise, features, m_bar,
                                      has, 1.0, valid).item() == pytest.approx(0.0, abs=1e-12)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in student.velocity_field.parameters())
    assert all(p.grad is None for p in teacher.parameters())

    save_checkpoint(teacher, tmp_path / "teacher")
    config = tiny_config(tmp_path, init_checkpoint=str(tmp_path / "teacher"), distill_guidance=2.0, steps=60,
                         inference={"euler_steps": 1, "guidance_weight": 1.0, "noise_scale": 0.5}, lr=1e-3)
    train(config, data=data, progress=False)
    logs = [r for r in read_metrics(tmp_path / "run") if r["kind"] == "train"]
    assert "loss_distill" in logs[0] and "loss_cfm" not in logs[0]
    assert logs[-1]["loss_distill"] < 0.5 * logs[0]["loss_distill"]
    trained = load_file(str(tmp_path / "run" / "final" / "model.safetensors"))
    for name, value in teacher.state_dict().items():  # only the field moved
        if not name.startswith("velocity_field."):
            assert torch.equal(trained[name], value), name
    meta = json.loads((tmp_path / "run" / "final" / "config.json").read_text())
    assert meta["inference"]["guidance_weight"] == 1.0
    assert meta["training"]["distilled_guidance_weight"] == 2.0


def test_shielded_distillation_targets_take_the_filters_command_and_keep_the_rest():
    """distill_shield: where the filter replaces a plan's first command, the target plan's first
    step is the filter's command and its later heading changes are the plan's; elsewhere the
    plan is unchanged. The option needs distill_guidance."""
    from commgen_swarm.agent_model import AgentLimits
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.shield import ShieldConfig, shield_commands
    from commgen_swarm.training.train import shielded_plans

    with pytest.raises(ValueError, match="distill_guidance"):
        TrainConfig(distill_shield=ShieldConfig())
    model = CommGenModel(TINY)
    with torch.no_grad():
        model.normalizer.action_mean.copy_(torch.tensor([0.8, 0.05]))
        model.normalizer.action_std.copy_(torch.tensor([0.3, 0.4]))
    # [d_goal, phi, v_pref, radius, neighbour p_x, p_y, v_x, v_y] (ego frame, relative velocity)
    obs = torch.tensor([[[6.0, 0.0, 1.0, 0.5, 1.6, 0.0, -1.0, 0.0],     # a neighbour head-on, 0.6 m apart
                         [6.0, 0.3, 1.0, 0.5, -4.0, 3.0, 0.0, 0.0]]])   # one far behind
    pose = torch.tensor([[[0.0, 0.0, 0.0, 1.0, 0.0], [5.0, 5.0, 0.3, 0.9, 0.3]]])
    plans = torch.zeros(1, 2, TINY.horizon, 2)
    plans[..., 1] = torch.linspace(-0.2, 0.3, TINY.horizon)
    shield = ShieldConfig()
    out, replaced = shielded_plans(model, plans, obs, pose, shield)
    assert replaced.tolist() == [[True, False]]
    assert torch.equal(out[0, 1], plans[0, 1])
    first = model.normalizer.denormalize_actions(plans, obs[..., 2], obs[..., 1])
    new = model.normalizer.denormalize_actions(out, obs[..., 2], obs[..., 1])
    expected, _ = shield_commands(obs[0].double().numpy(), first[0, :, 0].double().numpy(),
                                  np.array([1.0, np.hypot(0.9, 0.3)]), AgentLimits(), shield)
    assert new[0, 0, 0].tolist() == pytest.approx(expected[0].tolist(), abs=1e-5)
    assert new[0, 0, 1:, 1].tolist() == pytest.approx(first[0, 0, 1:, 1].tolist(), abs=1e-5)
    assert new[0, 0, 1:, 0].tolist() == pytest.approx(first[0, 0, 1:, 0].tolist(), abs=1e-5)


def test_shielded_distillation_gives_a_silent_mover_room_as_the_run_time_filter_does():
    """distill_shield with the filter's ``messages`` option and ``silent_*`` settings: two agents
    about to pass 1.2 m apart (centres; radii 0.5) at a closing 2 m/s. Heard by each other, the
    default look-ahead (1 s, 5 cm) finds the pass safe; silent (no message places the observed
    neighbour), each gives the other 1.5 s and 0.4 m and turns away, as the run-time filter does
    with the same inputs. Without who-heard-whom the option is refused."""
    from commgen_swarm.agent_model import AgentLimits
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.shield import ShieldConfig, message_obstacles, shield_commands
    from commgen_swarm.training.train import shielded_plans

    model = CommGenModel(TINY)
    with torch.no_grad():
        model.normalizer.action_mean.copy_(torch.tensor([1.0, 0.0]))  # a zero plan: full speed, straight on
        model.normalizer.action_std.copy_(torch.tensor([0.3, 0.4]))
    one = [6.0, 0.0, 1.0, 0.5, 3.0, 1.2, -2.0, 0.0]  # each sees the other 3 m ahead, 1.2 m aside, closing at 2 m/s
    obs = torch.tensor([[one, one]])
    pose = torch.tensor([[[0.0, 0.0, 0.0, 1.0, 0.0], [3.0, 1.2, math.pi, -1.0, 0.0]]])
    plans = torch.zeros(1, 2, TINY.horizon, 2)
    shield = ShieldConfig(messages="senders", silent_horizon_s=1.5, silent_margin=0.4)
    talking = torch.ones(1, 2, 2, dtype=torch.bool)
    _, replaced = shielded_plans(model, plans, obs, pose, shield, talking)
    assert replaced.tolist() == [[False, False]]
    _, replaced = shielded_plans(model, plans, obs, pose, ShieldConfig(), None)  # the observed neighbour only
    assert replaced.tolist() == [[False, False]]
    silent = ~talking
    out, replaced = shielded_plans(model, plans, obs, pose, shield, silent)
    assert replaced.tolist() == [[True, True]]
    inputs = torch.cat([obs, pose], dim=-1)[0].double().numpy()
    others = message_obstacles(inputs, np.broadcast_to(inputs[None], (2, 2, 13)), np.zeros((2, 2), bool), 0, shield)
    expected, _ = shield_commands(obs[0].double().numpy(), np.array([[1.0, 0.0], [1.0, 0.0]]), np.ones(2),
                                  AgentLimits(), shield, others)
    new = model.normalizer.denormalize_actions(out, obs[..., 2], obs[..., 1])[0, :, 0]
    assert new.flatten().tolist() == pytest.approx(expected.flatten().tolist(), abs=1e-5)
    assert abs(new[0, 1].item()) > 0.05  # it turns away
    with pytest.raises(ValueError, match="who heard whom"):
        shielded_plans(model, plans, obs, pose, shield, None)


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parent.parent / "training" / "configs")
                                        .glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_training_config_is_valid(path):
    config = TrainConfig.from_yaml(path)  # extra="forbid": a misspelt key fails here
    assert config.steps > 0 and config.output_dir


def test_the_package_makes_torchs_openmp_threads_yield_soon_and_keeps_a_users_setting():
    """GOMP_SPINCOUNT is read when torch loads its OpenMP runtime: importing the package (which
    does not import torch itself) must set it (1,000 spins: docs/BENCHMARKS.md, a 2-thread step
    beside another busy process), and a value the user set stays."""
    import os
    import subprocess
    import sys

    code = "import sys, os, commgen_swarm; assert 'torch' not in sys.modules; print(os.environ['GOMP_SPINCOUNT'])"
    env = {k: v for k, v in os.environ.items() if k != "GOMP_SPINCOUNT"}
    run = lambda e: subprocess.run([sys.executable, "-c", code], env=e, capture_output=True,  # noqa: E731
                                   text=True, timeout=120)
    out = run(env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1000"
    assert run({**env, "GOMP_SPINCOUNT": "5"}).stdout.strip() == "5"
