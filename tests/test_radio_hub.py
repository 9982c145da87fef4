"""The radio hub's bundles and decisions, without sockets (commgen_swarm.runtime.radio_hub)."""

from __future__ import annotations

import numpy as np
import pytest

from commgen_swarm.runtime import wire
from commgen_swarm.runtime.config import NetworkSection, RunSpec
from commgen_swarm.runtime.radio import LossDecider, _Counters
from commgen_swarm.runtime.radio_hub import BundleHub


def _msg(tick: int, sender: int, dim: int = 16) -> bytes:
    return wire.encode_radio(wire.Radio(tick, sender, np.full(dim, sender + 0.5)), "f2")


def _hub(n: int = 4, bundle_s: float = 0.002, talkers=None, tombstones: bool = False, **net):
    decide = LossDecider(list(range(n)), NetworkSection(**net), seed=7, horizon=100, tombstones=tombstones)
    decide.set_tick(0, np.zeros((n, 2)), now=0.0)
    hub = BundleHub(decide, [_Counters() for _ in range(n)], range(n) if talkers is None else talkers, n, bundle_s)
    return hub


def _unbundle(sent) -> dict[int, list[tuple[int, int, bool]]]:
    """link -> [(tick, sender, lost)] of the bundles sent, in order."""
    got: dict[int, list] = {}
    for link, bundle in sent:
        for item in wire.decode_bundle(bundle, 64):
            h = wire.radio_header(item, 64)
            got.setdefault(link, []).append((h.tick, h.sender, h.lost))
    return got


# ------------------------------------------------------------------------------------ the format
def test_a_bundle_gives_back_its_payloads_byte_for_byte():
    items = [_msg(3, j, dim) for j, dim in [(0, 16), (2, 64), (1, 1)]]
    b = wire.encode_bundle(items)
    assert wire.decode_bundle(b, 4) == items and wire.bundle_count(b) == 3
    assert wire.radio_trailer(b) is None  # never judged as one radio message
    assert wire.decode_bundle(wire.encode_bundle([]), 4) == [] and wire.bundle_count(items[0]) == 0


@pytest.mark.parametrize("mangle", [
    lambda b: b[:-1],  # no magic
    lambda b: b[:10] + b[-6:],  # truncated items
    lambda b: b[:-6] + b"\x00" + b[-6:],  # a byte after the items
    lambda b: b[:-6] + (9).to_bytes(2, "little") + b[-4:],  # more items said than a receiver hears (2n)
    lambda b: b"\x00\x00" + b,  # an empty item
    lambda b: wire.encode_bundle([b"x" * 200] * 20),  # larger than n=4 receivers' worth
])
def test_a_malformed_bundle_is_refused_with_a_wire_error(mangle):
    b = wire.encode_bundle([_msg(3, 0), _msg(3, 1)])
    with pytest.raises(wire.WireError):
        wire.decode_bundle(mangle(b), 4)


# ------------------------------------------------------------------------------------ decisions
def test_every_receiver_gets_every_peers_message_once_the_tick_is_complete():
    hub = _hub(4)
    for j in range(3):
        hub.take(j, _msg(0, j), now=0.0)
        assert hub.flush(0.0) == []  # waiting: neither complete nor bundle_s old
    hub.take(3, _msg(0, 3), now=0.0005)
    got = _unbundle(hub.flush(0.0005))  # the last talker came: sent without waiting
    assert got == {k: [(0, j, False) for j in range(4) if j != k] for k in range(4)}
    assert [c.down_delivered for c in hub.counters] == [3, 3, 3, 3] and hub.bundles == 4


def test_a_bundle_leaves_bundle_ms_after_its_oldest_message_when_a_talker_is_silent():
    hub = _hub(4, bundle_s=0.005)
    hub.decide.set_tick(1, now=1.0)
    hub.take(1, _msg(1, 1), now=1.0)
    assert hub.flush(1.004) == [] and hub.next_due() == pytest.approx(1.005)
    assert _unbundle(hub.flush(1.005)) == {0: [(1, 1, False)], 2: [(1, 1, False)], 3: [(1, 1, False)]}
    assert hub.pending == {} and hub.next_due() is None


def test_only_talkers_receive_and_a_large_bundle_is_split_in_order():
    hub = _hub(40, talkers=[0, 1, *range(2, 40)])
    hub.max_bytes = 600
    for j in range(1, 40):
        hub.take(j, _msg(0, j), now=0.0)
    sent = [(k, b) for k, b in hub.flush(1.0) if k == 0]
    assert len(sent) > 1 and all(len(b) <= 600 for _, b in sent)
    assert _unbundle(sent)[0] == [(0, j, False) for j in range(1, 40)]
    hub = _hub(4, talkers=[0, 2])  # agents 1 and 3 send nothing and hear nothing
    hub.take(0, _msg(0, 0), now=0.0)
    hub.take(2, _msg(0, 2), now=0.0)
    assert sorted(_unbundle(hub.flush(0.0))) == [0, 2]


