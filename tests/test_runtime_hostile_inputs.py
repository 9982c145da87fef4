"""Hostile bytes on every input path (issue 15, part "every input path survives hostile bytes"):
the receivers' own checks, without Zenoh, then the attacks against a live run."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.agents.adapters import EchoAdapter
from commgen_swarm.agents.agent_process import AgentProcess
from commgen_swarm.runtime import wire
from commgen_swarm.runtime.radio import CLIENTS_PER_LINK, Relay
from commgen_swarm.world.launcher import Launcher
from commgen_swarm.world.world_process import TELEMETRY_KEEP_TICKS, WorldProcess


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    """What a Zenoh callback gets: a key and a payload."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(data)


def _report(keys, tick: int, agent: int, heard) -> _Sample:
    return _Sample(keys.telemetry(agent), wire.encode_telemetry(wire.Telemetry(tick, agent, np.zeros((0, 2)), list(heard))))


def _world(tmp_path, n: int = 3) -> WorldProcess:
    world = WorldProcess(make_spec(lanes(n), ["echo"] * n, tmp_path))
    world.alive[:] = True
    return world


def test_world_takes_one_report_per_agent_and_tick_and_counts_only_expected_peers(tmp_path):
    world = _world(tmp_path)
    k = world.keys
    hears = ~np.eye(3, dtype=bool)
    world.tick = 5
    world._remember_tick(5, hears)
    world.expected_by_tick[5] = int(hears.sum())
    world._telemetry.extend([_report(k, 5, 0, [1, 2])] * 300)  # one real report and 299 copies
    world._telemetry.extend([_report(k, 5, 1, [0, 0, 1])])  # itself and a repeat: counted once each
    world._telemetry.extend([_report(k, 6, 2, [0, 1]), _report(k, 4, 2, [0, 1])])  # future; unknown tick
    world._telemetry.append(_Sample(f"{k.prefix}/telemetry/²", b"\x00"))  # the Unicode digit
    world._read_telemetry()
    assert world.heard_by_tick[5] == 3 and world.heard_total == 3
    rej = world.rejected.as_dict()
    assert rej == {"telemetry:duplicate": 299, "telemetry:future": 1, "telemetry:stale": 1, "telemetry:agent": 1}
    # the live series: tick 5 is published only once agent 2's report is in too
    assert world._live_delivered() == (-1.0, None)
    world._telemetry.append(_report(k, 5, 2, [0, 1]))
    world._read_telemetry()
    assert world._live_delivered() == (pytest.approx(5 / 6), 5)  # agent 1 heard only agent 0
    assert world._live_delivered() == (-1.0, None)  # once


def test_world_forgets_old_ticks_and_a_dead_agent_owes_no_report(tmp_path):
    world = _world(tmp_path)
    k = world.keys
    hears = ~np.eye(3, dtype=bool)
    for t in range(TELEMETRY_KEEP_TICKS + 3):
        world.tick = t
        world._remember_tick(t, hears)
        world.expected_by_tick[t] = 6
    world._telemetry.append(_report(k, 0, 0, [1, 2]))
    world._read_telemetry()
    assert world.rejected.as_dict() == {"telemetry:stale": 1}
    t = world.tick
    world._telemetry.extend([_report(k, t, 0, [1, 2]), _report(k, t, 1, [0, 2])])
    world._read_telemetry()
    world.alive[2] = False  # agent 2 died before reporting: the tick is complete without it
    frac, tick = world._live_delivered()
    assert tick == t and frac == pytest.approx(4 / 6)


def test_agent_rejects_a_far_future_observation_and_takes_the_next_real_one(tmp_path):
    spec = make_spec(lanes(2), ["echo"] * 2, tmp_path)
    agent = AgentProcess(spec, 0, adapter=EchoAdapter(0))
    k = agent.keys
    obs = lambda tick: _Sample(k.obs(0), wire.encode_obs(wire.Obs(tick, 0, np.zeros(8), True)))  # noqa: E731
    agent._on_obs(obs(1000))
    assert agent.latest is None and agent.rejected.as_dict() == {"obs:future": 1}
    agent._on_obs(obs(0))
    assert agent._next_obs().tick == 0
    agent._on_obs(obs(1))
    assert agent._next_obs().tick == 1


