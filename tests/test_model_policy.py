import math

import numpy as np
import pytest
import torch

from _commgen_fixtures import TINY, random_observations, tiny_model
from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.model.config import InferenceConfig, ModelConfig
from commgen_swarm.model.policy import SwarmPolicy


def make_policy(**inference):
    return SwarmPolicy(tiny_model(), InferenceConfig(**inference))


def test_the_package_imports_torch_only_when_the_policy_is_asked_for():
    import subprocess
    import sys

    code = ("import sys, commgen_swarm; assert 'torch' not in sys.modules; "
            "p = commgen_swarm.SwarmPolicy; assert 'torch' in sys.modules and p.__name__ == 'SwarmPolicy'")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


@pytest.mark.parametrize("n", [1, 2, 5])
def test_actions_within_limits_for_any_n(n):
    limits = AgentLimits(max_heading_change=math.pi / 6)
    policy = SwarmPolicy(tiny_model(), limits=limits)
    policy.reset(n, seed=0)
    obs = random_observations(np.random.default_rng(n), 1, n)[0]
    for _ in range(3):
        a = policy.act(obs)
        assert a.shape == (n, 2)
        assert np.all(a[:, 0] >= 0) and np.all(a[:, 0] <= obs[:, 2] + 1e-9)
        assert np.all(np.abs(a[:, 1]) <= math.pi / 6 + 1e-9)


def test_seeded_and_save_load_round_trip(tmp_path):
    policy = make_policy(guidance_weight=1.5, euler_steps=4)
    policy.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["config.json", "model.safetensors"]
    loaded = SwarmPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.guidance_weight == 1.5 and loaded.euler_steps == 4
    rng = np.random.default_rng(0)
    obs = random_observations(rng, 1, 4)[0]
    policy.reset(4, seed=3)
    loaded.reset(4, seed=3)
    for t in range(4):
        mask = rng.uniform(size=(4, 4)) > 0.3
        np.testing.assert_array_equal(policy.act(obs, mask), loaded.act(obs, mask))
    other = SwarmPolicy.from_pretrained(tmp_path / "ckpt", guidance_weight=0.0)
    assert other.guidance_weight == 0.0


@pytest.mark.parametrize("w, noise_scale, shield, extra", [
    (1.0, 1.0, None, {}), (0.5, 1.0, None, {}), (1.0, 0.5, None, {}),
    (1.0, 1.0, {"horizon_s": 4.0, "margin": 0.5}, {}),
    (2.0, 1.0, None, {"message_hold": 2}),                      # held messages stand in for lost ones
    (2.0, 1.0, None, {"warm_start_tau": 0.5}), (1.0, 1.0, None, {"warm_start": False}),
    (1.0, 1.0, None, {"rereference_plans": True}),
    (2.0, 1.0, None, {"euler_steps": 1, "message_hold": 20}),   # the shipped settings, network alone
    (2.0, 1.0, {}, {"euler_steps": 1, "message_hold": 20}),     # and behind the filter (its defaults)
])
def test_per_agent_form_equals_swarm_form(w, noise_scale, shield, extra):
    extra = {"euler_steps": 5, **extra}
    policy = make_policy(guidance_weight=w, noise_scale=noise_scale, shield=shield, **extra)
    n, seed = 4, 11
    rng = np.random.default_rng(1)
    policy.reset(n, seed=seed)
    controllers = [policy.agent_controller(i, seed) for i in range(n)]
    for t in range(7):
        obs = random_observations(rng, 1, n)[0]
        mask = rng.uniform(size=(n, n)) > 0.4
        if t in (2, 3):
            mask[:] = False  # dropout steps: nobody hears anybody
        swarm = policy.act(obs, mask)
        messages = np.stack([c.message(o) for c, o in zip(controllers, obs)])
        assert messages.dtype == np.float32 and messages.shape == (n, policy.message_dim)
        per_agent = []
        for i, c in enumerate(controllers):
            senders = [j for j in range(n) if j != i and mask[i, j]]
            per_agent.append(c.act(obs[i], messages[senders], senders=senders))
        per_agent = np.stack(per_agent)
        np.testing.assert_allclose(per_agent, swarm, atol=1e-5, rtol=1e-5)
        np.testing.assert_allclose(controllers[0].plan, policy.current_plans()[0, 0], atol=1e-5)
    if shield is not None:  # the comparison covered replaced commands, in both forms alike
        assert policy.shield_interventions > 0
        assert sum(c.shield_interventions for c in controllers) == policy.shield_interventions
    controllers[0].reset()
    assert np.all(controllers[0].plan == 0)


