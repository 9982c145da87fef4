"""Property-based fuzz of every wire decoder and key parser (hypothesis): whatever the bytes or the
key, a receiver sees a value or a :class:`~commgen_swarm.runtime.wire.WireError`, never another exception.

Sized for CI (a few hundred examples per property, a few seconds in all); the long run is
``benchmarks/fuzz_wire.py``."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from commgen_swarm.runtime import wire
from test_runtime_wire import N, _valid

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
VALID = _valid()
VALID["radio"] = (wire.encode_radio(wire.Radio(3, 1, np.ones(16))), lambda p: wire.decode_radio(p, N, 1))

# msgpack values of every type a decoder may meet in a field
_scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(allow_nan=True),
                     st.text(max_size=12), st.binary(max_size=80))
_values = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=6),
                                                         st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                       max_leaves=12)


def _only_wire_errors(decode, payload) -> None:
    try:
        decode(payload)
    except wire.WireError:
        pass


@pytest.mark.parametrize("kind", sorted(VALID))
@FUZZ
@given(data=st.binary(max_size=600))
def test_random_bytes_give_only_wire_errors(kind, data):
    _only_wire_errors(VALID[kind][1], data)


@pytest.mark.parametrize("kind", sorted(VALID))
@FUZZ
@given(data=st.data())
def test_mutated_valid_payloads_give_only_wire_errors(kind, data):
    """Bytes of a valid payload flipped, cut or extended."""
    payload = bytearray(VALID[kind][0])
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        at = data.draw(st.integers(0, max(len(payload) - 1, 0)))
        if op == "flip" and payload:
            payload[at] ^= data.draw(st.integers(1, 255))
        elif op == "cut":
            del payload[at:at + data.draw(st.integers(1, 16))]
        else:
            payload[at:at] = data.draw(st.binary(min_size=1, max_size=16))
    _only_wire_errors(VALID[kind][1], bytes(payload))


@pytest.mark.parametrize("kind", sorted(k for k in VALID if k != "radio"))
@FUZZ
@given(data=st.data())
def test_valid_maps_with_hostile_fields_give_only_wire_errors(kind, data):
    """A valid message's map with some fields replaced by any msgpack value (or removed, or added)."""
    obj = msgpack.unpackb(VALID[kind][0], raw=False)
    for _ in range(data.draw(st.integers(1, 4))):
        key = data.draw(st.sampled_from(sorted(obj) + ["extra"]))
        if data.draw(st.booleans()):
            obj[key] = data.draw(_values)
        else:
            obj.pop(key, None)
    _only_wire_errors(VALID[kind][1], msgpack.packb(obj, use_bin_type=True))


@FUZZ
@given(tail=st.text(max_size=10))
def test_key_index_takes_ascii_digits_only(tail):
    key = f"commgen/r/radio/{tail}"
    last = key.rsplit("/", 1)[-1]  # the tail may hold a "/" itself
    try:
        index = wire.Keys.last_index(key)
    except wire.WireError:
        assert not (last.isascii() and last.isdigit() and 1 <= len(last) <= 6)
        return
    assert last.isascii() and last.isdigit() and index == int(last)


@FUZZ
@given(role=st.one_of(st.sampled_from(wire.ROLES), st.text(max_size=8)), tail=st.text(max_size=8))
def test_liveliness_key_parser_takes_ascii_digits_only(role, tail):
    parts = f"commgen/r/alive/{role}/{tail}".split("/")
    try:
        got = wire.Keys.alive_role("/".join(parts))
    except wire.WireError:
        return
    assert got == (parts[-2], int(parts[-1])) and parts[-2] in wire.ROLES
    assert parts[-1].isascii() and parts[-1].isdigit()


@pytest.mark.parametrize("tail", ["²", "١", "٣", "𝟙", "3\n", "+3", "-1", " 3", "1234567", ""])
def test_unicode_and_other_non_ascii_indices_are_rejected(tail):
    with pytest.raises(wire.WireError):
        wire.Keys.last_index(f"commgen/r/telemetry/{tail}")
    with pytest.raises(wire.WireError):
        wire.Keys.alive_role(f"commgen/r/alive/agent/{tail}")


def test_guard_counts_what_a_callback_rejects_and_lets_nothing_escape():
    counter = wire.RejectCounter()

    def handler(x):
        if x == 1:
            raise wire.WireError("stale")
        if x == 2:
            raise ValueError("int() of a Unicode digit")
        return x

    cb = counter.guard("radio", handler)
    assert cb(0) == 0 and cb(1) is None and cb(2) is None
    assert counter.as_dict() == {"radio:internal": 1, "radio:stale": 1}
