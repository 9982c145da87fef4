"""Authenticated roles and access control (on by default): the attacks of issue 15 against a live
run, from an unauthenticated client and from a process holding another agent's credential."""

from __future__ import annotations

import json
import os
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.runtime import security, wire
from commgen_swarm.world.launcher import Launcher


def _open(connect, credential=None, radio=False, timeout_ms=3000):
    """A client session that gives up after ``timeout_ms`` (raises) instead of retrying forever."""
    import zenoh

    from commgen_swarm.runtime.zenoh_config import _set, session_config

    conf = session_config(connect=connect, credential=credential, radio=radio)
    _set(conf, "connect/timeout_ms", timeout_ms)
    _set(conf, "connect/exit_on_failure", True)
    return zenoh.open(conf)


def _attacks(spec) -> int:
    """Every attack of the table that a credential could hide: run as an extra child of the
    launch; what it saw goes to attacks.json in the run folder."""
    k, n = wire.Keys(spec.run_id), spec.n
    report = {"refused": {}, "received": []}
    # no credential, a wrong password, another run's user name: refused on every entry point
    entries = {"sensing": spec.sensing_connect, "relay_port": spec.radio_connect[0]}

    def refused(name, cred, entry, connect):
        try:
            _open(connect, cred, radio=entry != "sensing", timeout_ms=2000).close()
            report["refused"][f"{name}@{entry}"] = False
        except Exception:  # zenoh.ZError: the router closed the session
            report["refused"][f"{name}@{entry}"] = True

    import threading

    tries = [threading.Thread(target=refused, args=(name, cred, entry, connect))
             for name, cred in [("none", None), ("wrong_password", ("agent0", "not-it")),
                                ("unknown_user", ("intruder", "x"))]
             for entry, connect in entries.items()]
    for t in tries:
        t.start()
    for t in tries:
        t.join()
    # agent 1's credential: read everything, forge agent 0 and the world, change the radio
    mine = spec.credential("agent1")
    ses = _open(spec.sensing_connect, mine)
    radio = _open(spec.radio_connect[1], mine, radio=True)
    got = report["received"]
    import zenoh

    remote = zenoh.Locality.REMOTE  # not its own forgeries, delivered inside its own session
    for key in ("commgen/**", k.obs(0), k.act_all, k.state, k.telemetry_all):
        ses.declare_subscriber(key, lambda s: got.append(str(s.key_expr)), allowed_origin=remote)
    radio.declare_subscriber(k.radio(0), lambda s: got.append("radio:" + str(s.key_expr)), allowed_origin=remote)
    time.sleep(0.5)
    z2, z = np.zeros((n, 2)), np.zeros(n)
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        for tick in range(0, 60):
            ses.put(k.act(0), wire.encode_act(wire.Act(tick, 0, np.array([3.0, 0.5]))))
        ses.put(k.end, wire.encode_end(1, "forged"))
        ses.put(k.radio_control, wire.encode_radio_control({"loss": 1.0}))
        ses.put(k.state, wire.encode_state(wire.State(10**6, 1.0, z2, z, z2, z2, z + 0.3, z + 1,
                                                      np.zeros(n, np.int8), z2, [True] * n)))
        ses.put(k.obs(0), wire.encode_obs(wire.Obs(10**5, 0, np.zeros(8), True)))
        ses.put(k.telemetry(0), wire.encode_telemetry(wire.Telemetry(10**5, 0, np.zeros((0, 2)), [1])))
        radio.put(k.radio(0), wire.encode_radio(wire.Radio(10**5, 0, np.ones(16))))
        token = ses.liveliness().declare_token(k.alive("world", 0))  # the world's token, gone at once
        token.undeclare()
        time.sleep(0.1)
    report["received"] = sorted(set(got))
    Path(spec.out_dir, "attacks.json").write_text(json.dumps(report))
    radio.close()
    ses.close()
    return 0


def test_credentials_are_per_run_and_private(tmp_path):
    folder = security.make_credentials(tmp_path, 3)
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    for f in folder.iterdir():
        assert stat.S_IMODE(os.stat(f).st_mode) == 0o600, f
    names = security.process_names(3)
    users = [line.split(":")[0] for line in (folder / security.DICTIONARY_FILE).read_text().splitlines()]
    assert users == names
    first = security.load_credential(folder, "agent1")
    again = security.load_credential(security.make_credentials(tmp_path / "other", 3), "agent1")
    assert first[0] == again[0] == "agent1" and first[1] != again[1]


