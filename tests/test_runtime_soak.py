"""95% radio loss for longer than the radio lease (10 s): every radio session stays up and every
agent acts on every tick (the full soak is ``benchmarks/runtime_soak.py``, 120 s by default)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from _runtime_helpers import child_pids

_SOAK = Path(__file__).resolve().parent.parent / "benchmarks" / "runtime_soak.py"


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def _soak_module():
    spec = importlib.util.spec_from_file_location("runtime_soak", _SOAK)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_sessions_survive_95_percent_loss_and_agents_keep_acting(tmp_path):
    s = _soak_module().run_soak(duration_s=10.5, loss=0.95, agents=4, out=tmp_path, seed=1)
    assert s["reason"] == "max_steps" and s["ticks"] == 105
    assert {k: rc for k, rc in s["children"].items() if rc != 0} == {}
    # sessions: every radio session came up and none was lost while its agent ran
    assert s["radio_sessions_up"] == [0, 1, 2, 3]
    assert s["radio_tokens_lost"] == 0 and s["radio_sessions_lost"] == [0, 0, 0, 0]
    # acting: one action per agent per tick (realtime; allow a rare late one on a loaded machine)
    assert s["actions_expected"] == 4 * 105 and s["acted_fraction_min"] >= 0.98
    # the loss really happened: 1260 messages, the relay kept 5% (~4.5 sigma bands); of those, the
    # ones not heard in time were lost to overload (a loaded machine starves the idle-class radio
    # plane first), which the outcome counts apart from the configured loss
    assert 0.02 <= s["relay_delivered_over_sent"] <= 0.09 and s["relay"]["down_sent"] >= 1200
    losses = s["radio_losses"]
    assert 0.91 <= losses["configured_fraction"] <= 0.98
    assert s["delivered_fraction"] <= 0.09
    assert 0.02 <= s["delivered_fraction"] + losses["overload_fraction"]
    assert s["relay"]["exempt"] > 0  # keep-alives and other Zenoh frames passed the relay
    assert child_pids() == []


def test_sessions_survive_total_loss_with_sparse_traffic(tmp_path):
    """2 agents, loss 1.0: nothing of the data reaches anyone, and Zenoh sends no keep-alive on a
    link busy with (dropped) data -- the relay's stand-in keep-alives keep both radio sessions up
    past the lease (without them both were lost within 25 s)."""
    s = _soak_module().run_soak(duration_s=12.0, loss=1.0, agents=2, out=tmp_path, seed=2)
    assert s["ticks"] == 120 and s["radio_sessions_up"] == [0, 1]
    assert s["radio_tokens_lost"] == 0 and s["radio_sessions_lost"] == [0, 0]
    assert s["heard"] == 0 and s["relay"]["down_delivered"] == 0
    assert s["relay"]["up_sent"] >= 2 * 120 - 4  # both kept publishing every tick (the last
    # counters the monitor saw may predate the last tick)
    assert s["acted_fraction_min"] >= 0.98
