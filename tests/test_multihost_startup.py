"""A run that leaves agents to other hosts waits for them and names the ones that never came."""

from __future__ import annotations

import json

import pytest

from commgen_swarm.world import launcher

pytestmark = pytest.mark.slow


def test_missing_remote_agents_are_named_with_their_host(tmp_path, capsys):
    from commgen_swarm.runtime.zenoh_config import free_ports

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


def test_join_gives_up_in_one_line_when_no_router_admits_it(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _runtime_helpers import lanes, make_spec

    from commgen_swarm.runtime import multihost, security
    from commgen_swarm.runtime.tls import make_run_tls
    from commgen_swarm.runtime.zenoh_config import free_ports
    from commgen_swarm.world import join

    (port,) = free_ports(1)
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "a").model_copy(update={"agent_hosts": [-1, -1, 0, 0]})
    spec = spec.model_copy(update={"credentials_dir": str(security.make_credentials(tmp_path / "a", 4, 1))})
    _, hosts, ca = make_run_tls(spec.credentials_dir, spec.run_id, "127.0.0.1", 1)
    (path,) = multihost.write_join_files(spec, tmp_path / "a", f"tls/127.0.0.1:{port}", f"tls/127.0.0.1:{port + 1}",
                                         hosts, ca)
    code = join.main([f"tls/127.0.0.1:{port}", "--agents", "2-3", "--credentials", str(path),
                      "--connect-timeout", "2", "--out", str(tmp_path / "b")])
    out = capsys.readouterr().out
    assert code == 2 and f"no session at tls/127.0.0.1:{port} within 2 s" in out
    assert not list((tmp_path / "b" / "logs").glob("agent*.log"))  # no agent was started