def test_noise_scale_is_the_sampling_temperature():
    """noise_scale 0: the plan no longer depends on the noise seed; 1 (default) it does."""
    rng = np.random.default_rng(3)
    obs = random_observations(rng, 1, 4)[0]
    for scale, same in ((0.0, True), (1.0, False)):
        policy = make_policy(euler_steps=2, noise_scale=scale)
        actions = []
        for seed in (0, 1):
            policy.reset(4, seed=seed)
            actions.append(policy.act(obs))
        assert np.allclose(actions[0], actions[1]) == same
    with pytest.raises(ValueError):
        InferenceConfig(noise_scale=-0.1)


def test_batched_form_equals_swarm_form_per_episode():
    policy = make_policy()
    rng = np.random.default_rng(2)
    obs = random_observations(rng, 3, 4)
    policy.reset(4, seed=5, batch_size=3)
    batched = policy.act_batch(obs)
    single = SwarmPolicy(policy.model, policy.inference)
    for e in range(3):
        single._seed = 0
        ctrl = [policy.agent_controller(i, 5, episode=e) for i in range(4)]
        msgs = np.stack([c.message(o) for c, o in zip(ctrl, obs[e])])
        out = np.stack([c.act(obs[e, i], np.delete(msgs, i, axis=0)) for i, c in enumerate(ctrl)])
        np.testing.assert_allclose(out, batched[e], atol=1e-5)


def test_inactive_agents_get_zeros_and_keep_their_plan():
    policy = make_policy()
    obs = random_observations(np.random.default_rng(3), 1, 3)[0]
    policy.reset(3, seed=0)
    policy.act(obs)
    before = policy.current_plans()[0, 1].copy()
    a = policy.act(obs, active=np.array([True, False, True]))
    assert np.all(a[1] == 0)
    np.testing.assert_array_equal(policy.current_plans()[0, 1], before)


def test_no_messages_without_refinement_executes_the_shifted_plan():
    policy = make_policy(refine_without_messages=False)
    obs = random_observations(np.random.default_rng(4), 1, 3)[0]
    policy.reset(3, seed=0)
    policy.act(obs)
    plan = policy.current_plans()[0]
    silent = np.zeros((3, 3), dtype=bool)
    a = policy.act(obs, silent)
    # plans are headings from the goal direction: with the same observation the second command
    # turns by the plan's first two heading changes together
    shifted = np.stack([plan[:, 1, 0], plan[:, 0, 1] + plan[:, 1, 1]], axis=-1)
    expected = AgentLimits().clip(shifted, obs[:, 2])
    np.testing.assert_allclose(a, expected, atol=1e-6)
    # with refinement (default) the silent step still changes the plan
    refined = make_policy()
    refined.reset(3, seed=0)
    refined.act(obs)
    assert not np.allclose(refined.act(obs, silent), expected, atol=1e-4)


