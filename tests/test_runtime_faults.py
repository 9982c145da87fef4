"""Faults: Ctrl-C leaves no process behind; hostile messages on every topic are rejected and the
run completes; the relay's loss models and live control."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from _runtime_helpers import alive, child_pids, descendants, in_child, lanes, make_spec
from commgen_swarm.runtime import wire
from commgen_swarm.runtime.radio import LinkModel, merge_frames
from commgen_swarm.runtime.config import STARTED_FILE, NetworkSection, blackout_schedule
from commgen_swarm.world.launcher import Launcher

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_sigint_leaves_no_orphans(tmp_path):
    scenario = tmp_path / "lanes.yaml"
    agents = "\n".join(f"  - {{start: [0.0, {3.0 * i}], goal: [30.0, {3.0 * i}], radius: 0.3}}" for i in range(4))
    scenario.write_text(f"name: lanes\npolicy: noncooperative\nruntime: {{mode: realtime}}\nagents:\n{agents}\n")
    proc = subprocess.Popen([sys.executable, "-m", "commgen_swarm.world.launcher", str(scenario), "--out", str(tmp_path / "run")],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20
        while not (tmp_path / "run" / "recording.trajectory.jsonl").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        tree = descendants(proc.pid)
        assert len(tree) >= 9, tree  # 2 routers, relay, recorder, world, 4 agents
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out
    time.sleep(0.2)
    assert [p for p in tree if alive(p)] == []
    outcome = json.loads((tmp_path / "run" / "outcome.json").read_text())
    assert outcome["reason"] == "interrupted"
    assert (tmp_path / "run" / "recording.rrd").stat().st_size > 0


def _inject(spec) -> int:
    """A hostile process: garbage on every key of the run, for a few seconds."""
    import zenoh

    from commgen_swarm.runtime.zenoh_config import session_config

    k, n = wire.Keys(spec.run_id), spec.n
    keys = [k.meta, k.state, k.events, k.outcome, k.end, k.radio_stats, k.radio_control]
    keys += [f(i) for i in (0, n - 1) for f in (k.obs, k.act, k.radio, k.telemetry)]
    keys += [k.act(999), f"{k.prefix}/act/x"]
    stale = wire.encode_act(wire.Act(0, 0, np.array([0.0, 3.0])))
    payloads = [b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb({"v": 1, "t": "act"}),
                wire.encode_act(wire.Act(5, 9, np.zeros(2))), stale,
                msgpack.packb({"v": 1, "t": "act", "tick": 1, "agent": 0, "action": np.array([np.nan, 0]).tobytes()}),
                wire.encode_radio(wire.Radio(10_000, 0, np.ones(16))),
                wire.encode_radio_control({"loss": 2.0}), wire.encode_radio_control({"bogus": 1}),
                msgpack.packb({"v": 1, "t": "end", "tick": "x", "reason": 1}),
                b"\x00" * 200_000]  # the oversized one last
    started = Path(spec.out_dir) / STARTED_FILE  # the world writes it once every process is up
    t_wait = time.monotonic() + 60.0
    while not started.exists() and time.monotonic() < t_wait:  # (a slow start-up used to eat the window)
        time.sleep(0.05)
    outcome = Path(spec.out_dir) / "outcome.json"  # the world writes it when the run is over
    with zenoh.open(session_config(connect=spec.sensing_connect)) as ses:
        time.sleep(0.5)  # tick 0 is over: the stale action can no longer be taken for real
        t_end, cycle = time.monotonic() + 8.0, 0
        while time.monotonic() < t_end and not outcome.exists():  # garbage for as long as the run lasts
            # every key gets each small kind before the next; the oversized one every tenth cycle
            # (its bulk made Zenoh drop the small ones, and a slow start-up could miss a short window)
            for p in payloads if cycle % 10 == 0 else payloads[:-1]:
                for key in keys:
                    ses.put(key, p)
            cycle += 1
            time.sleep(0.05)
    return 0


def test_hostile_messages_are_rejected_and_the_run_completes(tmp_path):
    # access control off: the decoders themselves are under test (test_runtime_access_control.py
    # shows the same injector refused when it is on)
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", network={"loss": 0.2},
                     runtime={"mode": "realtime", "speed": 1.0, "max_steps": 60}, security=False)
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=60,
                      extra_children=[("injector", _inject)]).launch()
    assert all(rc == 0 for rc in result.children.values()), result.children
    out = result.outcome
    assert out["reason"] == "max_steps" and out["steps"] == 60  # 6 s: the 2 s of garbage fall inside
    assert out["rejected"].get("act:malformed", 0) > 0 and out["rejected"].get("act:agent", 0) > 0
    assert out["rejected"].get("act:stale", 0) > 0 and out["rejected"].get("telemetry:malformed", 0) > 0
    # the physics was not touched: every agent drove straight along its lane
    traj = np.load(tmp_path / "run" / "trajectory.npz")
    np.testing.assert_allclose(traj["position"][:, :, 1], np.broadcast_to(traj["position"][0, :, 1], (61, 4)), atol=1e-9)
    assert child_pids() == []


def test_loss_models():
    net = NetworkSection(loss=0.3)
    link = LinkModel(1)
    drops = np.array([link.drop(net) for _ in range(20000)])
    assert abs(drops.mean() - 0.3) < 0.02
    ge = NetworkSection(loss=0.3, model="gilbert_elliott", burst_length=5.0)
    link = LinkModel(2)
    drops = np.array([link.drop(ge) for _ in range(40000)])
    assert abs(drops.mean() - 0.3) < 0.03
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, drops.astype(int), 0])))[::2]
    assert abs(runs.mean() - 5.0) < 0.5  # mean burst length
    # blackouts: exactly round(d * T) distinct ticks of range(T), the same for the same seed
    for d, horizon in ((0.25, 4000), (0.5, 61), (0.1, 7), (1.0, 9), (0.0, 50)):
        sched = blackout_schedule(4, d, horizon)
        assert len(sched) == int(round(d * horizon)) and all(0 <= t < horizon for t in sched)
        assert sched == blackout_schedule(4, d, horizon)
    assert blackout_schedule(4, 0.5, 60) != blackout_schedule(5, 0.5, 60)


def test_relay_merges_a_receivers_radio_frames_and_nothing_else():
    a, b = ("127.0.0.1", 1), ("127.0.0.1", 2)
    items = [(b"r1", a, True), (b"r2", a, True), (b"k", a, False), (b"r3", a, True),
             (b"r4", b, True), (b"r5" * 3, b, True), (b"r6", b, True)]
    # runs of radio frames to one address are joined (up to the limit); the rest goes out alone
    assert merge_frames(items, 6) == [(b"r1r2", a), (b"k", a), (b"r3", a), (b"r4", b), (b"r5r5r5", b), (b"r6", b)]
    assert merge_frames(items, 100) == [(b"r1r2", a), (b"k", a), (b"r3", a), (b"r4r5r5r5r6", b)]
    assert merge_frames(items, 0) == [(d, x) for d, x, _ in items]  # 0: never merge
    assert merge_frames([], 100) == []


def test_relay_merges_only_whole_frames():
    """A Zenoh Fragment (id 0x06) reads to its datagram's end, so one ending in a radio trailer
    must never be merged with the frames after it; a Frame (0x05) may be."""
    from commgen_swarm.runtime.radio import Relay

    relay = Relay(("127.0.0.1", 9), [0, 0], NetworkSection())
    try:
        relay.armed = True
        payload = wire.encode_radio(wire.Radio(3, 0, np.ones(4)))
        addr = ("127.0.0.1", 5)
        for first in (0x05, 0x06, 0x25):  # frame, fragment, frame with a flag bit set
            relay._downlink((1, addr), bytes([first, 0, 0]) + payload, 0.0)
        assert [radio for _, _, radio in relay.out[1]] == [True, False, True]
    finally:
        relay.close()


def test_relay_holds_a_message_until_its_ticks_positions_decide_the_range():
    """Radio range: a message of a tick whose state has not reached the relay waits for it (with
    its link's later datagrams, in order); after STATE_WAIT_S the latest positions decide."""
    from commgen_swarm.runtime.radio import STATE_WAIT_S, Relay

    far, near = np.array([[0.0, 0.0], [9.0, 0.0]]), np.array([[0.0, 0.0], [4.0, 0.0]])
    frame = lambda tick, sender: bytes([0x05, 0, 0]) + wire.encode_radio(wire.Radio(tick, sender, np.ones(4)))  # noqa: E731
    addr = ("127.0.0.1", 5)
    relay = Relay(("127.0.0.1", 9), [0, 0], NetworkSection(radio_range_m=5.0))
    try:
        relay.set_tick(75, far)
        relay._downlink((1, addr), frame(76, 0), 0.0)
        relay._downlink((1, addr), frame(76, 0) + b"", 0.001)
        assert 1 not in relay.out and len(relay.held[1]) == 2  # waiting, not dropped as out of range
        assert relay._release_held(0.002) == STATE_WAIT_S  # still waiting: due when the first gives up
        relay.set_tick(76, near)  # tick 76's state: the agents have come within range
        assert relay._release_held(0.003) is None and not relay.held
        assert len(relay.out[1]) == 2 and relay.counters[1].out_of_range == 0
        relay._downlink((0, addr), frame(77, 1), 1.0)  # tick 77's state never comes
        relay._release_held(1.0 + STATE_WAIT_S / 2)
        assert relay.held  # still waiting
        relay._release_held(1.0 + STATE_WAIT_S)
        assert not relay.held and relay.counters[0].out_of_range == 0 and len(relay.out[0]) == 1  # tick 76's: in range
    finally:
        relay.close()


def test_relay_drops_a_message_past_its_lifetime_and_counts_it():
    """A message older than its lifetime (from its tick's state reaching the relay) is dropped and
    counted ``expired``, not delivered and not a loss of the loss model; a message of a tick whose
    state the relay has not seen is never judged expired."""
    from commgen_swarm.runtime.radio import Relay

    net = NetworkSection(comm_window_ms=40.0)
    assert net.lifetime_s() == pytest.approx(0.065)
    assert NetworkSection(lifetime_ms=500.0).lifetime_s() == pytest.approx(0.5)
    frame = lambda tick: bytes([0x05, 0, 0]) + wire.encode_radio(wire.Radio(tick, 0, np.ones(4)))  # noqa: E731
    addr = ("127.0.0.1", 5)
    relay = Relay(("127.0.0.1", 9), [0, 0], net)
    try:
        relay.set_tick(5)
        seen = relay.tick_seen[5]
        relay._downlink((1, addr), frame(5), seen + 0.064)
        assert len(relay.out[1]) == 1
        relay._downlink((1, addr), frame(5), seen + 0.066)
        relay._downlink((1, addr), frame(6), seen + 10.0)  # tick 6: no state yet, so no age
        c = relay.counters[1]
        assert (c.expired, c.down_sent, c.down_dropped, len(relay.out[1])) == (1, 2, 0, 2)
        stats = wire.decode_link_stats(wire.encode_link_stats(relay.stats()), 2)
        assert stats.expired == [0, 1]
    finally:
        relay.close()


def test_agent_decodes_a_ticks_messages_by_number_format_and_rejects_the_bad_ones():
    from commgen_swarm.agents.agent_process import AgentProcess

    agent = AgentProcess.__new__(AgentProcess)  # only _take's state: no sessions
    agent.rejected = wire.RejectCounter()
    raw = {1: wire.encode_radio(wire.Radio(7, 1, np.full(4, 1.0)), "f2"),
           2: wire.encode_radio(wire.Radio(7, 2, np.full(4, 2.0))),
           3: wire.encode_radio(wire.Radio(7, 3, np.full(5, 3.0))),  # another size
           4: np.array([np.inf, 0, 0, 0], np.float32).tobytes() + wire.encode_radio(wire.Radio(7, 4, np.zeros(4)))[16:],
           5: wire.encode_radio(wire.Radio(7, 5, np.full(4, 5.0)), "f2")}
    box = {j: (wire.radio_header(p, 8), p) for j, p in raw.items()}
    heard, msgs = agent._take(box, 4)
    assert heard == [1, 2, 5]  # both number formats decoded, in sender order
    np.testing.assert_allclose(msgs, np.repeat([[1.0], [2.0], [5.0]], 4, axis=1))
    assert dict(agent.rejected.counts) == {("radio", "shape"): 1, ("radio", "nonfinite"): 1}
    assert agent._take({}, 4)[1].shape == (0, 4)
    # one number format (the common case, decoded in one step): the same, a non-finite one left out
    one = {j: box[j] for j in (2, 4)}
    one[6] = (wire.radio_header(p := wire.encode_radio(wire.Radio(7, 6, np.full(4, 6.0))), 8), p)
    heard, msgs = agent._take(one, 4)
    assert heard == [2, 6] and msgs.dtype == np.float32
    np.testing.assert_allclose(msgs, np.repeat([[2.0], [6.0]], 4, axis=1))
    assert agent.rejected.counts[("radio", "nonfinite")] == 2
    heard, msgs = agent._take({j: one[j] for j in (6, 2)}, 4)
    assert heard == [2, 6] and msgs.shape == (2, 4)


def test_relay_settings_change_while_running():
    from commgen_swarm.runtime.radio import Relay

    relay = Relay(("127.0.0.1", 9), [0, 0], NetworkSection(loss=0.1))
    try:
        assert relay.update({"loss": 0.9}).loss == 0.9
        with pytest.raises(ValueError):
            relay.update({"loss": 1.5})
        assert relay.settings.loss == 0.9 and len(relay.ports) == 2
    finally:
        relay.close()


@contextlib.contextmanager
def _relay_between_two_radio_sessions(settings: NetworkSection, **relay_kw):
    """A router, a relay (serving in a thread) and two radio sessions ``a`` (link 0) and ``b``
    (link 1) through it: yields ``(relay, a, b)``. Only in a forked child (see :func:`_runtime_helpers.in_child`)."""
    import threading

    import zenoh

    from commgen_swarm.runtime.radio import Relay
    from commgen_swarm.runtime.zenoh_config import free_ports, router_config, session_config

    (udp,) = free_ports(1)
    router = zenoh.open(router_config([f"udp/127.0.0.1:{udp}"]))
    relay = Relay(("127.0.0.1", udp), [0, 0], settings, **relay_kw)
    th = threading.Thread(target=relay.run, daemon=True)
    th.start()
    a = zenoh.open(session_config(connect=[f"udp/127.0.0.1:{relay.ports[0]}"], radio=True))
    b = zenoh.open(session_config(connect=[f"udp/127.0.0.1:{relay.ports[1]}"], radio=True))
    try:
        yield relay, a, b
    finally:
        relay.stop()
        th.join(2.0)
        relay.close()
        a.close()
        b.close()
        router.close()


def _relay_blackout_probe() -> dict:
    """A relay with a blackout schedule and no world; one message per tick 0..39."""
    import zenoh

    with _relay_between_two_radio_sessions(NetworkSection(blackout=0.5, blackout_seed=3), horizon=40) as (relay, a, b):
        got = []
        b.declare_subscriber("t/radio/0", lambda s: got.append(wire.radio_trailer(s.payload.to_bytes())[0]))
        pub = a.declare_publisher("t/radio/0", reliability=zenoh.Reliability.BEST_EFFORT, express=True)
        time.sleep(0.5)
        for t in range(40):
            pub.put(wire.encode_radio(wire.Radio(t, 0, np.ones(16))))
            time.sleep(0.005)
        deadline = time.monotonic() + 3.0
        while len(got) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
        st = relay.stats()
        return {"armed": relay.armed, "blackout": sorted(relay.blackout), "got": sorted(got),
                "down_sent": st.down_sent[1], "down_dropped": st.down_dropped[1], "exempt": st.exempt[1]}


def test_relay_blacks_out_by_the_tick_each_message_carries():
    """No world ticks at all: the relay still drops exactly the scheduled ticks' messages,
    reading each datagram's tick from its trailer (and never drops Zenoh's own frames)."""
    out = in_child(_relay_blackout_probe)
    assert not out["armed"]  # nothing told the relay a tick: the messages' own ticks decided
    assert len(out["blackout"]) == 20
    assert out["got"] == sorted(set(range(40)) - set(out["blackout"]))
    assert out["down_sent"] == 40 and out["down_dropped"] == 20 and out["exempt"] > 0


def _relay_merge_probe() -> dict:
    """A relay holding each receiver's datagrams 150 ms, so a burst of 60 large messages is
    merged into a few datagrams near the limit."""
    import zenoh

    from commgen_swarm.runtime import radio
    from commgen_swarm.runtime.zenoh_config import RADIO_RX_BUFFER_BYTES

    sent_sizes = []
    merge = radio.merge_frames

    def counting(items, limit):
        out = merge(items, limit)
        sent_sizes.extend(len(d) for d, _ in out if len(d) > 100)
        return out

    radio.merge_frames = counting
    with _relay_between_two_radio_sessions(NetworkSection(coalesce_ms=150.0), arm_after_s=0.0) as (relay, a, b):
        got = []
        b.declare_subscriber("t/radio/0", lambda s: got.append(wire.decode_radio(s.payload, 1).tick))
        pub = a.declare_publisher("t/radio/0", reliability=zenoh.Reliability.BEST_EFFORT, express=True)
        time.sleep(0.5)
        for t in range(60):
            pub.put(wire.encode_radio(wire.Radio(t, 0, np.full(wire.MAX_MESSAGE_DIM, float(t)))))
        deadline = time.monotonic() + 3.0
        while len(got) < 60 and time.monotonic() < deadline:
            time.sleep(0.05)
        return {"got": got, "sizes": sent_sizes, "limit": RADIO_RX_BUFFER_BYTES,
                "delivered": relay.stats().down_delivered[1]}


def test_merged_radio_frames_reach_the_receiver_as_the_same_messages():
    out = in_child(_relay_merge_probe)
    assert out["got"] == list(range(60)) and out["delivered"] == 60  # every message, in order
    assert len(out["sizes"]) < 20  # merged: far fewer datagrams than messages ...
    assert max(out["sizes"]) <= out["limit"] and max(out["sizes"]) > out["limit"] // 2  # ... up to the limit


def test_startup_timeout_names_who_is_missing(tmp_path):
    from commgen_swarm.world.world_process import WorldProcess

    spec = make_spec(lanes(3), ["echo", "echo", "noncooperative"], tmp_path)
    world = WorldProcess(spec)
    world.alive[:] = [True, False, True]
    world.radio_alive[:] = [True, False, False]
    msg = world._missing_at_startup()
    # agent 1 has neither session; agent 2 runs no radio, so only its sensing session counts
    assert "sensing session [1]" in msg and "radio session [1]" in msg and "2" not in msg.split("radio")[1]


def test_sweep_plot_puts_the_swept_setting_on_the_x_axis(tmp_path):
    from commgen_swarm.world.sweep import plot, plot_axes

    def row(loss, blackout):
        return {"loss": loss, "blackout": blackout, "success": 1.0, "success_std": 0.0, "collision": 0.0,
                "delivered": (1 - loss) * (1 - blackout), "mask_success": 1.0, "mask_collision": 0.0}

    blackouts = [row(0.0, d) for d in (0.0, 0.5, 0.95)]
    losses = [row(p, 0.0) for p in (0.0, 0.5, 0.9)]
    grid = [row(p, d) for p in (0.0, 0.5) for d in (0.0, 0.5)]
    assert plot_axes(blackouts) == ("blackout", "loss")
    assert plot_axes(losses) == ("loss", "blackout")
    assert plot_axes(grid) == ("loss", "blackout")
    assert plot_axes([row(0.0, 0.0)]) == ("loss", "blackout")
    plot(blackouts, tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 1000


def test_a_radio_session_the_world_never_sees_is_reopened(tmp_path, monkeypatch):
    """Start-up: agent 1's first radio token never reaches the world (as when a declaration is
    lost to an overflowing UDP buffer); the world asks it to reopen its radio session, and the run
    starts and completes with every message delivered."""
    import zenoh

    from commgen_swarm.agents.agent_process import AgentProcess

    opened = AgentProcess._open_radio

    class _NoToken:
        def undeclare(self):
            pass

    class _TokenLost:
        """A radio session whose liveliness token never leaves the process (the declaration lost on
        the way), everything else the real session's. Declaring and at once undeclaring a real token
        instead races the world, which may see it come and go before it checks."""

        def __init__(self, session):
            self._session = session

        def __getattr__(self, name):
            return getattr(self._session, name)

        def liveliness(self):
            return type("Liveliness", (), {"declare_token": lambda _self, key: _NoToken()})()

    def first_token_lost(self):
        self.opens = getattr(self, "opens", 0) + 1
        if self.index != 1 or self.opens != 1:
            return opened(self)
        real_open = zenoh.open
        zenoh.open = lambda *a, **kw: _TokenLost(real_open(*a, **kw))  # this child process, this call only
        try:
            opened(self)
        finally:
            zenoh.open = real_open

    monkeypatch.setattr(AgentProcess, "_open_radio", first_token_lost)  # the launcher forks: children see it
    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path / "run", runtime={"max_steps": 8, "startup_timeout_s": 30})
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch()
    assert result.outcome["reason"] == "max_steps", result.outcome
    assert result.outcome["radio_rejoins"] == 1
    assert result.outcome["delivered_fraction"] == pytest.approx(1.0)
    assert "radio session reopened" in (tmp_path / "run" / "logs" / "agent1.log").read_text()
