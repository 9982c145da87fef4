"""A run that leaves agents to other hosts waits for them and names the ones that never came."""

from __future__ import annotations

import json

import pytest

from world import launcher

pytestmark = pytest.mark.slow


def test_missing_remote_agents_are_named_with_their_host(tmp_path, capsys):
    from commgen_swarm.zenoh_config import free_ports

    (port,) = free_ports(1)
    code = launcher.main(["scenarios/expert_random_4.yaml", "--listen", f"tls/127.0.0.1:{port}",
                          "--remote-agents", "2-3", "--join-timeout", "2", "--no-record",
                          "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert code == 2
    assert "still waiting for agents without a sensing session [2, 3] (host0: 2-3)" in out
    assert "commgen-swarm join tls/127.0.0.1" in out and "--agents 2-3" in out
    outcome = json.loads((tmp_path / "run" / "outcome.json").read_text())
    assert outcome["reason"] == "startup"
    assert outcome["hosts"][:2] == [outcome["hosts"][0]] * 2 and outcome["hosts"][2].startswith("host0")
    assert (tmp_path / "run" / "join" / "host0.json").stat().st_mode & 0o077 == 0
