"""End-to-end runs through real Zenoh sessions, the router and the lossy UDP relay."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from world.launcher import Launcher


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_four_agents_through_relay_with_recording(tmp_path):
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", network={"loss": 0.3, "seed": 7},
                     runtime={"max_steps": 60})
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=60).launch()
    assert result.exit_code == 1  # completed; nobody reached a 30 m goal in 6 s
    assert all(rc == 0 for rc in result.children.values()), result.children
    assert child_pids() == []  # nothing left behind
    out = result.outcome
    assert out["reason"] == "max_steps" and out["steps"] == 60 and out["late_actions"] == 0
    # 60 ticks x 12 directed links = 720 messages; loss 0.3 per receiver
    assert out["heard_expected"] == 720
    assert abs(out["delivered_fraction"] - 0.7) < 0.07
    # the recording reads back with the expected entities
    import rerun as rr

    summary = str(rr.chunk.RrdReader(str(tmp_path / "run" / "recording.rrd")).store().summary())
    for entity in ("/world/agents/0", "/world/goals/3", "/world/trails/1", "/world/plans/2",
                   "/world/links", "/metrics/delivered_fraction"):
        assert entity in summary, entity
    traj = np.load(tmp_path / "run" / "trajectory.npz")
    assert traj["position"].shape == (61, 4, 2)


@pytest.mark.parametrize("loss", [0.0, 0.8])
def test_delivered_fraction_tracks_loss(tmp_path, loss):
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", network={"loss": loss, "seed": 3},
                     runtime={"max_steps": 60})
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch()
    out = result.outcome
    assert out["heard_expected"] == 720
    if loss == 0.0:
        assert out["delivered_fraction"] >= 0.98
    else:
        assert abs(out["delivered_fraction"] - (1 - loss)) < 0.06  # ~4 sigma at 720 messages


def test_lockstep_reproduces_batched_simulator(tmp_path):
    pytest.importorskip("gym_collision_avoidance")
    from commgen_swarm.evaluation import rollout
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.cadrl import CADRLPolicy
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy
    from commgen_swarm.simulator import SimConfig, Simulator

    policies = ["cadrl", "cadrl", "noncooperative", "cadrl"]
    cases = generate("random", 4, 1, 1)
    spec = make_spec(cases, policies, tmp_path / "run")
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch()
    assert result.outcome["reason"] == "done"
    sim = Simulator(cases, SimConfig())
    ref = {"position": [sim.state.position[0].copy()], "heading": [sim.state.heading[0].copy()], "action": []}

    def after(state):
        ref["position"].append(state.position[0].copy())
        ref["heading"].append(state.heading[0].copy())
        ref["action"].append(state.last_action[0].copy())

    rollout(sim, {"cadrl": CADRLPolicy(), "noncooperative": NonCooperativePolicy()},
            np.array([policies], dtype=object), after_step=after)
    got = np.load(tmp_path / "run" / "trajectory.npz")
    for key in ("position", "heading", "action"):
        want = np.asarray(ref[key])
        assert got[key].shape == want.shape, key
        np.testing.assert_allclose(got[key], want, rtol=0, atol=1e-9, err_msg=key)
    status = json.loads((tmp_path / "run" / "outcome.json").read_text())["status"]
    assert status == [["active", "arrived", "collided", "timed_out"][s] for s in sim.state.status[0]]
