"""Where a run's late actions came from: a breakdown of the per-tick timing lines.

With ``COMMGEN_DEBUG_TIMING=1`` the world logs, per tick, when it started, its deadline and which
actions were missing; each agent logs when its observation arrived, how long its comm window
lasted and when its action was sent (one host: all on the same monotonic clock). This script
reads those logs and says, for every late action, whether it was *sent after the deadline* (the
agent decided too late) or *sent in time and arrived late* (the sensing plane delayed it), and how
the tick's time was spent: observation fan-out (first and last agent's arrival after the tick's
start), agents' send times, the world's deadline, and each action's trip from the agent's put to
the world's callback.

    # analyse a run folder made with COMMGEN_DEBUG_TIMING=1
    python benchmarks/late_actions.py RUN_DIR
    # or make one: 64 echo agents, all-to-all, realtime 10 Hz
    python benchmarks/late_actions.py --agents 64 --steps 150 [--radio-range-m 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

_WORLD = re.compile(r"tick (\d+) start ([\d.]+) obs_sent ([\d.]+) got (\d+)/(\d+) at ([\d.]+) "
                    r"deadline ([-\d.]+) late_start ([-\d.]+) (?:grace ([-\d.]+) )?missing (\[[^\]]*\])")
_ACT = re.compile(r"act (\d+) (\d+) ([\d.]+)$")
_AGENT = re.compile(r"tick (\d+) obs_at ([\d.]+) budget ([-\d.]+) window ([-\d.]+) "
                    r"deadline_in ([-\d.]+) heard (\d+) .*sent ([-\d.]+)")


def parse_world(lines) -> dict[int, dict]:
    """tick -> {start (monotonic s), deadline (s after start, moved by the tick's stall grace),
    grace (s), missing [agent ids], arrived {agent: monotonic s its action reached the world's
    callback}}."""
    out: dict[int, dict] = {}
    arrived: dict[int, dict[int, float]] = {}
    for line in lines:
        m = _WORLD.match(line)
        if m:
            grace = float(m[9] or 0.0)
            out[int(m[1])] = {"start": float(m[2]), "deadline": float(m[7]) + grace, "grace": grace,
                              "missing": ast.literal_eval(m[10])}
            continue
        a = _ACT.match(line)
        if a:
            arrived.setdefault(int(a[1]), {})[int(a[2])] = float(a[3])
    for t, w in out.items():
        w["arrived"] = arrived.get(t, {})
    return out


def parse_agent(lines) -> dict[int, dict]:
    """tick -> {obs_at (monotonic s), window (s), sent (s after obs_at)} of one agent."""
    out = {}
    for line in lines:
        m = _AGENT.match(line)
        if m:
            out[int(m[1])] = {"obs_at": float(m[2]), "window": float(m[4]), "sent": float(m[7])}
    return out


def breakdown(world: dict[int, dict], agents: dict[int, dict[int, dict]]) -> dict:
    """The report (times in ms after each tick's start): late actions by cause, observation
    fan-out, send times, deadlines. ``agents``: agent id -> :func:`parse_agent` of its log."""
    causes: Counter = Counter()
    late_margin, first_obs, last_obs, sends, deadlines, transit = [], [], [], [], [], []
    for t, w in world.items():
        obs_ms, dl = [], w["deadline"] * 1e3
        deadlines.append(dl)
        for i, rows in agents.items():
            r = rows.get(t)
            if r is None:
                continue
            obs = (r["obs_at"] - w["start"]) * 1e3
            obs_ms.append(obs)
            sends.append(obs + r["sent"] * 1e3)
            if i in w.get("arrived", {}):  # agent's put -> world's callback (one clock)
                transit.append((w["arrived"][i] - r["obs_at"] - r["sent"]) * 1e3)
        if obs_ms:
            first_obs.append(min(obs_ms))
            last_obs.append(max(obs_ms))
        for i in w["missing"]:
            r = agents.get(i, {}).get(t)
            if r is None:
                causes["no action logged (no observation, or the agent was gone)"] += 1
                continue
            sent = (r["obs_at"] - w["start"]) * 1e3 + r["sent"] * 1e3
            causes["sent after the deadline" if sent > dl else "sent in time, arrived late"] += 1
            late_margin.append(dl - sent)

    def pct(xs):
        return [round(float(v), 1) for v in np.percentile(xs, [50, 90, 99])] if xs else None

    return {
        "ticks": len(world), "late_actions": int(sum(causes.values())), "causes": dict(causes),
        "ticks_with_late": int(sum(1 for w in world.values() if w["missing"])),
        "stall_ticks": int(sum(1 for w in world.values() if w.get("grace", 0.0) > 0.0)),
        "stall_grace_ms": round(1e3 * sum(w.get("grace", 0.0) for w in world.values()), 1),
        "obs_first_ms_p50_p90_p99": pct(first_obs), "obs_last_ms_p50_p90_p99": pct(last_obs),
        "sent_ms_p50_p90_p99": pct(sends), "deadline_ms_p50": pct(deadlines)[0] if deadlines else None,
        "late_margin_ms_p50_p90_p99": pct(late_margin),
        "action_transit_ms_p50_p90_p99": pct(transit),
    }


def analyse(run_dir: Path) -> dict:
    logs = Path(run_dir) / "logs"
    world_log = logs / "world.log"
    if not world_log.exists():
        raise FileNotFoundError(f"{world_log} not found: is {run_dir} a run folder?")
    world = parse_world(world_log.read_text().splitlines())
    if not world:
        raise ValueError(f"no timing lines in {world_log}: run with COMMGEN_DEBUG_TIMING=1")
    agents = {}
    for f in logs.glob("agent*.log"):
        m = re.fullmatch(r"agent(\d+)\.log", f.name)
        if m:
            agents[int(m[1])] = parse_agent(f.read_text().splitlines())
    return breakdown(world, agents)


def _print(rep: dict) -> None:
    print(f"{rep['late_actions']} late actions in {rep['ticks_with_late']} of {rep['ticks']} ticks; "
          f"{rep['stall_ticks']} ticks' deadlines moved by host stalls ({rep['stall_grace_ms']} ms in all)")
    for cause, k in sorted(rep["causes"].items(), key=lambda x: -x[1]):
        print(f"  {k:6d}  {cause}")
    print("ms after the tick's start (p50 / p90 / p99 over ticks or actions):")
    print(f"  first agent's observation {rep['obs_first_ms_p50_p90_p99']}, "
          f"last agent's {rep['obs_last_ms_p50_p90_p99']}")
    print(f"  actions sent {rep['sent_ms_p50_p90_p99']}; world's deadline (p50) {rep['deadline_ms_p50']}")
    if rep["action_transit_ms_p50_p90_p99"]:
        print(f"  an action's trip, agent's put -> world's callback: {rep['action_transit_ms_p50_p90_p99']} ms")
    if rep["late_margin_ms_p50_p90_p99"]:
        print(f"  late ones: deadline minus send time {rep['late_margin_ms_p50_p90_p99']}")


def _launch(args) -> Path:
    os.environ["COMMGEN_DEBUG_TIMING"] = "1"  # before the runtime's modules read it
    os.environ.setdefault("XDG_CONFIG_HOME", tempfile.mkdtemp())
    root = Path(__file__).resolve().parents[1]
    sys.path[:0] = [str(root), str(root / "tests")]
    from _runtime_helpers import lanes, make_spec
    from commgen_swarm.world.launcher import Launcher

    out = Path(tempfile.mkdtemp(prefix="late_actions_"))
    net = {"radio_range_m": args.radio_range_m} if args.radio_range_m is not None else None
    spec = make_spec(lanes(args.agents, length=200.0, gap=2.0), ["echo"] * args.agents, out, network=net,
                     runtime={"mode": "realtime", "speed": 1.0, "max_steps": args.steps,
                              "low_latency": not args.usual_transport})
    res = Launcher(spec, record=False, quiet=True, wall_timeout_s=300).launch()
    o = res.outcome or {}
    print(f"run {out}: late {o.get('late_actions')} / {o.get('actions_expected')}, "
          f"delivered {o.get('delivered_fraction')}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", nargs="?", help="a run folder made with COMMGEN_DEBUG_TIMING=1")
    ap.add_argument("--agents", type=int, default=64, help="without RUN_DIR: launch this many echo agents")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--radio-range-m", type=float, default=None)
    ap.add_argument("--usual-transport", action="store_true",
                    help="sensing plane on Zenoh's usual transport (runtime.low_latency false)")
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)
    run_dir = Path(args.run_dir) if args.run_dir else _launch(args)
    try:
        rep = analyse(run_dir)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    _print(rep)
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