def test_agent_rules_cover_only_its_own_keys():
    acl = security.sensing_acl("r", 3)
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["agent1:put"]["key_exprs"] == ["commgen/r/act/1", "commgen/r/telemetry/1"]
    assert rules["agent1:subscribe"]["key_exprs"] == ["commgen/r/obs/1", "commgen/r/world/end", "commgen/r/world/rejoin"]
    assert rules["operator:put"]["key_exprs"] == ["commgen/r/ctrl/radio"]
    assert [r for r in acl["rules"] if "commgen/r/ctrl/radio" in r["key_exprs"] and "put" in r["messages"]
            and r["flows"] == ["ingress"]] == [rules["operator:put"]]
    assert acl["default_permission"] == "deny"
    radio = {r["id"]: r for r in security.radio_acl("r", 3)["rules"]}
    assert radio["agent2:put"]["key_exprs"] == ["commgen/r/radio/2"]


def test_attacks_with_and_without_credentials_change_nothing(tmp_path):
    out = tmp_path / "run"
    spec = make_spec(lanes(3, length=3000.0), ["echo"] * 3, out, network={"comm_window_ms": 3000.0},
                     runtime={"mode": "lockstep", "max_steps": 1000})
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=120,
                      extra_children=[("attacker", _attacks)]).launch()
    report = json.loads((out / "attacks.json").read_text())
    assert report["refused"] and all(report["refused"].values()), report["refused"]
    # agent 1's credential reads nothing it may not (the radio it may: every agent hears every agent)
    assert set(report["received"]) <= {f"radio:commgen/{spec.run_id}/radio/0"}, report["received"]
    o = result.outcome
    assert all(rc == 0 for name, rc in result.children.items() if name != "attacker"), result.children
    assert o["reason"] == "max_steps" and o["steps"] == 1000 and o["late_actions"] == 0
    assert o["delivered_fraction"] == 1.0  # the forged {"loss": 1} never reached the relay
    # none of the forgeries even reached a receiver to be rejected there (the relay only turned
    # away refused clients' retries once agent 0's link had its CLIENTS_PER_LINK upstream sockets)
    totals = o["rejected_total"]
    assert (totals["world"], totals["agents"], totals["recorder"]) == (0, 0, 0), o["rejected_by"]
    assert set(o["rejected_by"]["relay"]) <= {"datagram:full", "sockets_reaped"}, o["rejected_by"]["relay"]
    traj = np.load(out / "trajectory.npz")
    np.testing.assert_allclose(traj["position"][-1, :, 0], 100.0, atol=1e-6)  # agent 0 too: 1 m/s, straight
    np.testing.assert_allclose(traj["position"][:, :, 1], np.broadcast_to(traj["position"][0, :, 1], (1001, 3)))
    assert child_pids() == []


def _operator(spec) -> int:
    """The operator's credential changes the radio model; the relay applies it."""
    k = wire.Keys(spec.run_id)
    ses = _open(spec.sensing_connect, spec.credential(security.OPERATOR))
    settings = []
    ses.declare_subscriber(k.radio_stats, lambda s: settings.append(
        wire.decode_link_stats(s.payload.to_bytes(), spec.n).settings["loss"]))
    time.sleep(1.0)
    ses.put(k.radio_control, wire.encode_radio_control({"loss": 0.5}))
    time.sleep(1.0)
    Path(spec.out_dir, "operator.json").write_text(json.dumps(settings))
    ses.close()
    return 0


def test_the_operator_credential_may_change_the_radio_model(tmp_path):
    out = tmp_path / "run"
    spec = make_spec(lanes(2), ["echo"] * 2, out, runtime={"mode": "realtime", "max_steps": 40})
    Launcher(spec, record=False, quiet=True, wall_timeout_s=90, extra_children=[("operator", _operator)]).launch()
    seen = json.loads((out / "operator.json").read_text())
    assert seen and seen[0] == 0.0 and seen[-1] == 0.5


def test_a_run_launched_insecure_admits_a_plain_client(tmp_path):
    """The debugging switch: no credentials, no rules (docs/SECURITY.md)."""
    out = tmp_path / "run"
    spec = make_spec(lanes(2), ["echo"] * 2, out, runtime={"mode": "realtime", "max_steps": 20}, security=False)

    def plain(spec) -> int:
        _open(spec.sensing_connect).close()
        Path(spec.out_dir, "plain.ok").write_text("")
        return 0

    Launcher(spec, record=False, quiet=True, wall_timeout_s=60, extra_children=[("plain", plain)]).launch()
    assert (out / "plain.ok").exists() and not (out / "credentials").exists()
