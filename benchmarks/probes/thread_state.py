"""Probe: what a direct Zenoh callback costs per message with and without keeping the receive
thread's Python state (commgen_swarm.runtime.foreign_threads).

    .venv/bin/python benchmarks/probes/thread_state.py          # both, alternately, twice

One process, a publisher and a subscriber session over loopback TCP, 20,000 puts of 84 bytes
(a 16-number radio payload's size) to a direct callback; prints process CPU per message.
"""

from __future__ import annotations

import subprocess
import sys
import time

PORT = 17448


def _one(keep: bool) -> float:
    import zenoh

    from commgen_swarm.runtime.foreign_threads import keep_thread_state

    def conf(**kw):
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        for k, v in kw.items():
            c.insert_json5(k, v)
        return c

    a = zenoh.open(conf(**{"listen/endpoints": f'["tcp/127.0.0.1:{PORT}"]'}))
    b = zenoh.open(conf(**{"connect/endpoints": f'["tcp/127.0.0.1:{PORT}"]', "listen/endpoints": "[]"}))
    count = [0]

    def cb(_sample):
        if keep:
            keep_thread_state()
        count[0] += 1

    b.declare_subscriber("probe/**", zenoh.handlers.Callback(cb, indirect=False))
    time.sleep(0.5)
    pub = a.declare_publisher("probe/x")
    t0 = time.process_time()
    for k in range(20_000):
        pub.put(b"x" * 84)
        if k % 50 == 0:
            time.sleep(0.001)
    time.sleep(0.5)
    return (time.process_time() - t0) / max(count[0], 1) * 1e6


def main() -> int:
    if len(sys.argv) > 1:  # a child: one measurement (a fresh process each, so no state is kept over)
        print(f"{_one(sys.argv[1] == 'keep'):.1f}", flush=True)
        sys.stdout.flush()
        import os

        os._exit(0)
    for _ in range(2):
        for mode in ("new", "keep"):
            out = subprocess.run([sys.executable, __file__, mode], capture_output=True, text=True, timeout=120)
            label = "state kept" if mode == "keep" else "state made per call"
            print(f"{label:>20}: {out.stdout.strip() or out.stderr.strip()[-200:]} us of CPU per message")
    return 0


if __name__ == "__main__":
    sys.exit(main())