def test_the_hub_draws_each_receiver_links_loss_as_the_relay_does():
    """Same seed, same messages: the hub's verdicts per (message, receiver) are those of the
    relay's per-datagram decisions (LossDecider.downlink) taken in the same order."""
    net = dict(loss=0.4, model="gilbert_elliott", burst_length=3.0, jitter_ms=2.0)
    hub = _hub(5, **net)
    ref = LossDecider(list(range(5)), NetworkSection(**net), seed=7, horizon=100)
    ref.set_tick(0, np.zeros((5, 2)), now=0.0)
    kept = {k: [] for k in range(5)}
    for t in range(30):
        hub.decide.set_tick(t, now=0.0)
        ref.set_tick(t, now=0.0)
        for j in range(5):
            hub.take(j, _msg(t, j), now=0.0)
            for k in range(5):
                if k != j and ref.downlink(k, 72, (t, j), 0.0)[0] == "deliver":
                    kept[k].append(j)
    got = _unbundle(hub.flush(10.0))
    assert {k: [s for _, s, _ in v] for k, v in got.items()} == {k: v for k, v in kept.items() if v}
    dropped = sum(c.down_dropped for c in hub.counters)
    assert 0.3 < dropped / (30 * 5 * 4) < 0.5
    assert [c.down_sent for c in hub.counters] == [120] * 5


def test_a_complete_tick_goes_out_as_soon_as_its_latency_has_passed():
    hub = _hub(4, bundle_s=0.005, latency_ms=10.0)
    for j in range(4):
        hub.take(j, _msg(0, j), now=0.0)
    assert hub.flush(0.0) == [] and hub.next_due() == pytest.approx(0.010)
    assert len(hub.flush(0.010)) == 4  # due, and its tick complete: no bundle_s wait after the latency


def test_a_sender_is_heard_once_a_tick_and_not_far_ahead_of_the_world():
    hub = _hub(4)
    hub.take(1, _msg(0, 1), now=0.0)
    for _ in range(20):  # a peer repeating itself on its own key crowds nobody's bundle
        with pytest.raises(wire.WireError, match="duplicate"):
            hub.take(1, _msg(0, 1), now=0.0)
    for tick in (10**6, 5):  # the world is at tick 0: a message of a tick it has not begun
        with pytest.raises(wire.WireError, match="future"):
            hub.take(2, _msg(tick, 2), now=0.0)
    hub.take(2, _msg(4, 2), now=0.0)  # up to STATE_AHEAD ticks ahead is the world's own spread
    got = _unbundle(hub.flush(1.0))
    assert got[0] == [(0, 1, False), (4, 2, False)] and got[3] == got[0]


def test_no_bundle_holds_more_messages_than_a_receiver_takes():
    hub = _hub(3)
    for t in range(5):  # a receiver behind by five ticks: ten messages waiting, 2n = 6 a bundle
        hub.decide.set_tick(t, now=0.0)
        hub.take(1, _msg(t, 1), now=0.0)
        hub.take(2, _msg(t, 2), now=0.0)
    sent = [b for k, b in hub.flush(1.0) if k == 0]
    assert [wire.bundle_count(b) for b in sent] == [6, 4]
    assert [len(wire.decode_bundle(b, 3)) for b in sent] == [6, 4]


def test_lockstep_passes_a_dropped_message_as_its_tombstone_in_the_bundle():
    hub = _hub(3, tombstones=True, loss=1.0)
    for j in range(3):
        hub.take(j, _msg(0, j), now=0.0)
    got = _unbundle(hub.flush(0.0))
    assert got == {k: [(0, j, True) for j in range(3) if j != k] for k in range(3)}
    hub = _hub(3, tombstones=True, uplink_loss=1.0)  # lost on its way up: a tombstone for all
    hub.take(0, _msg(0, 0), now=0.0)
    assert _unbundle(hub.flush(1.0)) == {1: [(0, 0, True)], 2: [(0, 0, True)]}
    assert hub.counters[0].up_dropped == 1


def test_radio_range_stale_and_expired_messages_are_counted_not_sent():
    hub = _hub(3, radio_range_m=5.0)
    hub.decide.set_tick(1, np.array([[0.0, 0.0], [3.0, 0.0], [20.0, 0.0]]), now=0.0)
    hub.take(0, _msg(1, 0), now=0.0)
    assert _unbundle(hub.flush(1.0)) == {1: [(1, 0, False)]}
    assert hub.counters[2].out_of_range == 1
    hub.take(1, _msg(0, 1), now=1.0)  # the world has left tick 0
    assert hub.flush(2.0) == [] and hub.counters[0].stale == 1
    hub.take(1, _msg(1, 1), now=5.0)  # long past tick 1's lifetime (85 ms)
    assert hub.flush(6.0) == [] and hub.counters[0].expired == 1


def test_a_message_of_a_tick_without_positions_waits_for_them():
    hub = _hub(2, radio_range_m=5.0)
    hub.take(0, _msg(1, 0), now=0.0)  # tick 1's state is not in yet
    assert hub.held and hub.flush(1.0) == []
    hub.decide.set_tick(1, np.array([[0.0, 0.0], [9.0, 0.0]]), now=0.001)
    hub.release_held(0.001)
    assert hub.flush(1.0) == [] and hub.counters[1].out_of_range == 1  # decided on tick 1's positions


def test_the_hub_refuses_a_message_on_another_senders_key_or_a_tombstone():
    hub = _hub(3)
    with pytest.raises(wire.WireError):
        hub.take(1, _msg(0, 2), now=0.0)
    with pytest.raises(wire.WireError):
        hub.take(2, wire.mark_lost(_msg(0, 2)), now=0.0)
    assert hub.pending == {}


def test_bundling_runs_on_one_host_only():
    from _runtime_helpers import lanes, make_spec

    spec = make_spec(lanes(2), ["echo"] * 2, "/tmp/x", runtime={"radio_bundle_ms": 2.0})
    assert spec.runtime.radio_bundle_ms == 2.0
    with pytest.raises(ValueError, match="one host"):
        RunSpec.model_validate({**spec.model_dump(), "agent_hosts": [-1, 0]})
