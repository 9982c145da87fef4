"""Lockstep that is exact under load: the comm window is counted in messages (every peer's message
or the relay's tombstone of it), not wall time. A radio latency above the comm window stands in
for a loaded machine, deterministically: a wall-clock window would hear nothing."""

from __future__ import annotations

import numpy as np
import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.agents.agent_process import AgentProcess
from commgen_swarm.runtime import wire
from commgen_swarm.runtime.radio import Relay
from commgen_swarm.runtime.config import NetworkSection
from commgen_swarm.world.launcher import Launcher


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def _frame(tick: int, sender: int, dim: int = 4, dtype: str = "f4") -> bytes:
    return bytes([0x05, 0, 0]) + wire.encode_radio(wire.Radio(tick, sender, np.arange(1.0, dim + 1.0)), dtype)


@pytest.mark.parametrize("dim, dtype", [(4, "f4"), (64, "f4"), (64, "f2")])
def test_a_tombstone_keeps_the_messages_tick_and_sender_and_none_of_its_numbers(dim, dtype):
    datagram = _frame(7, 2, dim, dtype)
    lost = wire.mark_lost(datagram)
    assert len(lost) == len(datagram) and wire.is_tombstone(lost) and not wire.is_tombstone(datagram)
    assert wire.radio_trailer(lost) is None  # the relay never judges it again
    h = wire.radio_header(lost[3:], 4, key_agent=2)
    assert (h.tick, h.sender, h.lost) == (7, 2, True)
    width = dim * (4 if dtype == "f4" else 2)
    payload = lost[3:]
    assert payload[:width] == bytes(width)
    with pytest.raises(wire.WireError):
        wire.decode_radio(payload, 4)
    assert wire.mark_lost(b"\x05\x00" * 10) is None


def test_the_lockstep_relay_passes_a_dropped_message_as_its_tombstone():
    addr = ("127.0.0.1", 5)
    for tombstones in (True, False):
        relay = Relay(("127.0.0.1", 9), [0, 0], NetworkSection(loss=1.0), tombstones=tombstones)
        try:
            relay.set_tick(3)
            seen = relay.tick_seen[3]
            relay._downlink((1, addr), _frame(3, 0), seen + 0.01)
            relay._downlink((1, addr), _frame(3, 0), seen + 5.0)  # long past the lifetime (65 ms)
            stones = [d for d, _, _ in relay.out.get(1, []) if wire.is_tombstone(d)]
            c = relay.counters[1]
            if tombstones:  # lockstep: both dropped and passed on as tombstones, none expired
                assert len(stones) == 2 and (c.down_dropped, c.expired) == (2, 0)
            else:  # realtime: dropped silently (a keep-alive stands in), the late one expired
                assert stones == [] and (c.down_dropped, c.expired) == (1, 1)
        finally:
            relay.close()


def test_an_agent_counts_a_tombstone_as_decided_not_heard(tmp_path):
    from commgen_swarm.agents.adapters import EchoAdapter

    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path, runtime={"mode": "lockstep"})
    agent = AgentProcess(spec, 0, adapter=EchoAdapter(0))

    class S:
        def __init__(self, key, data):
            self.key_expr, self.payload = key, type("P", (), {"to_bytes": lambda _, d=data: d})()

    agent._rx.extend([S(agent.keys.radio(1), _frame(0, 1, 16)[3:]),
                      S(agent.keys.radio(2), wire.mark_lost(_frame(0, 2, 16))[3:])])
    box = agent._gather(0, {1, 2}, deadline=float("inf"))  # returns at once: both decided
    heard, msgs = agent._take(box, 16)
    assert sorted(box) == [1, 2] and heard == [1] and msgs.shape == (1, 16)
    assert agent.window_deadline(wire.Obs(0, 0, np.zeros(8), True, budget=5.0), 100.0) > 104.0


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_lockstep_hears_every_message_the_loss_model_keeps_however_late(tmp_path, loss):
    """Radio latency 100 ms, comm window 40 ms: every message arrives after a wall-clock window
    would have closed; lockstep still hears exactly what the loss model kept."""
    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path / "run", runtime={"mode": "lockstep", "max_steps": 30},
                     network={"loss": loss, "latency_ms": 100.0, "comm_window_ms": 40.0, "seed": 3})
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch()
    o = result.outcome
    assert o["reason"] == "max_steps" and o["late_actions"] == 0
    if loss == 0.0:
        assert o["delivered_fraction"] == 1.0 and o["heard_per_tick"] == o["expected_per_tick"]
    else:
        assert 0.3 < o["delivered_fraction"] < 0.7  # 180 messages: ~5 sigma
    assert o["loop_wall_s"] < 30 * 1.0  # no tick waited out the 5 s action deadline
    assert child_pids() == []


def test_commgen_lockstep_reproduces_the_batched_simulator_when_messages_come_late(tmp_path):
    torch = pytest.importorskip("torch")  # noqa: F841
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
                     network={"latency_ms": 80.0, "comm_window_ms": 40.0}, runtime={"max_steps": 15})
    out = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch().outcome
    assert out["delivered_fraction"] == 1.0 and out["late_actions"] == 0, out["heard_per_tick"]
    sim = Simulator(cases, SimConfig())
    positions = [sim.state.position[0].copy()]
    policy = CommgenPolicy(SwarmPolicy.from_pretrained(ckpt), seed=5)
    rollout(sim, {"commgen": policy}, np.array([["commgen"] * 4], dtype=object), max_steps=15,
            after_step=lambda s: positions.append(s.position[0].copy()))
    got = np.load(tmp_path / "run" / "trajectory.npz")["position"]
    np.testing.assert_allclose(got, np.asarray(positions), atol=1e-5)


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_lockstep_is_exact_with_the_cpus_busy(tmp_path, loss):
    """Three busy processes at the launcher's priority on this 2-core machine: lockstep still hears
    exactly the messages the relay's loss model kept (the radio plane keeps its priority and its
    queues hold messages rather than drop them), and no tick waits out its action deadline."""
    import subprocess
    import sys

    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(3)]
    try:
        spec = make_spec(lanes(6), ["echo"] * 6, tmp_path / "run", runtime={"mode": "lockstep", "max_steps": 100},
                         network={"loss": loss, "seed": 1})
        o = Launcher(spec, record=False, quiet=True, wall_timeout_s=120).launch().outcome
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert o["reason"] == "max_steps" and o["late_actions"] == 0
    assert o["heard"] == o["relay_counters"]["down_delivered"] and o["heard_expected"] == 3000
    if loss == 0.0:
        assert o["heard_per_tick"] == o["expected_per_tick"]
    assert o["loop_wall_s"] < 30.0  # not every tick waited out its 5 s deadline (heard == delivered: none did)
