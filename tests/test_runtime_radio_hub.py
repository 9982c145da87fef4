"""Bundled radio (``runtime.radio_bundle_ms``) through the real runtime: the relay's hub decides
each message and sends each receiver one sample per bundle; runs hear what the loss model kept,
lockstep stays exact, and a peer can neither read nor forge another agent's bundle."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.runtime import wire
from commgen_swarm.world.launcher import Launcher
from test_runtime_access_control import _open

BUNDLE = {"radio_bundle_ms": 2.0}


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_a_bundled_realtime_run_hears_its_peers_through_the_hub(tmp_path):
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", runtime={"mode": "realtime", "max_steps": 40, **BUNDLE})
    o = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch().outcome
    assert o["reason"] == "max_steps" and o["delivered_fraction"] >= 0.9, o["radio_losses"]
    c = o["relay_counters"]
    # every message the hub took was decided for its 3 receivers (the last tick's may come after
    # the world ended; on a loaded machine a few reach the hub after their tick)
    assert c["up_sent"] >= 4 * 38 and c["down_dropped"] == 0
    assert c["down_delivered"] + c["stale"] + c["expired"] == 3 * c["up_sent"]
    assert c["down_delivered"] >= 0.9 * 3 * c["up_sent"]
    refused = {reason for counts in o["rejected_by"]["agents"].values() for reason in counts}
    assert refused <= {"radio:stale"}, o["rejected_by"]  # late under load, never malformed
    assert child_pids() == []


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_bundled_lockstep_hears_exactly_what_the_loss_model_kept(tmp_path, loss):
    """Latency 100 ms against a 40 ms window, as the relay's own test: the hub's tombstones
    complete every tick's window, so lockstep hears exactly the messages the hub kept."""
    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path / "run", runtime={"mode": "lockstep", "max_steps": 30, **BUNDLE},
                     network={"loss": loss, "latency_ms": 100.0, "comm_window_ms": 40.0, "seed": 3})
    o = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch().outcome
    assert o["reason"] == "max_steps" and o["late_actions"] == 0
    assert o["heard"] == o["relay_counters"]["down_delivered"]
    if loss == 0.0:
        assert o["delivered_fraction"] == 1.0 and o["heard_per_tick"] == o["expected_per_tick"]
    else:
        assert 0.3 < o["delivered_fraction"] < 0.7  # 180 messages: ~5 sigma
    assert o["loop_wall_s"] < 30 * 1.0  # no tick waited out the 5 s action deadline
    assert child_pids() == []


def test_bundled_commgen_lockstep_reproduces_the_batched_simulator(tmp_path):
    pytest.importorskip("torch")
    from _commgen_fixtures import tiny_model
    from commgen_swarm.evaluation import rollout
    from commgen_swarm.generators import generate
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.simulator import SimConfig, Simulator

    ckpt = tmp_path / "ckpt"
    SwarmPolicy(tiny_model(0)).save_pretrained(ckpt)
    cases = generate("random", 4, 1, 2)
    spec = make_spec(cases, ["commgen"] * 4, tmp_path / "run", seed=5, checkpoint=ckpt,
                     network={"latency_ms": 30.0}, runtime={"max_steps": 15, **BUNDLE})
    out = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch().outcome
    assert out["delivered_fraction"] == 1.0 and out["late_actions"] == 0, out["heard_per_tick"]
    sim = Simulator(cases, SimConfig())
    positions = [sim.state.position[0].copy()]
    policy = CommgenPolicy(SwarmPolicy.from_pretrained(ckpt), seed=5)
    rollout(sim, {"commgen": policy}, np.array([["commgen"] * 4], dtype=object), max_steps=15,
            after_step=lambda s: positions.append(s.position[0].copy()))
    got = np.load(tmp_path / "run" / "trajectory.npz")["position"]
    np.testing.assert_allclose(got, np.asarray(positions), atol=1e-5)


def _peer(spec) -> int:
    """Agent 1's credential on the radio plane: listen to agent 0's bundles and messages, put
    a bundle on agent 0's key (claiming agent 2: agent 0 would count it, a future tick), and a
    message claiming agent 0 on its own key."""
    import zenoh

    k = wire.Keys(spec.run_id)
    radio = _open(spec.radio_connect[1], spec.credential("agent1"), radio=True)
    got = []
    remote = zenoh.Locality.REMOTE
    for key in (k.radio_in(0), k.radio_in_all, k.radio(0)):
        radio.declare_subscriber(key, lambda s: got.append(str(s.key_expr)), allowed_origin=remote)
    time.sleep(0.5)
    forged = wire.encode_radio(wire.Radio(10**6, 2, np.full(16, 9.0)))
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        radio.put(k.radio_in(0), wire.encode_bundle([forged]))
        radio.put(k.radio(1), wire.encode_radio(wire.Radio(10, 0, np.full(16, 9.0))))  # sender 0 on agent 1's key
        time.sleep(0.05)
    Path(spec.out_dir, "peer.json").write_text(json.dumps(sorted(set(got))))
    radio.close()
    return 0


def test_a_peer_can_neither_read_nor_forge_another_agents_bundles(tmp_path):
    out = tmp_path / "run"
    spec = make_spec(lanes(3, length=3000.0), ["echo"] * 3, out, network={"comm_window_ms": 3000.0},
                     runtime={"mode": "lockstep", "max_steps": 1000, **BUNDLE})
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=120,
                      extra_children=[("peer", _peer)]).launch()
    assert json.loads((out / "peer.json").read_text()) == []  # the rules deliver it nothing
    o = result.outcome
    assert o["reason"] == "max_steps" and o["delivered_fraction"] == 1.0 and o["late_actions"] == 0
    assert o["rejected_total"]["agents"] == 0, o["rejected_by"]  # no forgery reached an agent
    assert o["rejected_by"]["relay"].get("radio:agent", 0) > 0  # the hub turned them away
    assert child_pids() == []
