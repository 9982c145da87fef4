"""The pieces of a run across hosts that need no sockets: the relay's loss decisions, endpoint
and agent-range parsing, the per-run CA, join files, and launch's one-line refusals."""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtensionOID

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runtime_helpers import lanes, make_spec  # noqa: E402

from commgen_swarm.runtime import multihost, security, wire  # noqa: E402
from commgen_swarm.runtime.radio import DELIVER, DROP, EXEMPT, EXPIRED, OUT_OF_RANGE, STALE, LossDecider  # noqa: E402
from commgen_swarm.runtime.config import NetworkSection  # noqa: E402
from commgen_swarm.runtime.tls import RunCA, make_run_tls  # noqa: E402
from commgen_swarm.world import launcher  # noqa: E402


# ------------------------------------------------------------------ loss decisions
def _radio(tick: int, sender: int) -> tuple[int, int]:
    return (tick, sender)


def test_bernoulli_loss_is_p_per_receiver_link():
    d = LossDecider([0, 1, 2], NetworkSection(loss=0.3), seed=7)
    d.set_tick(0, now=0.0)
    for link in range(3):
        verdicts = [d.downlink(link, 200, _radio(0, 9), now=0.0)[0] for _ in range(20_000)]
        assert set(verdicts) == {DELIVER, DROP}
        assert verdicts.count(DROP) / len(verdicts) == pytest.approx(0.3, abs=0.015)


def test_draws_are_seeded_by_agent_not_by_link():
    """A joining host's relay serving agents 2-3 on links 0-1 draws what one relay of all agents
    draws for agents 2 and 3: the loss decisions do not depend on where the agents run."""
    net = NetworkSection(loss=0.5)
    whole, part = LossDecider([0, 1, 2, 3], net, seed=3), LossDecider([2, 3], net, seed=3)
    for d in (whole, part):
        d.set_tick(0, now=0.0)
    for link_whole, link_part in ((2, 0), (3, 1)):
        a = [whole.downlink(link_whole, 200, _radio(0, 0), 0.0)[0] for _ in range(500)]
        b = [part.downlink(link_part, 200, _radio(0, 0), 0.0)[0] for _ in range(500)]
        assert a == b


def test_handshake_exempt_until_armed_and_small_frames_always():
    d = LossDecider([0], NetworkSection(loss=1.0, exempt_below_bytes=100), seed=0)
    assert d.downlink(0, 500, None, now=0.0) == (EXEMPT, 0.0)  # not armed: no radio yet
    d.set_tick(0, now=0.0)
    assert d.downlink(0, 20, None, now=0.0)[0] == EXEMPT  # a keep-alive
    assert d.downlink(0, 500, None, now=0.0)[0] == DROP  # a foreign data datagram meets the model
    assert d.downlink(0, 500, _radio(0, 1), now=0.0)[0] == DROP


def test_stale_expired_out_of_range_blackout_and_latency():
    net = NetworkSection(loss=0.0, latency_ms=30.0, comm_window_ms=40.0, radio_range_m=5.0, blackout=0.5)
    d = LossDecider([0, 1], net, seed=0, horizon=20)
    d.set_tick(3, positions=[[0.0, 0.0], [10.0, 0.0]], now=1.0)
    assert d.downlink(0, 200, _radio(2, 1), now=1.0)[0] == STALE
    assert d.downlink(0, 200, _radio(3, 1), now=1.0)[0] == OUT_OF_RANGE
    d.update({"radio_range_m": None})
    assert d.downlink(0, 200, _radio(3, 1), now=1.0 + 0.066)[0] == EXPIRED  # 40 + 25 ms lifetime
    verdicts = {}
    for t in range(4, 20):
        d.set_tick(t, now=2.0 + t)
        verdicts[t] = d.downlink(0, 200, _radio(t, 1), now=2.0 + t)
    blacked = {t for t, (v, _) in verdicts.items() if v == DROP}
    assert blacked == {t for t in range(4, 20) if t in d.blackout} and blacked
    assert all(delay == pytest.approx(0.03) for v, delay in verdicts.values() if v == DELIVER)