def test_rereferenced_shift_keeps_the_plans_turns_relative_to_the_current_heading():
    """Re-referenced (``rereference_plans``), the shifted plan's first command turns by the old
    plan's second heading change whatever the current heading; unreferenced it depends on it."""
    from commgen_swarm.model.fast import shift_plans

    policy = make_policy()
    net = policy.fast_network()
    rng = np.random.default_rng(5)
    previous = rng.normal(size=(6, policy.horizon, 2)).astype(np.float32)
    ref_old = np.stack([np.ones(6), rng.uniform(-1, 1, 6)], -1)          # (v_pref, phi) at planning
    old_units = net.plans_in_units(previous, ref_old)
    for phi_now in (rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)):
        ref_now = np.stack([np.ones(6), phi_now], -1)
        moved = net.plans_in_units(shift_plans(net, previous, phi_now), ref_now)
        np.testing.assert_allclose(moved[:, :-1], old_units[:, 1:], atol=1e-5)
    plain = net.plans_in_units(shift_plans(net, previous), ref_now)
    assert not np.allclose(plain[:, 0, 1], old_units[:, 1, 1], atol=1e-3)


def test_harness_policy_runs_with_dropout_and_link_loss():
    from commgen_swarm.evaluation import assignment_array, rollout
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.simulator import Simulator

    cases = generate("random", 3, 2, seed=0)
    names = assignment_array(["commgen", "commgen", "noncooperative"], 2, 3)
    for dropout, loss in ((0.0, 0.0), (0.5, 0.2), (1.0, 0.0)):
        policy = CommgenPolicy(make_policy(), dropout=dropout, link_loss=loss, seed=1)
        sim = Simulator(cases)
        assert rollout(sim, {"commgen": policy, "noncooperative": _noncoop()}, names, max_steps=15) == 15
        assert np.all(np.isfinite(sim.state.position))
        silent_fraction = policy._silent.sum(axis=1) / policy._episode_steps
        assert np.all(np.abs(silent_fraction - dropout) < 0.02)


def _noncoop():
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy

    return NonCooperativePolicy()


def test_comm_mask_of_harness_policy():
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.simulator import Simulator

    sim = Simulator(generate("random", 4, 2, seed=0))
    controlled = np.array([[True, True, False, True]] * 2)
    policy = CommgenPolicy(make_policy(), dropout=0.0, seed=0)
    policy.reset(sim.state, controlled, sim.config)
    mask = policy.comm_mask(sim.state, controlled)
    assert mask.shape == (2, 4, 4)
    assert not mask[:, :, 2].any() and mask[:, :, [0, 1, 3]].all()  # non-controlled agents send nothing
    silent = CommgenPolicy(make_policy(), dropout=1.0, seed=0)
    silent.reset(sim.state, controlled, sim.config)
    assert not silent.comm_mask(sim.state, controlled).any()


def test_shipped_checkpoint_loads_and_acts():
    from commgen_swarm.resources import shipped_checkpoint

    policy = SwarmPolicy.from_pretrained(shipped_checkpoint())
    obs = random_observations(np.random.default_rng(0), 1, 6)[0]
    pose = np.random.default_rng(1).uniform(-3, 3, (6, 5))
    policy.reset(6, seed=0)
    if policy.input_dim > 8:  # the shipped default's messages carry the pose: asked for in one line
        with pytest.raises(ValueError, match="pass pose="):
            policy.act(obs)
    a = policy.act(obs, pose=pose if policy.input_dim > 8 else None)
    assert a.shape == (6, 2) and np.all(np.isfinite(a))
    assert np.all(a[:, 0] >= 0) and np.all(a[:, 0] <= obs[:, 2] + 1e-9)
    local = SwarmPolicy.from_pretrained(shipped_checkpoint("commgen-local"))  # observations only
    local.reset(6, seed=0)
    assert local.input_dim == 8 and np.all(np.isfinite(local.act(obs)))
    with pytest.raises(ValueError, match="does not use"):
        local.act(obs, pose=pose)


def test_agent_controllers_share_one_numpy_network_until_the_weights_change():
    """One copy of the NumPy weights per policy (per process tree, when built before the fork),
    rebuilt when training or loading changes the torch weights."""
    policy = make_policy()
    first, second = policy.agent_controller(0), policy.agent_controller(1)
    assert first._net is second._net is policy.fast_network()
    obs = random_observations(np.random.default_rng(0), 1, 1)[0, 0]
    before = first.message(obs)
    with torch.no_grad():
        for p in policy.model.communication.message_encoder.parameters():
            p.add_(0.5)
    later = policy.agent_controller(2)
    assert later._net is not first._net
    assert not np.allclose(later.message(obs), before)


