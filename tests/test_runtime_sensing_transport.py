"""The sensing plane's low-latency transport: when a run may use it, that what it relies on holds
(the installed Zenoh passes messages of the size the rule allows), and that a run works either way."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.runtime import wire
from commgen_swarm.runtime.zenoh_config import LOW_LATENCY_MAX_BYTES, free_ports, router_config, session_config
from commgen_swarm.world.launcher import Launcher


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_payload_bound_agrees_with_the_decoders_limits():
    kinds = ("obs", "meta", "outcome", "link_stats", "telemetry")
    assert wire.sensing_payload_bound(wire.MAX_AGENTS) == max(wire.LIMITS[k] for k in kinds)
    assert wire.LIMITS["state"] < wire.LIMITS["obs"]  # the observation carries the state


def test_which_runs_ask_for_it(tmp_path):
    assert make_spec(lanes(64), ["echo"] * 64, tmp_path).sensing_low_latency()
    assert not make_spec(lanes(64), ["echo"] * 64, tmp_path, runtime={"low_latency": False}).sensing_low_latency()
    big = make_spec(lanes(300), ["noncooperative"] * 300, tmp_path)
    assert wire.sensing_payload_bound(300) > LOW_LATENCY_MAX_BYTES and not big.sensing_low_latency()
    assert make_spec(lanes(240), ["noncooperative"] * 240, tmp_path).sensing_low_latency()
    with pytest.raises(ValueError, match="radio plane"):
        session_config(radio=True, low_latency=True)
    with pytest.raises(ValueError, match="sensing router"):
        router_config(["tcp/127.0.0.1:1"], low_latency=True)  # radio_buffers=True: the radio router


def _largest_message_probe() -> dict:
    """In a fresh interpreter (a child forked after this process opened Zenoh, as earlier tests
    do, would hang in ``zenoh.open``): the payload sizes a low-latency subscriber got through a
    low-latency router."""
    import zenoh

    (port,) = free_ports(1)
    ep = [f"tcp/127.0.0.1:{port}"]
    router = zenoh.open(router_config(ep, radio_buffers=False, low_latency=True))
    a = zenoh.open(session_config(connect=ep, low_latency=True))
    b = zenoh.open(session_config(connect=ep, low_latency=True))
    c = zenoh.open(session_config(connect=ep))  # a client on the usual transport
    sizes = [10, wire.sensing_payload_bound(240), LOW_LATENCY_MAX_BYTES]
    try:
        got, done = [], threading.Event()

        def on(sample):
            got.append(len(sample.payload.to_bytes()))
            if len(got) == len(sizes):
                done.set()

        b.declare_subscriber("t/ll", on)
        time.sleep(0.5)
        pub = a.declare_publisher("t/ll")
        for n in sizes:
            pub.put(b"x" * n)
        done.wait(5.0)
        ok = list(got)
        # too large for one batch: dropped (at the sender, or at the router on reassembly) while
        # the links live on
        c.put("t/ll", b"y" * 200_000)
        pub.put(b"y" * 40_000)
        time.sleep(0.3)
        c.put("t/ll", b"z" * 7)
        pub.put(b"z" * 8)
        time.sleep(0.5)
        return {"sizes": sizes, "got": ok, "after": got[len(ok):]}
    finally:
        for s in (a, b, c, router):
            s.close()


def test_the_largest_allowed_message_passes_a_low_latency_router():
    here = Path(__file__).resolve().parent
    r = subprocess.run([sys.executable, "-c", "import json, test_runtime_sensing_transport as t; "
                        "print(json.dumps(t._largest_message_probe()))"],
                       cwd=here, env={**os.environ, "PYTHONPATH": f"{here}{os.pathsep}{here.parent}"},
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["sizes"][1] <= LOW_LATENCY_MAX_BYTES  # the largest run that asks for it fits
    assert out["got"] == out["sizes"]
    assert sorted(out["after"]) == [7, 8]


@pytest.mark.parametrize("low_latency", [True, False])
def test_a_run_works_with_either_transport(tmp_path, low_latency):
    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path / "run", network={"comm_window_ms": 120.0},
                     runtime={"max_steps": 20, "low_latency": low_latency})
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=60).launch()
    out = result.outcome
    assert out["steps"] == 20 and out["late_actions"] == 0 and out["delivered_fraction"] > 0.9
    assert (tmp_path / "run" / "recording.rrd").stat().st_size > 0
    assert child_pids() == []
