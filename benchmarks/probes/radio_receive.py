"""What one radio message costs the receiving process, by the way its samples reach Python.

A router (the radio plane's UDP settings), one publisher process sending bursts of 63 radio
payloads (every 20 ms, one message per datagram: no relay in between) and one subscriber process
whose CPU time per received message is read from /proc. Subscriber variants:

  count      a direct Python callback per message that only counts (Zenoh + pyo3 + kernel)
  drain      a direct callback queuing the sample, the main thread checking it every 10 ms
             (what the agents do: payload bytes, trailer, key, header)
  ring       a RingChannel (no Python per message on Zenoh's threads), read every 10 ms
  ringdrain  the same, with the agents' checks
  bundle     one sample per burst carrying 31 length-prefixed payloads (what a hub that bundles a
             receiver's messages of a tick would send), queued and checked as ``drain`` does

    python benchmarks/probes/radio_receive.py --modes count,drain,ring,ringdrain [--bursts 200]

Measured here (2026-12-14, 2 cores, otherwise idle; 200-300 bursts, 3-4 runs of each): count
33-51, drain 27-46, ring 32, ringdrain 27-32 us per message. The ranges overlap: the CPU clock's
10 ms ticks and the machine's drift are as large as the differences. In the runtime
(``radio_ring_poll.patch``, in the history: ``git show 04a391e:benchmarks/probes/radio_ring_poll.patch``; rings polled every 5 ms) agent CPU fell 2-10% and the delivered
fraction slightly; see the README.

2026-12-25 (SA-CADRL 1.6 ms in ``bench`` that hour), two runs each: drain 50.8, 45.2; ring 34.1,
39.7; **bundle 19.4, 17.7 us per message** (31 messages in one sample: Zenoh's cost is paid per
sample, not per message; what remains is mostly the checks in Python, 31 per sample;
docs/RUNTIME_COST.md).
"""

from __future__ import annotations

import argparse
import collections
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

_HZ = os.sysconf("SC_CLK_TCK")
MODES = ("count", "drain", "ring", "ringdrain", "bundle")
BUNDLE = 31  # messages per bundle in ``bundle`` mode (what one receiver of 32 agents all-to-all hears a tick)


def _cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _HZ


def _router(port: int, stop) -> None:
    import zenoh

    from commgen_swarm.runtime.zenoh_config import router_config

    with zenoh.open(router_config([f"udp/127.0.0.1:{port}"])):
        stop.wait()


def _subscriber(port: int, mode: str, ready, stop, result) -> None:
    import zenoh

    from commgen_swarm.runtime import wire
    from commgen_swarm.runtime.zenoh_config import session_config

    ses = zenoh.open(session_config(radio=True, connect=[f"udp/127.0.0.1:{port}"]))
    count = [0]
    queued: collections.deque = collections.deque()

    def check(sample) -> None:
        raw = sample.payload.to_bytes()
        hdr = wire.radio_trailer(raw)
        str(sample.key_expr)
        wire.radio_header(raw, 64, key_agent=hdr[1])

    def check_bundle(sample) -> None:  # length-prefixed payloads in one sample
        raw = sample.payload.to_bytes()
        str(sample.key_expr)
        at, k = 0, 0
        while at < len(raw):
            size = int.from_bytes(raw[at:at + 2], "little")
            part = raw[at + 2:at + 2 + size]
            hdr = wire.radio_trailer(part)
            wire.radio_header(part, 64, key_agent=hdr[1])
            at, k = at + 2 + size, k + 1
        return k

    if mode == "count":
        handler = zenoh.handlers.Callback(lambda s: count.__setitem__(0, count[0] + 1), indirect=False)
    elif mode in ("drain", "bundle"):
        handler = zenoh.handlers.Callback(queued.append, indirect=False)
    else:
        handler = zenoh.handlers.RingChannel(4096)
    sub = ses.declare_subscriber("t/radio/*", handler)
    ready.set()
    while not stop.is_set():
        time.sleep(0.01)
        if mode == "drain":
            while queued:
                check(queued.popleft())
                count[0] += 1
        elif mode == "bundle":
            while queued:
                count[0] += check_bundle(queued.popleft())
        elif mode in ("ring", "ringdrain"):
            while (sample := sub.try_recv()) is not None:
                count[0] += 1
                if mode == "ringdrain":
                    check(sample)
    result.put(count[0])
    ses.close()


def _publisher(port: int, bursts: int, bundle: bool = False) -> None:
    import numpy as np
    import zenoh

    from commgen_swarm.runtime import wire
    from commgen_swarm.runtime.zenoh_config import session_config

    ses = zenoh.open(session_config(radio=True, connect=[f"udp/127.0.0.1:{port}"]))
    pubs = [ses.declare_publisher(f"t/radio/{j}", reliability=zenoh.Reliability.BEST_EFFORT, express=True)
            for j in range(63)]
    msgs = [wire.encode_radio(wire.Radio(0, j, np.zeros(16, np.float32))) for j in range(63)]
    time.sleep(1.0)  # routes in place
    if bundle:  # one sample of BUNDLE length-prefixed payloads per burst, as a bundling hub would send
        blob = b"".join(len(m).to_bytes(2, "little") + m for m in msgs[:BUNDLE])
        for _ in range(bursts):
            pubs[0].put(blob)
            time.sleep(0.02)
        time.sleep(0.5)
        ses.close()
        return
    for _ in range(bursts):
        for p, m in zip(pubs, msgs):
            p.put(m)
        time.sleep(0.02)
    time.sleep(0.5)
    ses.close()


def measure(mode: str, bursts: int) -> tuple[int, float]:
    """(messages received, subscriber CPU seconds while the publisher ran)."""
    from commgen_swarm.runtime.zenoh_config import free_ports

    port = free_ports(1)[0]
    stop, ready, result = mp.Event(), mp.Event(), mp.Queue()
    router = mp.Process(target=_router, args=(port, stop))
    router.start()
    time.sleep(0.8)
    sub = mp.Process(target=_subscriber, args=(port, mode, ready, stop, result))
    sub.start()
    if not ready.wait(10):
        raise RuntimeError("the subscriber did not come up")
    time.sleep(0.5)
    c0 = _cpu_s(sub.pid)
    pub = mp.Process(target=_publisher, args=(port, bursts, mode == "bundle"))
    pub.start()
    pub.join()
    c1 = _cpu_s(sub.pid)
    stop.set()
    n = result.get(timeout=10)
    sub.join()
    router.join()
    return n, c1 - c0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--bursts", type=int, default=200)
    args = ap.parse_args(argv)
    modes = args.modes.split(",")
    bad = [m for m in modes if m not in MODES]
    if bad:
        ap.error(f"unknown mode(s) {bad}; choose from {list(MODES)}")
    for mode in modes:
        n, cpu = measure(mode, args.bursts)
        per = BUNDLE if mode == "bundle" else 63
        print(f"{mode:10s} received {n:6d} of {per * args.bursts}, CPU {cpu:.2f} s, "
              f"{cpu / max(n, 1) * 1e6:.1f} us per message", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