def test_raw_action_space_executes_the_plans_first_command_in_both_forms():
    """The paper's action space: the plan's first entry is the command (up to the limits), and
    the per-agent form still equals the swarm form through the warm start."""
    from _commgen_fixtures import TINY

    model = tiny_model(config=TINY.model_copy(update={"action_space": "raw"}))
    with torch.no_grad():  # what fitting the raw space leaves
        model.normalizer.action_mean.zero_()
        model.normalizer.action_std.fill_(1.0)
    policy = SwarmPolicy(model, InferenceConfig(euler_steps=5, guidance_weight=2.0))
    n, rng = 4, np.random.default_rng(4)
    policy.reset(n, seed=2)
    controllers = [policy.agent_controller(i, 2) for i in range(n)]
    for _ in range(4):
        obs = random_observations(rng, 1, n)[0]
        swarm = policy.act(obs)
        first = policy.current_plans()[0, :, 0]                      # [N, 2] in units: the raw plan itself
        np.testing.assert_allclose(policy.limits.clip(first, obs[:, 2]), swarm, atol=1e-6)
        messages = np.stack([c.message(o) for c, o in zip(controllers, obs)])
        per_agent = np.stack([c.act(obs[i], np.delete(messages, i, axis=0), senders=[j for j in range(n) if j != i])
                              for i, c in enumerate(controllers)])
        np.testing.assert_allclose(per_agent, swarm, atol=1e-5, rtol=1e-5)


def test_ignore_arrived_leaves_out_the_messages_of_arrived_senders_in_both_forms():
    """``ignore_arrived``: a sender whose own observation (carried in its message) puts it within
    the tolerance of its goal is not heard, exactly as if the link had dropped it, in the swarm
    and the per-agent form alike (with held messages: its message from before it arrived is held)."""
    n, seed = 4, 5
    rng = np.random.default_rng(2)
    policy = make_policy(euler_steps=1, guidance_weight=2.0, message_hold=3, ignore_arrived=0.2)
    masked = make_policy(euler_steps=1, guidance_weight=2.0, message_hold=3)
    hears_all = make_policy(euler_steps=1, guidance_weight=2.0, message_hold=3)
    for p in (policy, masked, hears_all):
        p.reset(n, seed=seed)
    controllers = [policy.agent_controller(i, seed) for i in range(n)]
    differs = []
    for t in range(6):
        obs = random_observations(rng, 1, n)[0]
        if t >= 2:
            obs[1, 0] = 0.15  # agent 1 has arrived (within 0.2 m of its goal) from step 2 on
        mask = ~np.eye(n, dtype=bool)
        swarm = policy.act(obs, mask)
        np.testing.assert_array_equal(swarm, masked.act(obs, mask & (obs[:, 0] > 0.2)[None, :]))
        messages = np.stack([c.message(o) for c, o in zip(controllers, obs)])
        per_agent = []
        for i, c in enumerate(controllers):
            senders = [j for j in range(n) if j != i]
            per_agent.append(c.act(obs[i], messages[senders], senders=senders))
        np.testing.assert_allclose(np.stack(per_agent), swarm, atol=1e-5, rtol=1e-5)
        differs.append(not np.array_equal(swarm, hears_all.act(obs, mask)))
    assert differs[:2] == [False, False] and any(differs[2:])  # the same until agent 1 arrives
    no_pair = ModelConfig(**{**TINY.model_dump(), "pair_geometry": False, "message_pose": False})
    with pytest.raises(ValueError, match="pair_geometry"):
        SwarmPolicy(tiny_model(config=no_pair), InferenceConfig(ignore_arrived=0.2))
