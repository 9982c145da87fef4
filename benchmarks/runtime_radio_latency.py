"""Radio-plane latency: one-way p50/p99 of a 64-number message, with and without the relay.

    .venv/bin/python benchmarks/runtime_radio_latency.py --count 1000

Two radio sessions (Zenoh client, UDP, batching off, the runtime's radio settings) reach one
router either directly or through the lossy relay (loss 0, its own process), once with the
relay's default (``coalesce_ms`` 0: a receive round's datagrams forwarded at once) and once
holding bursts up to 2 ms (``coalesce_ms`` 2: a lone datagram waits the full hold).
A pings B, B answers; one-way latency = round trip / 2. Also the sensing plane (TCP to the
router) for reference, with Zenoh's usual transport and with the low-latency one the runtime uses
(``runtime.low_latency``, a router of its own).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time

import numpy as np


def _relay_child(upstream: int, ports: list[int], coalesce_ms: float | None = None) -> None:
    from commgen_swarm.runtime.radio import Relay
    from commgen_swarm.runtime.config import NetworkSection

    net = NetworkSection() if coalesce_ms is None else NetworkSection(coalesce_ms=coalesce_ms)
    relay = Relay(("127.0.0.1", upstream), ports, net)
    signal.signal(signal.SIGTERM, lambda *_: relay.stop())
    relay.run()
    relay.close()
    os._exit(0)


def measure(endpoints_a, endpoints_b, radio: bool, count: int, low_latency: bool = False) -> np.ndarray:
    import zenoh

    from commgen_swarm.runtime.zenoh_config import session_config

    a = zenoh.open(session_config(connect=endpoints_a, radio=radio, low_latency=low_latency))
    b = zenoh.open(session_config(connect=endpoints_b, radio=radio, low_latency=low_latency))
    got = threading.Event()
    box = {}

    def pong(sample):
        pub_b.put(sample.payload.to_bytes())

    def back(sample):
        box["t"] = time.perf_counter()
        got.set()

    kw = dict(reliability=zenoh.Reliability.BEST_EFFORT, congestion_control=zenoh.CongestionControl.DROP,
              express=True)
    pub_a = a.declare_publisher("bench/ping", **kw)
    pub_b = b.declare_publisher("bench/pong", **kw)
    subs = [b.declare_subscriber("bench/ping", pong), a.declare_subscriber("bench/pong", back)]
    time.sleep(0.5)
    payload = np.zeros(64, np.float32).tobytes()
    out = []
    for _ in range(count):
        got.clear()
        t0 = time.perf_counter()
        pub_a.put(payload)
        if got.wait(0.5):
            out.append((box["t"] - t0) / 2)
        time.sleep(0.002)
    for s in subs:
        s.undeclare()
    a.close()
    b.close()
    return np.array(out) * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--json", default=None)
    ns = ap.parse_args(argv)
    from commgen_swarm.runtime.zenoh_config import free_ports

    tcp, udp, ra, rb, ra0, rb0, tcp_ll = free_ports(7)
    pid = os.fork()
    if pid == 0:
        import zenoh

        from commgen_swarm.runtime.zenoh_config import router_config

        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        with zenoh.open(router_config([f"tcp/127.0.0.1:{tcp}", f"udp/127.0.0.1:{udp}"])):
            stop.wait()
        os._exit(0)
    llpid = os.fork()
    if llpid == 0:  # the runtime's sensing router: low-latency transport
        import zenoh

        from commgen_swarm.runtime.zenoh_config import router_config

        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        with zenoh.open(router_config([f"tcp/127.0.0.1:{tcp_ll}"], radio_buffers=False, low_latency=True)):
            stop.wait()
        os._exit(0)
    rpid = os.fork()
    if rpid == 0:
        _relay_child(udp, [ra, rb], coalesce_ms=2.0)
    rpid0 = os.fork()
    if rpid0 == 0:
        _relay_child(udp, [ra0, rb0], coalesce_ms=0.0)
    try:
        time.sleep(1.0)
        rows = {}
        for name, ea, eb, radio in (
            ("sensing: TCP via router", [f"tcp/127.0.0.1:{tcp}"], [f"tcp/127.0.0.1:{tcp}"], False),
            ("sensing: TCP via router, low latency", [f"tcp/127.0.0.1:{tcp_ll}"], [f"tcp/127.0.0.1:{tcp_ll}"], False),
            ("radio: UDP via router", [f"udp/127.0.0.1:{udp}"], [f"udp/127.0.0.1:{udp}"], True),
            ("radio: UDP via relay (0) + router", [f"udp/127.0.0.1:{ra0}"], [f"udp/127.0.0.1:{rb0}"], True),
            ("radio: UDP via relay (2 ms) + router", [f"udp/127.0.0.1:{ra}"], [f"udp/127.0.0.1:{rb}"], True),
        ):
            lat = measure(ea, eb, radio, ns.count, low_latency=name.endswith("low latency"))
            rows[name] = {"n": int(lat.size), "p50_us": float(np.percentile(lat, 50)),
                          "p99_us": float(np.percentile(lat, 99))}
            print(f"{name:<38} n={lat.size:>5} p50 {rows[name]['p50_us']:7.0f} us  p99 {rows[name]['p99_us']:7.0f} us",
                  flush=True)
        if ns.json:
            with open(ns.json, "w") as f:
                json.dump(rows, f, indent=1)
    finally:
        for p in (rpid0, rpid, llpid, pid):
            os.kill(p, signal.SIGTERM)
            os.waitpid(p, 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
