"""Every decoder rejects hostile input with a WireError (never another exception)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from commgen_swarm.runtime import wire

N = 4


def _valid() -> dict:
    z2, z = np.zeros((N, 2)), np.zeros(N)
    priv = wire.Privileged(z2, z, z2, z2, z2 + 1, z + 1, z + 1, np.zeros(N, np.int8), z2, 3, 0.3)
    return {
        "obs": (wire.encode_obs(wire.Obs(3, 1, np.arange(8.0), True, priv)), lambda p: wire.decode_obs(p, N, 1)),
        "obs_ranged": (wire.encode_obs(wire.Obs(3, 1, np.arange(8.0), True, None, budget=0.08, peers=[0, 2])),
                       lambda p: wire.decode_obs(p, N, 1)),
        "act": (wire.encode_act(wire.Act(3, 1, np.array([1.0, 0.1]))), lambda p: wire.decode_act(p, N, 1)),
        "act_report": (wire.encode_act(wire.Act(3, 1, np.array([1.0, 0.1]),
                                                report=wire.Telemetry(3, 1, np.zeros((0, 2)), [0, 2], 1, 2, 0.5, 3))),
                       lambda p: wire.decode_act(p, N, 1)),
        "telemetry": (wire.encode_telemetry(wire.Telemetry(3, 1, np.zeros((4, 2)), [0, 2])),
                      lambda p: wire.decode_telemetry(p, N, 1)),
        "state": (wire.encode_state(wire.State(3, 0.3, z2, z, z2, z2, z + 1, z + 1, np.zeros(N, np.int8), z2,
                                               [True] * N)), lambda p: wire.decode_state(p, N)),
        "event": (wire.encode_event(wire.Event(3, 0.3, "arrival", 1)), lambda p: wire.decode_event(p, N)),
        "meta": (wire.encode_meta(wire.Meta("r", N, 0.1, 0, "lockstep", ["echo"] * N, z2, z2 + 1, z + 1, z + 1, 10)),
                 wire.decode_meta),
        "end": (wire.encode_end(3, "done"), wire.decode_end),
        "rejoin": (wire.encode_rejoin([1, 2]), lambda p: wire.decode_rejoin(p, N)),
        "outcome": (wire.encode_outcome(wire.Outcome(3, 0.3, ["arrived"] * N, [True] * N, [False] * N, 0, 12, "done")),
                    lambda p: wire.decode_outcome(p, N)),
        "link_stats": (wire.encode_link_stats(wire.LinkStats(1.0, 3, [0, 1], [1, 2], [0, 0], [3, 4], [1, 1], [2, 3],
                                                              [0, 0], {"loss": 0.5}, stale=[0, 1], expired=[2, 0])),
                       lambda p: wire.decode_link_stats(p, N)),
        "radio_control": (wire.encode_radio_control({"loss": 0.5}), wire.decode_radio_control),
    }


def _mutations(payload: bytes):
    obj = msgpack.unpackb(payload, raw=False)
    yield b""
    yield b"\xc1\xff\x00"
    yield payload[: len(payload) // 2]
    yield msgpack.packb([1, 2, 3])
    yield b"\x00" * 10_000_000
    yield msgpack.packb({**obj, "v": 99})
    yield msgpack.packb({**obj, "t": "nope"})
    yield msgpack.packb({**obj, "extra": 1})
    for key, val in obj.items():
        if key in ("v", "t"):
            continue
        yield msgpack.packb({k: v for k, v in obj.items() if k != key})  # missing field
        for bad in ("x", None, 1.5e300, -1, 2**63 + 5, [1] * 3, b"\x00\x00\xf8\x7f" * 3, {"a": 1}, True):
            yield msgpack.packb({**obj, key: bad}, use_bin_type=True)
        if isinstance(val, (bytes, bytearray)) and len(val) >= 8:
            nan = bytearray(val)
            nan[:8] = np.array([np.nan]).tobytes() if len(val) % 8 == 0 else np.array([np.nan, np.nan], np.float32).tobytes()
            yield msgpack.packb({**obj, key: bytes(nan)}, use_bin_type=True)
            yield msgpack.packb({**obj, key: val[:-4]}, use_bin_type=True)


@pytest.mark.parametrize("kind", list(_valid()))
def test_decoders_accept_valid_and_reject_hostile(kind):
    payload, decode = _valid()[kind]
    decode(payload)  # the valid message goes through
    rejected = 0
    for bad in _mutations(payload):
        try:
            decode(bad)
        except wire.WireError:
            rejected += 1
        # anything else propagates and fails the test
    assert rejected > 10


def test_agent_id_and_key_must_match():
    act = wire.encode_act(wire.Act(0, 2, np.zeros(2)))
    with pytest.raises(wire.WireError, match="agent"):
        wire.decode_act(act, N, key_agent=1)
    with pytest.raises(wire.WireError, match="agent"):
        wire.decode_act(wire.encode_act(wire.Act(0, 7, np.zeros(2))), N)
    with pytest.raises(wire.WireError):
        wire.Keys.last_index("commgen/r/act/x")


def test_an_actions_report_is_the_telemetry_without_its_plan_and_is_checked_as_strictly():
    report = wire.Telemetry(3, 1, np.zeros((4, 2)), [0, 2, 3], late=1, rejected=2, compute_ms=0.5, shielded=3)
    back = wire.decode_act(wire.encode_act(wire.Act(3, 1, np.array([1.0, 0.1]), report=report)), N, 1)
    assert back.tick == 3 and back.action.tolist() == [1.0, 0.1]
    r = back.report
    assert (r.tick, r.agent, r.heard, r.late, r.rejected, r.compute_ms, r.shielded) == (3, 1, [0, 2, 3], 1, 2, 0.5, 3)
    assert r.plan.shape == (0, 2)  # a plan is the recorder's, on the telemetry key
    assert wire.decode_act(wire.encode_act(wire.Act(3, 1, np.zeros(2))), N, 1).report is None

    def forged(**report):
        body = {"v": wire.PROTOCOL_VERSION, "t": "act", "tick": 3, "agent": 1,
                "action": np.zeros(2).astype("<f8").tobytes(), "report": report}
        return msgpack.packb(body, use_bin_type=True)

    good = {"heard": [0], "late": 0, "rejected": 0, "compute_ms": 0.1, "shielded": 0}
    wire.decode_act(forged(**good), N, 1)
    for bad in ({**good, "heard": [9]}, {**good, "heard": list(range(N + 1))}, {**good, "late": -1},
                {**good, "compute_ms": float("nan")}, {**good, "plan": b""}, {"heard": [0]}):
        with pytest.raises(wire.WireError):
            wire.decode_act(forged(**bad), N, 1)


def test_ticks_and_counter():
    with pytest.raises(wire.WireError, match="stale"):
        wire.check_tick(3, 4)
    with pytest.raises(wire.WireError, match="future"):
        wire.check_tick(9, 4, ahead=1)
    c = wire.RejectCounter()
    c.add("act", wire.WireError("stale"))
    c.add("act", wire.WireError("stale"))
    assert c.total == 2 and c.as_dict() == {"act:stale": 2}


def test_radio_payload_is_padded_above_the_relay_exemption():
    assert len(wire.encode_radio(wire.Radio(0, 0, np.ones(1)))) >= wire.RADIO_MIN_PAYLOAD
    assert len(wire.encode_radio(wire.Radio(0, 0, np.ones(1)), "f2")) >= wire.RADIO_MIN_PAYLOAD


@pytest.mark.parametrize("dtype", ["f4", "f2"])
def test_radio_binary_layout_round_trip_and_trailer(dtype):
    msg = np.linspace(-3, 3, 16).astype(np.float32)
    raw = wire.encode_radio(wire.Radio(123456789, 3, msg), dtype)
    m = wire.decode_radio(raw, N, key_agent=3, dim=16)
    assert (m.tick, m.sender) == (123456789, 3)
    np.testing.assert_allclose(m.msg, msg, atol=0 if dtype == "f4" else 2e-3)
    assert m.msg.dtype == np.float32
    # the relay reads tick and sender from the end of anything that ends with the payload
    assert wire.radio_trailer(raw) == (123456789, 3)
    assert wire.radio_trailer(b"zenoh header bytes" + raw) == (123456789, 3)
    assert wire.radio_trailer(raw + b"x") is None and wire.radio_trailer(b"short") is None
    with pytest.raises(wire.WireError, match="agent"):
        wire.decode_radio(raw, N, key_agent=2)


def test_radio_decoder_rejects_hostile_layouts():
    good = wire.encode_radio(wire.Radio(5, 1, np.ones(8)))
    decode = lambda p: wire.decode_radio(p, N, 1)  # noqa: E731
    decode(good)
    t = wire.RADIO_TRAILER_BYTES
    trailer = wire._TRAILER
    bad = [b"", b"\x00" * 10, good[:-1], good[1:], b"\x00" * 10_000_000, msgpack.packb({"v": 1, "t": "radio"}),
           good[:-t] + trailer.pack(5, 1, 8, 0, 2, wire.RADIO_MAGIC),  # version
           good[:-t] + trailer.pack(5, 1, 8, 7, 1, wire.RADIO_MAGIC),  # dtype code
           good[:-t] + trailer.pack(5, 1, 0, 0, 1, wire.RADIO_MAGIC),  # no numbers
           good[:-t] + trailer.pack(5, 1, 999, 0, 1, wire.RADIO_MAGIC),  # more numbers than bytes
           good[:-t] + trailer.pack(2**50, 1, 8, 0, 1, wire.RADIO_MAGIC),  # tick
           good[:-t] + trailer.pack(5, 9, 8, 0, 1, wire.RADIO_MAGIC),  # sender out of range
           good[:-t] + trailer.pack(5, 2, 8, 0, 1, wire.RADIO_MAGIC),  # sender != key
           np.array([np.nan] * 8, np.float32).tobytes() + good[32:],  # NaN
           np.array([np.inf] * 8, np.float32).tobytes() + good[32:]]
    rng = np.random.default_rng(0)
    for _ in range(300):  # random bit flips and truncations never raise anything but WireError
        b = bytearray(good)
        for k in rng.integers(0, len(b), 3):
            b[k] ^= 1 << int(rng.integers(8))
        bad.append(bytes(b)[: int(rng.integers(0, len(b) + 1))])
    rejected = 0
    for p in bad:
        try:
            decode(p)
        except wire.WireError:
            rejected += 1
    assert rejected >= 15
    with pytest.raises(wire.WireError, match="shape"):
        wire.decode_radio(good, N, 1, dim=16)


def test_radio_numbers_checks_many_messages_at_once():
    payloads = [wire.encode_radio(wire.Radio(7, j, np.full(4, float(j)))) for j in range(3)]
    payloads.append(np.array([1, np.nan, 0, 0], np.float32).tobytes() + payloads[0][16:])
    heads = [wire.radio_header(p, N) for p in payloads]
    assert {(h.dim, h.code) for h in heads} == {(4, heads[0].code)}
    msgs, finite = wire.radio_numbers(payloads, 4, heads[0].code)
    assert msgs.shape == (4, 4) and msgs.dtype == np.float32
    np.testing.assert_array_equal(msgs[:3], np.repeat(np.arange(3.0), 4).reshape(3, 4))
    assert finite.tolist() == [True, True, True, False]
    empty, ok = wire.radio_numbers([], 4, heads[0].code)
    assert empty.shape == (0, 4) and ok.shape == (0,)


def test_run_ids_namespace_keys():
    a, b = wire.Keys("run-a"), wire.Keys("run-b")
    assert a.act(1) != b.act(1) and a.act(1).startswith("commgen/run-a/")
    with pytest.raises(ValueError):
        wire.Keys("bad/id")


def test_telemetry_without_the_filter_count_still_decodes():
    import msgpack

    tm = wire.Telemetry(tick=3, agent=1, plan=np.zeros((2, 2)), heard=[0], shielded=7)
    assert wire.decode_telemetry(wire.encode_telemetry(tm), 4).shielded == 7
    body = msgpack.unpackb(wire.encode_telemetry(tm), raw=False)
    del body["shielded"]  # a sender from before the field existed
    assert wire.decode_telemetry(msgpack.packb(body), 4).shielded == 0
