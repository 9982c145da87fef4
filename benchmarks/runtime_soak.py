"""95% radio loss for minutes: the radio sessions stay up and the agents keep acting every tick.

    .venv/bin/python benchmarks/runtime_soak.py [--duration 120] [--loss 0.95] [--agents 4] [--json F]

Runs ``--agents`` echo agents (all-to-all radio messages every tick) in realtime mode at 10 Hz for
``--duration`` seconds of wall time, with per-receiver loss ``--loss`` on the radio plane (the
lossy UDP relay between every agent's radio session and the radio router). Agents drive along
lanes long enough that nobody arrives, so every agent must act on every tick.

Reports:

* **sessions**: each agent declares a liveliness token on its *radio* session (through the lossy
  relay); a monitor process on the sensing plane records every PUT/DELETE of those tokens. A
  session that expired under loss shows as a DELETE while its agent is still up
  (``radio_tokens_lost``); the world counts the same (``radio_sessions_lost``).
* **acting**: late or missing actions per agent (the world holds the last command and counts
  each), out of one action per agent per tick;
* **delivered**: the fraction of (receiver, sender, tick) messages heard within their tick's comm
  window (the world's count from telemetry), and the relay's own datagram counters
  (delivered / sent on the relay -> agent leg; Zenoh frames passed unharmed: handshake,
  keep-alive, declarations).

Exit code 0 when no radio session was lost and every agent acted in at least 99% of ticks.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _runtime_helpers import lanes, make_spec  # noqa: E402
from commgen_swarm.world.launcher import Launcher  # noqa: E402


def _monitor(spec) -> int:
    """Extra child: liveliness events of the radio sessions and the relay's last counters, written
    to ``<out>/soak_monitor.json`` after every change (it may be stopped at any moment)."""
    import zenoh

    from commgen_swarm.runtime import wire
    from commgen_swarm.runtime.zenoh_config import session_config

    keys = wire.Keys(spec.run_id)
    path = Path(spec.out_dir) / "soak_monitor.json"
    state = {"events": [], "link_stats": None, "t0": time.monotonic()}
    agent_up: set[int] = set()

    def dump() -> None:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, path)

    def on_alive(sample) -> None:
        """One subscriber for every role, so events come in order: an agent leaving undeclares
        its sensing token first, and a radio token that goes down while its agent is still up
        is a radio session lost."""
        try:
            role, i = wire.Keys.alive_role(sample.key_expr)
        except wire.WireError:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        if role == "agent":
            (agent_up.add if up else agent_up.discard)(i)
        elif role == "radio":
            state["events"].append({"t": time.monotonic() - state["t0"], "agent": i,
                                    "kind": "up" if up else ("lost" if i in agent_up else "down")})
            dump()

    def on_stats(sample) -> None:
        try:
            ls = wire.decode_link_stats(sample.payload.to_bytes(), spec.n)
        except wire.WireError:
            return
        state["link_stats"] = {f: sum(getattr(ls, f)) for f in (
            "up_sent", "up_dropped", "down_sent", "down_dropped", "down_delivered", "exempt")}
        state["link_stats"]["tick"] = ls.tick
        dump()

    import signal
    import threading

    ended, stop = [], threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())  # the launcher stops extras at the end
    ses = zenoh.open(session_config(**spec.session_kwargs("operator")))  # the run's observer credential
    ses.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True)
    ses.declare_subscriber(keys.radio_stats, on_stats)
    ses.declare_subscriber(keys.end, lambda s: ended.append(time.monotonic() - state["t0"]))
    while not ended and not stop.is_set():
        stop.wait(0.1)
    state["end_t"] = ended[0] if ended else None
    stop.wait(0.3)  # the relay's last counters
    dump()
    # no graceful session close: the process exits right after (os._exit), and closing can take
    # longer than the launcher's grace for extra children
    return 0


def run_soak(duration_s: float = 120.0, loss: float = 0.95, agents: int = 4, out: Path | None = None,
             comm_window_ms: float = 40.0, seed: int = 0) -> dict:
    """One soak run; returns the summary (see the module docstring)."""
    out = Path(out or tempfile.mkdtemp(prefix="soak-"))
    steps = max(1, int(round(duration_s / 0.1)))
    cases = lanes(agents, length=max(30.0, 1.0 * duration_s * 1.2 + 10.0), gap=3.0)
    spec = make_spec(cases, ["echo"] * agents, out / "run", seed=seed,
                     network={"loss": loss, "seed": seed, "comm_window_ms": comm_window_ms},
                     runtime={"mode": "realtime", "speed": 1.0, "max_steps": steps})
    t0 = time.monotonic()
    res = Launcher(spec, record=False, quiet=True, wall_timeout_s=duration_s + 120.0,
                   extra_children=[("monitor", _monitor)]).launch()
    wall = time.monotonic() - t0
    o = res.outcome or {}
    mon_path = out / "run" / "soak_monitor.json"
    mon = json.loads(mon_path.read_text()) if mon_path.exists() else {"events": [], "link_stats": None}
    # a radio token that goes down after the world's end message is the agent shutting down: its
    # sensing and radio tokens travel different routers, so their DELETEs may come in either order
    end_t = mon.get("end_t")
    downs = [e for e in mon["events"] if e["kind"] == "lost" and (end_t is None or e["t"] < end_t)]
    ups = {e["agent"] for e in mon["events"] if e["kind"] == "up"}
    ls = mon.get("link_stats") or {}
    ticks = o.get("steps", 0)
    late = o.get("late_per_agent", [ticks] * agents)
    summary = {
        "agents": agents, "loss": loss, "duration_s": duration_s, "wall_s": round(wall, 1),
        "loop_wall_s": o.get("loop_wall_s"), "ticks": ticks, "reason": o.get("reason"),
        "radio_sessions_up": sorted(ups), "radio_sessions_lost": o.get("radio_sessions_lost"),
        "radio_tokens_lost": len(downs),
        "late_per_agent": late, "actions_expected": o.get("actions_expected"),
        "acted_fraction_min": (1.0 - max(late) / ticks) if ticks else 0.0,
        "delivered_fraction": o.get("delivered_fraction"),
        "heard": o.get("heard"), "heard_expected": o.get("heard_expected"),
        "relay_delivered_over_sent": (ls["down_delivered"] / ls["down_sent"]) if ls.get("down_sent") else None,
        "relay": ls, "children": res.children,
        "radio_losses": o.get("radio_losses"),  # configured vs overload losses (the launcher's outcome)
    }
    summary["ok"] = bool(ticks == steps and len(ups) == agents and not downs
                         and not any(summary["radio_sessions_lost"] or [1])
                         and summary["acted_fraction_min"] >= 0.99)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="wall-clock seconds (realtime 10 Hz)")
    ap.add_argument("--loss", type=float, default=0.95)
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--comm-window-ms", type=float, default=40.0)
    ap.add_argument("--json", default=None)
    ns = ap.parse_args(argv)
    os.environ.setdefault("XDG_CONFIG_HOME", tempfile.mkdtemp())
    with tempfile.TemporaryDirectory() as tmp:
        s = run_soak(ns.duration, ns.loss, ns.agents, Path(tmp), ns.comm_window_ms)
    print(json.dumps({k: v for k, v in s.items() if k != "children"}))
    df, rel = s["delivered_fraction"], s["relay_delivered_over_sent"]
    print(f"{s['agents']} agents, loss {s['loss']}, {s['ticks']} ticks in {s['loop_wall_s'] or 0:.1f} s: "
          f"radio sessions up {len(s['radio_sessions_up'])}/{s['agents']}, lost {sum(s['radio_sessions_lost'] or [0])}, "
          f"tokens lost {s['radio_tokens_lost']}; late actions per agent {s['late_per_agent']} "
          f"(acted in >= {100 * s['acted_fraction_min']:.1f}% of ticks); delivered "
          f"{'-' if df is None else f'{df:.4f}'} in window, relay {'-' if rel is None else f'{rel:.4f}'} "
          f"(1 - loss = {1 - s['loss']:.2f}); {'OK' if s['ok'] else 'FAILED'}")
    if ns.json:
        Path(ns.json).write_text(json.dumps(s, indent=1))
    return 0 if s["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