def test_agent_radio_path_survives_unicode_keys_and_junk(tmp_path):
    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path)
    agent = AgentProcess(spec, 0, adapter=EchoAdapter(0))
    k = agent.keys
    good = wire.encode_radio(wire.Radio(0, 1, np.ones(16)))
    for key, data in [(f"{k.prefix}/radio/²", good), (f"{k.prefix}/radio/²", b"\x00"), (k.radio(2), b""),
                      (k.radio(1), good)]:
        agent._radio_cb(_Sample(key, data))
    agent._drain(0)
    assert set(agent.inbox[0]) == {1}
    assert agent.rejected.as_dict() == {"radio:agent": 2, "radio:malformed": 1}  # the key is checked first


def test_relay_and_recorder_reject_a_state_far_in_the_future():
    relay = Relay(("127.0.0.1", 9), [0, 0], max_tick=300)
    try:
        with pytest.raises(wire.WireError, match="future"):
            relay.check_state_tick(10**6)  # past the run's last tick, even before the first state
        relay.check_state_tick(0)
        relay.set_tick(0)
        with pytest.raises(wire.WireError, match="future"):
            relay.check_state_tick(200)
        relay.check_state_tick(1)
    finally:
        relay.close()


def test_relay_bounds_its_sockets_per_link_and_reaps_quiet_clients():
    """A flood from many source ports opens at most CLIENTS_PER_LINK upstream sockets per link;
    the rest is dropped and counted; clients the router never answered are reaped."""
    import commgen_swarm.runtime.radio as radio

    upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    upstream.bind(("127.0.0.1", 0))
    relay = Relay(upstream.getsockname(), [0, 0])
    try:
        for src in range(400):
            relay._handle("listen", 0, b"\x01" * 30, ("127.0.0.1", 20000 + src), 100.0)
        assert len(relay.clients) == CLIENTS_PER_LINK
        assert relay.rejected.as_dict() == {"datagram:full": 400 - CLIENTS_PER_LINK}
        relay._handle("up", (0, ("127.0.0.1", 20000)), b"\x04", None, 100.5)  # the router answered one
        assert relay._reap(100.0 + radio.PENDING_IDLE_S + 1.0) == CLIENTS_PER_LINK - 1
        assert list(relay.clients) == [(0, ("127.0.0.1", 20000))]
        assert relay._reap(100.5 + radio.IDLE_S + 1.0, force=True) == 1 and not relay.clients
        relay._handle("up", (0, ("127.0.0.1", 20000)), b"\x04", None, 200.0)  # reaped: ignored
        relay._handle("listen", 1, None, ("127.0.0.1", 1), 200.0)  # not bytes at all: counted
        assert relay.rejected.as_dict()["datagram:internal"] == 1
    finally:
        relay.close()
        upstream.close()


# ------------------------------------------------------------------------------ a live run
def _attacker(spec) -> int:
    """A plain Zenoh client on the run's sensing router: the Unicode keys, a far-future
    observation, a far-future world state, and duplicate telemetry for the tick just over."""
    import threading

    import zenoh

    from commgen_swarm.runtime.zenoh_config import session_config

    k = wire.Keys(spec.run_id)
    seen = []
    ticks = threading.Event()

    def on_state(sample):
        try:
            tick = wire.decode_state(sample.payload.to_bytes(), spec.n).tick
            if tick < 10**5:  # not its own forgery
                seen.append(tick)
                ticks.set()
        except wire.WireError:
            pass

    with zenoh.open(session_config(connect=spec.sensing_connect)) as ses:
        ses.declare_subscriber(k.state, on_state)
        ticks.wait(30)
        radio = wire.encode_radio(wire.Radio(1, 1, np.ones(16)))
        for _ in range(3):
            ses.put(f"{k.prefix}/radio/²", radio)
            ses.put(f"{k.prefix}/telemetry/²", b"\x81")
            ses.put(k.obs(0), wire.encode_obs(wire.Obs(max(seen) + 1000, 0, np.zeros(8), True)))
        z2, z = np.zeros((spec.n, 2)), np.zeros(spec.n)
        ses.put(k.state, wire.encode_state(wire.State(10**6, 1.0, z2, z, z2, z2, z + 0.3, z + 1,
                                                      np.zeros(spec.n, np.int8), z2, [True] * spec.n)))
        # a UDP flood at agent 0's relay port from 200 source ports (the relay's sockets stay bounded)
        host, port = spec.radio_connect[0][0].split("/", 1)[1].rsplit(":", 1)
        flood = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(200)]
        for s in flood:
            for _ in range(4):
                s.sendto(b"\x01" * 120, (host, int(port)))
        for s in flood:
            s.close()
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            t = max(seen) - 1
            if t >= 0:
                for _ in range(30):
                    ses.put(k.telemetry(0), wire.encode_telemetry(wire.Telemetry(t, 0, np.zeros((0, 2)), [1, 2, 3])))
            time.sleep(0.05)
    return 0