def test_tombstone_runs_never_expire_and_uplink_loss_hits_every_receiver():
    d = LossDecider([0], NetworkSection(comm_window_ms=40.0, uplink_loss=1.0), tombstones=True)
    d.set_tick(0, now=0.0)
    assert d.downlink(0, 200, _radio(0, 1), now=100.0)[0] == DELIVER  # lockstep: no lifetime
    assert d.uplink(0, 200, radio=True, now=0.0) == DROP
    assert d.uplink(0, 20, radio=False, now=0.0) == EXEMPT


def test_a_forged_far_future_state_is_rejected():
    d = LossDecider([0], max_tick=100)
    d.set_tick(5, now=0.0)
    with pytest.raises(wire.WireError):
        d.check_state_tick(5 + 10)
    with pytest.raises(wire.WireError):
        d.check_state_tick(101)


# ------------------------------------------------------------------ endpoints and ranges
def test_listen_endpoints_are_tls_unless_plaintext_is_asked_for_by_name():
    assert multihost.parse_endpoint("tls/10.0.0.1:7447", insecure=False) == ("tls", "10.0.0.1", 7447)
    assert multihost.parse_endpoint("10.0.0.1:7447", insecure=False) == ("tls", "10.0.0.1", 7447)
    assert multihost.parse_endpoint("tcp/10.0.0.1:7447", insecure=True) == ("tcp", "10.0.0.1", 7447)
    for bad, why in (("tcp/10.0.0.1:7447", "--insecure"), ("udp/10.0.0.1:7447", "protocol"),
                     ("tls/10.0.0.1", "HOST:PORT"), ("tls/0.0.0.0:7447", "wildcard"),
                     ("tls/10.0.0.1:65535", "PORT")):
        with pytest.raises(multihost.EndpointError, match=why):
            multihost.parse_endpoint(bad, insecure=False)


def test_agent_ranges():
    assert multihost.parse_agents("8-11,13", 16) == [8, 9, 10, 11, 13]
    assert multihost.format_agents([8, 9, 10, 11, 13]) == "8-11,13"
    assert multihost.agent_hosts(4, [[2, 3]]) == [-1, -1, 0, 0]
    for bad in ("8-", "x", "5-3", "-1"):
        with pytest.raises(multihost.EndpointError):
            multihost.parse_agents(bad, 16)
    with pytest.raises(multihost.EndpointError, match="0-15"):
        multihost.parse_agents("12-16", 16)
    with pytest.raises(multihost.EndpointError, match="two hosts"):
        multihost.agent_hosts(4, [[1, 2], [2, 3]])


# ------------------------------------------------------------------ certificates and join files
def test_run_ca_names_the_listen_address_and_signs_host_certificates(tmp_path):
    files, hosts, ca_pem = make_run_tls(tmp_path, "run-1", "10.0.0.1", 2)
    folder = Path(files.ca).parent
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    assert all(stat.S_IMODE(os.stat(f).st_mode) == 0o600 for f in folder.iterdir())
    assert not any("ca.key" in f.name for f in folder.iterdir())  # nothing can be signed later
    ca = x509.load_pem_x509_certificate(ca_pem)
    router = x509.load_pem_x509_certificate(Path(files.cert).read_bytes())
    sans = router.extensions.get_extension_for_oid(ExtensionOID.SUBJECT_ALTERNATIVE_NAME).value
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["10.0.0.1"]
    for k, issued in enumerate(hosts):
        cert = x509.load_pem_x509_certificate(issued.cert_pem)
        cert.verify_directly_issued_by(ca)
        assert cert.subject.rfc4514_string().startswith(f"CN=host{k}")
    other = x509.load_pem_x509_certificate(RunCA("run-2").cert_pem)
    with pytest.raises(Exception):
        router.verify_directly_issued_by(other)


