"""The radio plane's two ways of receiving (a callback per message, or Zenoh's ring read by the
deciding thread: ``runtime.radio_poll_ms``) hear the same messages, and the outcome tells the
loss model's drops from overload's."""

from __future__ import annotations

import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.world.launcher import Launcher


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


@pytest.mark.parametrize("poll_ms", [None, 2.0])
@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_both_receive_paths_hear_what_the_loss_model_keeps(tmp_path, poll_ms, loss):
    window = 1000.0 if loss == 0.0 else 120.0  # no loss: every tick completes early
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", runtime={"max_steps": 60, "radio_poll_ms": poll_ms},
                     network={"loss": loss, "seed": 3, "comm_window_ms": window})
    out = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch().outcome
    assert out["heard_expected"] == 720 and out["late_actions"] == 0
    losses = out["radio_losses"]
    assert losses["expected"] == 720 and losses["heard"] == out["heard"]
    if loss == 0.0:
        assert out["delivered_fraction"] >= 0.98 and losses["dropped_configured"] == 0
    else:
        assert abs(out["delivered_fraction"] - 0.5) < 0.07  # ~4 sigma at 720 messages
        assert abs(losses["configured_fraction"] - 0.5) < 0.07
    assert losses["overload_fraction"] < 0.02  # four agents on a tick of 100 ms: no overload
    assert child_pids() == []


def test_the_ring_follows_a_radio_range(tmp_path):
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", runtime={"max_steps": 40, "radio_poll_ms": 2.0},
                     network={"radio_range_m": 3.5, "comm_window_ms": 1000.0})
    out = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch().outcome
    assert out["expected_per_tick"] == [6] * 40 and out["heard_per_tick"] == [6] * 40


def test_the_comm_window_leaves_the_hosts_agents_time_to_decide(tmp_path):
    """Realtime: the window closes ``comm_window_ms`` after the observation, or earlier so that
    every agent of the host could still decide before the deadline if all windows closed at once
    (agents on the host / cores x this agent's CPU time per decision)."""
    import os

    import numpy as np

    from commgen_swarm.agents.adapters import EchoAdapter
    from commgen_swarm.agents.agent_process import AgentProcess
    from commgen_swarm.runtime import wire

    n = 32
    spec = make_spec(lanes(n), ["echo"] * n, tmp_path / "run", runtime={"mode": "realtime"})
    assert spec.network.comm_window_ms == 60.0
    agent = AgentProcess(spec, 0, adapter=EchoAdapter(0))
    cores = len(os.sched_getaffinity(0))
    obs = wire.Obs(0, 0, np.zeros(8), True, budget=0.1)
    guard = 0.005 + 0.1 * 0.1
    agent._act_s, agent._act_cpu_s = 0.001, 0.0
    assert agent.window_deadline(obs, 100.0) == pytest.approx(100.06)  # the window itself
    agent._act_cpu_s = 0.003  # a crowd's decisions outlast the rest of the tick: the window gives way
    reserve = n / cores * 0.003
    assert agent.host_decisions_s() == pytest.approx(reserve)
    assert agent.window_deadline(obs, 100.0) == pytest.approx(min(100.06, 100.1 - guard - reserve))