def test_live_attacks_on_input_paths_change_nothing(tmp_path):
    # loss 0 and a comm window no scheduling hiccup closes early: every message of every tick arrives
    # access control off (launch --insecure): the receivers' own checks are under test
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", network={"comm_window_ms": 3000.0},
                     runtime={"mode": "lockstep", "max_steps": 120}, security=False)
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=90,
                      extra_children=[("attacker", _attacker)]).launch()
    assert all(rc == 0 for name, rc in result.children.items() if name != "attacker"), result.children
    out = result.outcome
    assert out["reason"] == "max_steps" and out["steps"] == 120 and out["late_actions"] == 0
    assert out["delivered_fraction"] <= 1.0
    assert out["delivered_fraction"] == 1.0
    # the live series shows a tick once its reports are in: 1.0 throughout, as the outcome says
    assert [f for _, f in out["delivered_live"]] == [1.0] * len(out["delivered_live"])
    assert len(out["delivered_live"]) >= 100
    by = out["rejected_by"]
    assert by["world"].get("telemetry:duplicate", 0) > 0 and by["world"].get("telemetry:agent", 0) > 0
    assert by["agents"]["0"].get("obs:future", 0) > 0
    assert all(by["agents"][str(i)].get("radio:agent", 0) > 0 for i in range(4))
    assert by["relay"].get("state:future", 0) == 1 and by["recorder"].get("state:future", 0) == 1
    assert by["relay"].get("datagram:full", 0) >= 4 * (200 - 3)  # agent 0's session holds one of 4 places
    assert out["rejected_total"]["agents"] > 0
    traj = np.load(tmp_path / "run" / "trajectory.npz")
    np.testing.assert_allclose(traj["position"][-1, :, 0], 12.0, atol=1e-6)  # everyone drove on, 1 m/s
    assert child_pids() == []


def test_recorder_draws_the_delivered_fraction_at_its_tick_and_survives_a_forged_state():
    from unittest import mock

    from commgen_swarm.world.recorder import RecorderNode

    n, keys = 2, wire.Keys("r")
    rec = mock.MagicMock()
    node = RecorderNode(rec, keys)
    z2, z = np.zeros((n, 2)), np.zeros(n)
    meta = wire.Meta("r", n, 0.1, 0, "lockstep", ["echo"] * n, z2, z2 + 1, z + 0.3, z + 1, 50)
    state = lambda tick, frac=-1.0, of=None: wire.encode_state(wire.State(  # noqa: E731
        tick, 0.1 * tick, z2, z, z2, z2, z + 0.3, z + 1, np.zeros(n, np.int8), z2, [True] * n,
        delivered_fraction=frac, delivered_tick=of))
    assert node.handle_sample(keys.meta, wire.encode_meta(meta))
    assert node.handle_sample(keys.state, state(0))
    assert not node.handle_sample(keys.state, state(10**6))  # forged: past the run's last tick
    assert not node.handle_sample(keys.state, state(40))  # forged: far past the newest state
    assert node.handle_sample(keys.state, state(1))
    assert node.handle_sample(keys.state, state(2, 1.0, of=1))  # tick 1's reports all in
    drawn = [(c.args[0], c.kwargs.get("delivered_fraction")) for c in rec.log_scalars.call_args_list]
    assert (1, 1.0) in drawn and all(f is None for t, f in drawn if t != 1)
    assert node.rejected.as_dict() == {"state:future": 2}
