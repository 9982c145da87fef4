"""What the radio hub's decisions and bundles cost per tick, without sockets.

``BundleHub`` (``runtime.radio_bundle_ms``) takes every sender's message of a tick, decides it for
every receiver and packs each receiver's bundle; this feeds it N synthetic messages a tick for 20
ticks and prints the time per tick and per (message, receiver) pair, for no loss, loss 0.2 and a
10 m radio range (agents 2 m apart on a line).

    .venv/bin/python benchmarks/probes/hub_cost.py [--agents 64]

2026-12-25: 64 agents, 11.7 / 10.5 / 4.0 ms a tick before each message was framed once for all
its bundles and the draw skipped where the loss model has nothing to draw; 3.8 / 4.8 / 1.9 after.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from commgen_swarm.runtime import wire
from commgen_swarm.runtime.config import NetworkSection
from commgen_swarm.runtime.radio import LossDecider, _Counters
from commgen_swarm.runtime.radio_hub import BundleHub


def one_setting(n: int, net: dict, ticks: int = 20) -> float:
    """Seconds of hub time per tick of ``n`` talkers under the radio settings ``net``."""
    decide = LossDecider(list(range(n)), NetworkSection(**net), seed=7, horizon=1000)
    hub = BundleHub(decide, [_Counters() for _ in range(n)], range(n), n, 0.002)
    msgs = [[wire.encode_radio(wire.Radio(t, j, np.ones(16)), "f2") for j in range(n)] for t in range(ticks)]
    pos = np.stack([np.arange(n) * 2.0, np.zeros(n)], axis=1)
    t0 = time.perf_counter()
    for t in range(ticks):
        decide.set_tick(t, pos, now=float(t))
        for j in range(n):
            hub.take(j, msgs[t][j], now=float(t))
        hub.flush(float(t) + 1e-3)
    return (time.perf_counter() - t0) / ticks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", type=int, default=64)
    n = ap.parse_args().agents
    for net in ({}, {"loss": 0.2}, {"radio_range_m": 10.0}):
        dt = one_setting(n, net)
        print(f"{net or 'no loss'}: {dt * 1e3:.2f} ms a tick of {n} agents ({dt / (n * (n - 1)) * 1e6:.2f} us a pair)")


if __name__ == "__main__":
    main()
