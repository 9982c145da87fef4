"""The learned policy through the runtime: with no loss, commgen agents in lockstep match the
batched simulator's CommgenPolicy (mask model with nothing masked)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from _commgen_fixtures import tiny_model  # noqa: E402
from _runtime_helpers import child_pids, make_spec  # noqa: E402
from commgen_swarm.world.launcher import Launcher  # noqa: E402


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


@pytest.mark.parametrize("message_pose", [False, True])
def test_commgen_lockstep_matches_batched_mask_model(tmp_path, message_pose):
    """With ``message_pose`` the world's observation carries each talker's own pose and the
    messages carry it on: the same trajectory as the harness, which appends the pose itself."""
    from _commgen_fixtures import TINY
    from commgen_swarm.evaluation import rollout
    from commgen_swarm.generators import generate
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.simulator import SimConfig, Simulator

    ckpt = tmp_path / "ckpt"
    SwarmPolicy(tiny_model(0, TINY.model_copy(update={"message_pose": message_pose}))).save_pretrained(ckpt)
    cases = generate("random", 4, 1, 2)
    spec = make_spec(cases, ["commgen"] * 4, tmp_path / "run", seed=5,
                     # a long comm window costs nothing without loss (an agent acts once every peer is
                     # heard) and keeps a stalled process on a busy machine from missing a message
                     network={"comm_window_ms": 3000.0}, runtime={"max_steps": 25}, checkpoint=ckpt)
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch()
    assert all(rc == 0 for rc in result.children.values()), result.children
    assert child_pids() == []
    out = result.outcome
    assert out["delivered_fraction"] == 1.0 and out["late_actions"] == 0, out["heard_per_tick"]

    sim = Simulator(cases, SimConfig())
    positions = [sim.state.position[0].copy()]
    policy = CommgenPolicy(SwarmPolicy.from_pretrained(ckpt), seed=5)
    rollout(sim, {"commgen": policy}, np.array([["commgen"] * 4], dtype=object), max_steps=25,
            after_step=lambda s: positions.append(s.position[0].copy()))
    got = np.load(tmp_path / "run" / "trajectory.npz")["position"]
    want = np.asarray(positions)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.mark.parametrize("dropout,seed", [(0.3, 5), (0.5, 11), (0.05, 2)])
def test_blackout_schedule_is_the_mask_models(dropout, seed):
    """The runtime's blackout ticks are exactly the timesteps CommgenPolicy(dropout=d, seed=s)
    silences in its first episode: same T, same round(d * T), same draws."""
    from commgen_swarm.generators import generate
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.runtime.config import blackout_schedule
    from commgen_swarm.simulator import SimConfig, Simulator

    cases = generate("random", 4, 1, seed)
    spec = make_spec(cases, ["echo"] * 4, "unused", network={"blackout": dropout, "blackout_seed": seed})
    sim = Simulator(cases, SimConfig())
    policy = CommgenPolicy(SwarmPolicy(tiny_model(0)), dropout=dropout, seed=seed)
    policy.reset(sim.state, np.ones((1, 4), dtype=bool), sim.config)
    horizon = spec.horizon()
    assert int(policy._episode_steps[0]) == horizon
    want = set(np.flatnonzero(policy._silent[0, :horizon]).tolist())
    assert spec.blackout_ticks() == want == blackout_schedule(seed, dropout, horizon)
    assert len(want) == int(round(dropout * horizon))


def test_runtime_commgen_agent_uses_the_runs_command_limits(tmp_path):
    """The runtime's controller clips (and its safety filter searches) within the scenario's limits,
    as the batched harness does."""
    import math

    from _runtime_helpers import lanes
    from commgen_swarm.agents.adapters import make_adapter
    from commgen_swarm.agent_model import AgentLimits
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.runtime.config import RunSpec
    from commgen_swarm.simulator import SimConfig

    SwarmPolicy(tiny_model(0)).save_pretrained(tmp_path / "ckpt")
    limits = AgentLimits(max_heading_change=math.pi / 6)
    spec = RunSpec.from_parts(lanes(2), SimConfig(limits=limits), ["commgen", "commgen"], run_id="lim",
                              out_dir=str(tmp_path), checkpoint=str(tmp_path / "ckpt"))
    adapter = make_adapter("commgen", 0, spec)
    assert adapter.ctrl.policy.limits == limits