def test_join_file_holds_only_its_hosts_credentials(tmp_path):
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path).model_copy(update={"agent_hosts": [-1, -1, 0, 0]})
    spec = spec.model_copy(update={"credentials_dir": str(security.make_credentials(tmp_path, 4, 1))})
    _, hosts, ca_pem = make_run_tls(spec.credentials_dir, spec.run_id, "10.0.0.1", 1)
    (path,) = multihost.write_join_files(spec, tmp_path, "tls/10.0.0.1:7447", "tls/10.0.0.1:7448", hosts, ca_pem)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    jf = multihost.JoinFile.model_validate_json(path.read_text())
    assert jf.agents == [2, 3] and sorted(jf.credentials) == ["agent2", "agent3", "radio_h0", "relay_h0"]
    assert jf.credentials["agent2"] == spec.credential("agent2")[1]
    assert jf.run_spec().sensing_connect == ["tls/10.0.0.1:7447"] and jf.run_spec().credentials_dir is None
    with pytest.raises(ValueError):
        multihost.JoinFile.model_validate({**json.loads(path.read_text()), "extra": 1})


def test_remote_hosts_rules_admit_only_their_agents():
    radio = {r["id"]: r for r in security.radio_acl("r", 4, hosts={0: [2, 3]}, agents=[0, 1])["rules"]}
    assert radio["radio_h0:put"]["key_exprs"] == ["commgen/r/radio/2", "commgen/r/radio/3"]
    assert radio["radio_h0:token"]["key_exprs"] == ["commgen/r/alive/radio/2", "commgen/r/alive/radio/3"]
    assert "agent2:put" not in radio  # agent 2's radio session is on host0's radio router
    sensing = {r["id"]: r for r in security.sensing_acl("r", 4, remote_hosts=1)["rules"]}
    assert "relay_h0:put" not in sensing  # a joining host's relay reads the clock; it puts nothing
    assert sensing["relay_h0:queryable"]["key_exprs"] == ["commgen/r/host/0"]


# ------------------------------------------------------------------ launch's one-line refusals
@pytest.mark.parametrize("flags, message", [
    (["--listen", "tcp/10.0.0.1:7447"], "needs --insecure by name"),
    (["--remote-agents", "2-3"], "needs --listen"),
    (["--listen", "tls/127.0.0.1:47447", "--remote-agents", "2-9"], "agents 0-3"),
    (["--listen", "tls/0.0.0.0:7447"], "wildcard"),
    (["--listen", "tls/192.0.2.77:7447"], "not an address of this host"),
])
def test_launch_refuses_bad_multihost_flags_in_one_line(flags, message, tmp_path, capsys):
    code = launcher.main(["scenarios/expert_random_4.yaml", "--out", str(tmp_path / "x"), *flags])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_join_refuses_a_wrong_file_or_agents_in_one_line(tmp_path, capsys):
    from commgen_swarm.world import join

    bad = tmp_path / "host0.json"
    bad.write_text("{}")
    assert join.main(["tls/10.0.0.1:7447", "--agents", "2-3", "--credentials", str(bad)]) == 2
    assert "not a join file" in capsys.readouterr().err
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path, security=False).model_copy(
        update={"agent_hosts": [-1, -1, 0, 0]})
    (path,) = multihost.write_join_files(spec, tmp_path, "tcp/10.0.0.1:7447", "tcp/10.0.0.1:7448", None, None)
    assert join.main(["tcp/10.0.0.1:7447", "--agents", "1-3", "--credentials", str(path)]) == 2
    assert "is for agents 2-3" in capsys.readouterr().err
    assert join.main(["tls/10.0.0.1:7447", "--agents", "2-3", "--credentials", str(path)]) == 2
    assert "--insecure: use tcp/" in capsys.readouterr().err
