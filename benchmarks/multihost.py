"""A run across hosts, measured on network-namespace hosts (root): latency and scale.

    sudo .venv/bin/python benchmarks/multihost.py --count 500 --agents 64 --steps 100 --json results/multihost.json

1. **Latency** (ping-pong, one-way = round trip / 2, a 64-number message): the sensing plane
   (the runtime's low-latency TCP transport through the sensing router) and the radio plane
   (UDP through a relay and a radio router at loss 0), between two processes

   * on one host: both in namespace A, on loopback (the single-host runtime's paths);
   * across hosts: one in A, one in B (a veth pair): sensing from B over mutual TLS to A's
     router; radio B -> relay B -> radio router B ==TLS== radio router A -> relay A -> A.

   TLS as a run across hosts uses it (the run's own CA, mutual); user/password and access rules
   off (they check a session once, at its handshake).

2. **Scale**: N echo agents exchanging messages every tick, realtime 10 Hz, all on host A, then
   split N/2 on A and N/2 on B (``launch --remote-agents`` + ``join``): late actions and the
   delivered fraction from the outcome. Traffic stays inside the namespaces this script makes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import _netns  # noqa: E402

REPO = _netns.REPO
PY = sys.executable


# ------------------------------------------------------------------ latency
def _child(hosts, ns: str, fn) -> int:
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            hosts.enter(ns)
            fn()
            code = 0
        except BaseException:
            import traceback

            traceback.print_exc()
        finally:
            os._exit(code)
    return pid


def _router(listen, connect=(), radio=True, low_latency=False, tls=None):
    def body():
        import zenoh

        from commgen_swarm.runtime.zenoh_config import router_config

        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        with zenoh.open(router_config(listen, connect=list(connect), radio_buffers=radio, low_latency=low_latency,
                                      tls=tls)):
            stop.wait()
    return body


def _relay(upstream: int, port: int):
    def body():
        from commgen_swarm.runtime.radio import Relay

        relay = Relay(("127.0.0.1", upstream), [port], arm_after_s=0.0)
        signal.signal(signal.SIGTERM, lambda *_: relay.stop())
        relay.run()
        relay.close()
    return body


def _session(connect, radio: bool, tls):
    import zenoh

    from commgen_swarm.runtime.zenoh_config import session_config

    return zenoh.open(session_config(connect=connect, radio=radio, low_latency=not radio, tls=tls))


def _ponger(connect, radio: bool, tls):
    def body():
        import zenoh

        ses = _session(connect, radio, tls)
        kw = dict(reliability=zenoh.Reliability.BEST_EFFORT, congestion_control=zenoh.CongestionControl.DROP,
                  express=True)
        pub = ses.declare_publisher("bench/pong", **kw)
        ses.declare_subscriber("bench/ping", lambda s: pub.put(s.payload.to_bytes()))
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        stop.wait()
    return body


def _pinger(connect, radio: bool, tls, count: int, out: Path):
    def body():
        import zenoh

        ses = _session(connect, radio, tls)
        got, box = threading.Event(), {}

        def back(sample):
            box["t"] = time.perf_counter()
            got.set()

        kw = dict(reliability=zenoh.Reliability.BEST_EFFORT, congestion_control=zenoh.CongestionControl.DROP,
                  express=True)
        pub = ses.declare_publisher("bench/ping", **kw)
        ses.declare_subscriber("bench/pong", back)
        time.sleep(1.5)  # routes across both routers
        payload = np.zeros(64, np.float32).tobytes()
        lat = []
        for _ in range(count):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if got.wait(0.5):
                lat.append((box["t"] - t0) / 2)
            time.sleep(0.002)
        out.write_text(json.dumps(lat))
        ses.close()
    return body


def latency(hosts, count: int, work: Path) -> dict:
    from commgen_swarm.runtime.tls import make_run_tls, write_issued
    from commgen_swarm.runtime.zenoh_config import free_ports

    files, issued, _ = make_run_tls(work / "creds", "bench", _netns.A_ADDR, 1)
    router_tls = files.as_dict()
    cert, key = write_issued(Path(files.ca).parent, "host0", issued[0])
    host_tls = {"ca": files.ca, "cert": cert, "key": key}
    tcp, udp, ra, ra2, udp_b, rb = free_ports(6)  # free in the root namespace: the namespaces are empty
    a = _netns.A_ADDR
    infra = [  # A: sensing router, radio router, relay (2 ports: one per local end); B: radio router, relay
        _child(hosts, "A", _router([f"tcp/127.0.0.1:{tcp}", f"tls/{a}:7447"], radio=False, low_latency=True,
                                   tls=router_tls)),
        _child(hosts, "A", _router([f"udp/127.0.0.1:{udp}", f"tls/{a}:7448"], tls=router_tls)),
        _child(hosts, "A", _relay(udp, ra)),
        _child(hosts, "A", _relay(udp, ra2)),
    ]
    time.sleep(1.0)
    infra += [_child(hosts, "B", _router([f"udp/127.0.0.1:{udp_b}"], [f"tls/{a}:7448"], tls=host_tls)),
              _child(hosts, "B", _relay(udp_b, rb))]
    time.sleep(1.0)
    rows = {}
    cases = (
        ("sensing, one host", "A", [f"tcp/127.0.0.1:{tcp}"], "A", [f"tcp/127.0.0.1:{tcp}"], False),
        ("sensing, across hosts (TLS)", "A", [f"tcp/127.0.0.1:{tcp}"], "B", [f"tls/{a}:7447"], False),
        ("radio, one host", "A", [f"udp/127.0.0.1:{ra}"], "A", [f"udp/127.0.0.1:{ra2}"], True),
        ("radio, across hosts (TLS)", "A", [f"udp/127.0.0.1:{ra}"], "B", [f"udp/127.0.0.1:{rb}"], True),
    )
    try:
        for name, ns_a, ep_a, ns_b, ep_b, radio in cases:
            out = work / f"lat-{len(rows)}.json"
            pong = _child(hosts, ns_b, _ponger(ep_b, radio, host_tls))
            ping = _child(hosts, ns_a, _pinger(ep_a, radio, host_tls, count, out))
            os.waitpid(ping, 0)
            os.kill(pong, signal.SIGTERM)
            os.waitpid(pong, 0)
            lat = np.array(json.loads(out.read_text())) * 1e6
            rows[name] = {"n": int(lat.size), "p50_us": float(np.percentile(lat, 50)) if lat.size else None,
                          "p99_us": float(np.percentile(lat, 99)) if lat.size else None}
            print(f"{name:<30} n={lat.size:>5} p50 {rows[name]['p50_us']:7.0f} us  p99 {rows[name]['p99_us']:7.0f} us",
                  flush=True)
    finally:
        for pid in infra:
            os.kill(pid, signal.SIGTERM)
            os.waitpid(pid, 0)
    return rows


# ------------------------------------------------------------------ scale
def scale_run(hosts, n: int, steps: int, split: bool, work: Path, rep: int = 0) -> dict:
    out = work / f"scale-{n}-{'split' if split else 'one'}-{rep}"
    subprocess.run(["rm", "-rf", str(out)])
    argv = [PY, str(REPO / "tests" / "_netns.py"), "launch", str(out / "a"), "--echo", str(n),
            "--runtime", json.dumps({"mode": "realtime", "max_steps": steps}), "--timeout", "600"]
    if split:
        argv += ["--remote", f"{n // 2}-{n - 1}", "--listen", f"tls/{_netns.A_ADDR}:7447"]
    out.mkdir(parents=True, exist_ok=True)
    a = subprocess.Popen(hosts.exec("A", argv), cwd=REPO, stdout=open(out / "launch.log", "w"), stderr=subprocess.STDOUT)
    b = None
    if split:
        jf = out / "a" / "join" / "host0.json"
        while not jf.exists() and a.poll() is None:
            time.sleep(0.1)
        b = subprocess.Popen(hosts.exec("B", [PY, "-m", "commgen_swarm.cli", "join", f"tls/{_netns.A_ADDR}:7447",
                                              "--agents", f"{n // 2}-{n - 1}", "--credentials", str(jf),
                                              "--out", str(out / "b")]),
                             cwd=REPO, stdout=open(out / "join.log", "w"), stderr=subprocess.STDOUT)
    a.wait()
    if b is not None:
        try:
            b.wait(60)
        except subprocess.TimeoutExpired:
            b.terminate()
            b.wait(30)
    o = json.loads((out / "a" / "outcome.json").read_text())
    row = {"agents": n, "split": f"{n // 2} + {n - n // 2}" if split else f"{n} + 0", "steps": o["steps"],
           "late_actions": o["late_actions"], "actions_expected": o["actions_expected"],
           "late_pct": 100.0 * o["late_actions"] / max(o["actions_expected"], 1),
           "delivered_fraction": o["delivered_fraction"], "stall_ticks": o.get("stall_ticks")}
    print(f"{n} agents, {row['split']} (A + B): late {row['late_actions']}/{row['actions_expected']} "
          f"({row['late_pct']:.2f}%), delivered {row['delivered_fraction']:.3f}", flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--count", type=int, default=500, help="ping-pongs per latency case")
    ap.add_argument("--agents", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=1, help="scale runs of each kind (alternating)")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--skip-scale", action="store_true")
    ap.add_argument("--work", default="runs/multihost-bench")
    ap.add_argument("--json", default=None)
    ns = ap.parse_args(argv)
    why = _netns.why_not()
    if why:
        print(f"multihost benchmark: {why}", file=sys.stderr)
        return 2
    work = Path(ns.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    result = {}
    with _netns.Hosts(third=False) as hosts:
        if not ns.skip_latency:
            result["latency"] = latency(hosts, ns.count, work)
        if not ns.skip_scale:
            result["scale"] = [scale_run(hosts, ns.agents, ns.steps, split, work, rep)
                               for rep in range(ns.repeat) for split in (False, True)]
    if ns.json:
        Path(ns.json).parent.mkdir(parents=True, exist_ok=True)
        Path(ns.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
