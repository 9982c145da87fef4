"""Runtime scale: tick rate, late actions, start-up time and memory for N agent processes.

    .venv/bin/python benchmarks/runtime_scale.py --agents 8,16,32,64 --steps 30 [--policy echo]
        [--radio-range-m 10] [--loss 0.2] [--comm-window-ms 40] [--pause 10]
        [--json results/runtime_scale.json] [--png results/runtime_scale.png]
    .venv/bin/python benchmarks/runtime_scale.py --agents 32,64 --policy commgen --steps 150 \
        --runtime-set radio_bundle_ms=2      # bundled radio (docs/RUNTIME.md); alternate with plain runs
    .venv/bin/python benchmarks/runtime_scale.py --plot results/runtime_scale.json [more.json ...]
        --png results/runtime_scale.png      # plot saved rows again, no new run

Realtime mode at 10 Hz (dt 0.1 s, speed 1): the world ticks on the wall clock and an action that
misses its tick's deadline is late (the last command is held). ``echo`` agents exchange a 16-number
message every tick through the lossy relay (loss 0 unless ``--loss``): all-to-all, or with
``--radio-range-m`` only within that range (agents stand on lanes 2 m apart, so a 10 m range
hears up to 10 peers). ``commgen`` agents run the learned policy (``--checkpoint``, default the
shipped one) on the same messages' path; ``noncooperative`` agents send none. ``delivered`` is the fraction of the
expected (receiver, sender) messages heard within their tick's comm window. Memory: RSS and PSS
(proportional set size: shared pages split between the processes that map them -- the
fork-shared imports count once) of the agent processes, sampled mid-run. ``load`` is the
machine's 1-minute load average before the run (the CPUs are shared; read figures beside it).
``late %`` counts actions that missed their tick's deadline; ``no grace`` adds those taken only
because a host stall the world saw moved the deadline (``runtime.stall_grace``; ``grace
ticks/ms``: how many ticks' deadlines moved, by how much in all). ``overload``: the fraction of
the expected messages lost to the machine rather than to the configured loss model (the outcome's
``radio_losses``; a warning follows when it passes 2%). After the table, each run's CPU per
agent-tick by role and thread kind (``commgen_swarm.runtime.cpu_cost``, two snapshots of ``/proc`` while
the run is steady; docs/RUNTIME_COST.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from _runtime_helpers import lanes, make_spec  # noqa: E402
from commgen_swarm.runtime import cpu_cost  # noqa: E402
from commgen_swarm.runtime.radio_losses import describe, overloaded  # noqa: E402
from commgen_swarm.runtime.config import STARTED_FILE  # noqa: E402
from commgen_swarm.scenario import DEFAULT_CHECKPOINT  # noqa: E402
from commgen_swarm.world.launcher import Launcher  # noqa: E402


def _mem_kb(pid: int) -> tuple[int, int]:
    rss = pss = 0
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Rss:"):
                    rss = int(line.split()[1])
                elif line.startswith("Pss:"):
                    pss = int(line.split()[1])
    except OSError:
        pass
    return rss, pss


class StallProbe:
    """A thread that sleeps ``period_s`` at a time, at the world's CPU priority, and keeps how
    late each sleep woke: the machine's scheduling stalls during a run, to read the late actions
    beside (a stall of the whole VM delays every process at once and shows up here too). 5 ms:
    few enough wake-ups not to weigh on what it measures, short beside a 100 ms tick."""

    def __init__(self, period_s: float = 0.005) -> None:
        self.period_s = period_s
        self.gaps: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(self.period_s)
            now = time.monotonic()
            self.gaps.append(now - last - self.period_s)
            last = now

    def __enter__(self) -> StallProbe:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def summary(self) -> dict:
        if not self.gaps:
            return {"stall_p999_ms": None, "stall_max_ms": None}
        g = np.sort(np.asarray(self.gaps)) * 1e3
        return {"stall_p999_ms": float(g[int(0.999 * (len(g) - 1))]), "stall_max_ms": float(g[-1])}


class CpuWindow:
    """Two CPU snapshots of the run's processes (:mod:`commgen_swarm.runtime.cpu_cost`), taken while it
    is steady: 1.5 s after every process is up (the world's ``started`` file) and 1.5 s before
    the run's last tick is due (``run_s`` of wall time after that)."""

    MARGIN_S = 1.5

    def __init__(self, run_s: float, started: Path) -> None:
        self.run_s, self.started = run_s, started
        self.t_up = self.t0 = self.t1 = None
        self.before = self.after = None

    def poll(self, children, now: float) -> None:
        if self.t_up is None:
            if self.started.exists():
                self.t_up = now
            return
        procs = [(c.pid, c.name if c.role == "router" else c.role) for c in children if c.rc is None]
        if self.before is None and now > self.t_up + self.MARGIN_S:
            self.before, self.t0 = cpu_cost.snapshot(procs), now
        elif self.after is None and self.before is not None and now > self.t_up + self.run_s - self.MARGIN_S:
            self.after, self.t1 = cpu_cost.snapshot(procs), now

    def result(self, n: int, period_s: float) -> dict | None:
        if self.after is None or self.t1 - self.t0 < 1.0:
            return None
        wall = self.t1 - self.t0
        return {"wall_s": wall, **cpu_cost.breakdown(self.before, self.after, wall, n, wall / period_s)}


def run(n: int, steps: int, policy: str, out: Path, network: dict | None = None,
        checkpoint: str | None = None, runtime: dict | None = None) -> dict:
    spec = make_spec(lanes(n, length=200.0, gap=2.0), [policy] * n, out, network=network,
                     runtime={"mode": "realtime", "speed": 1.0, "max_steps": steps, "startup_timeout_s": 120,
                              **(runtime or {})},
                     checkpoint=checkpoint if policy == "commgen" else None)
    load = os.getloadavg()[0]
    samples: list[tuple[int, int]] = []
    last = [0.0]
    cpu = CpuWindow(steps * spec.dt / spec.runtime.speed, out / STARTED_FILE)

    def poll(children):
        now = time.monotonic()
        cpu.poll(children, now)
        if now - last[0] > 1.0 and not samples:
            last[0] = now
            agents = [c for c in children if c.role == "agent" and c.rc is None]
            if len(agents) == n and (out / "logs").exists():
                samples.extend(_mem_kb(c.pid) for c in agents)

    t0 = time.monotonic()
    with StallProbe() as probe:
        res = Launcher(spec, record=False, quiet=True, wall_timeout_s=max(300.0, 120.0 + 0.2 * steps),
                       on_poll=poll).launch()
    o = res.outcome or {}
    mem = [s for s in samples if s[0]]
    error = None
    if o.get("reason") not in ("max_steps", "done"):  # keep why, before the run folder goes
        try:
            error = (out / "logs" / "world.log").read_text().strip().splitlines()[-3:]
        except OSError:
            error = ["no world log"]
    return {
        "agents": n, "policy": policy, "steps": o.get("steps"), "tick_rate_hz": o.get("tick_rate_hz"),
        "late_fraction": o.get("late_actions", 0) / max(o.get("actions_expected", 1), 1),
        "late_actions": o.get("late_actions"), "actions": o.get("actions_expected"),
        "agents_up_s": res.timings.get("agents_up_s"), "delivered_fraction": o.get("delivered_fraction"),
        "rss_mb_per_agent": (sum(m[0] for m in mem) / len(mem) / 1024) if mem else None,
        "pss_mb_per_agent": (sum(m[1] for m in mem) / len(mem) / 1024) if mem else None,
        "late_per_tick": o.get("late_per_tick"), "radio_rejoins": o.get("radio_rejoins"),
        "stall_ticks": o.get("stall_ticks"), "stall_grace_s": o.get("stall_grace_s"),
        "late_without_grace_fraction": (o.get("late_actions", 0) + (o.get("late_without_grace") or 0))
        / max(o.get("actions_expected", 1), 1),
        "wall_s": time.monotonic() - t0, "reason": o.get("reason"), "load": load,
        "network": network or {}, "runtime": runtime or {}, "error": error, **probe.summary(),
        "cpu": cpu.result(n, spec.dt / spec.runtime.speed), "radio_losses": o.get("radio_losses"),
        "overload_fraction": (o.get("radio_losses") or {}).get("overload_fraction"),
    }


def _label(rows: list[dict]) -> str:
    net = (rows[0].get("network") or {}) if rows else {}
    rng = net.get("radio_range_m")
    policy = rows[0].get("policy", "echo") if rows else "echo"
    return ((f"radio range {rng:g} m" if rng else "all-to-all") + (f", loss {net['loss']:g}" if net.get("loss") else "")
            + ("" if policy == "echo" else f", {policy} agents"))


def plot(groups: list[tuple[str, list[dict]]], png: str) -> None:
    """Late-action percentage and delivered fraction vs number of agent processes: every run a
    dot, one line per group of rows (e.g. all-to-all and with a radio range) through the medians."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_late, ax_del) = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (label, rows) in enumerate(groups):
        rows = [r for r in rows if r.get("steps")]  # failed runs have no figures
        color = f"C{k}"
        for ax, get in ((ax_late, lambda r: 100 * r["late_fraction"]),
                        (ax_del, lambda r: r["delivered_fraction"] if r["delivered_fraction"] is not None
                         else float("nan"))):
            ax.plot([r["agents"] for r in rows], [get(r) for r in rows], "o", color=color, alpha=0.5, ms=4)
            sizes = sorted({r["agents"] for r in rows})  # a line through each N's median run
            ax.plot(sizes, [float(np.median([get(r) for r in rows if r["agents"] == n])) for n in sizes],
                    "-", color=color, label=label)
    ax_late.axhline(0.5, color="gray", ls=":", lw=1, label="goal: 0.5% late")
    ax_late.set(xlabel="agent processes", ylabel="late actions (%)", title="actions after the tick's deadline")
    ax_del.set(xlabel="agent processes", ylabel="fraction", ylim=(0, 1.05),
               title="messages heard within their comm window")
    for ax in (ax_late, ax_del):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("swarm runtime at 10 Hz (realtime) on this machine", fontsize=10)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)
    print(f"plot: {png}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", default="8,16,32,64")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--policy", default="echo", choices=["echo", "noncooperative", "commgen"])
    ap.add_argument("--checkpoint", default=str(ROOT / DEFAULT_CHECKPOINT),
                    help="commgen policy: the checkpoint folder (default: the shipped one)")
    ap.add_argument("--radio-range-m", type=float, default=None, help="radio range (default: all-to-all)")
    ap.add_argument("--loss", type=float, default=None, help="per-receiver radio loss")
    ap.add_argument("--comm-window-ms", type=float, default=None)
    ap.add_argument("--runtime-set", action="append", metavar="FIELD=VALUE",
                    help="set a field of the run's runtime section (repeatable), e.g. radio_idle=false")
    ap.add_argument("--coalesce-ms", type=float, default=None,
                    help="network.coalesce_ms: the relay holds a receiver's burst this long (fewer wake-ups)")
    ap.add_argument("--radio-poll-ms", type=float, default=None,
                    help="runtime.radio_poll_ms (default: the runtime's)")
    ap.add_argument("--pause", type=float, default=5.0, help="seconds between runs (shared CPUs)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each N (the spread is the figure)")
    ap.add_argument("--json", default=None, help="write the rows here")
    ap.add_argument("--png", default=None, help="plot late actions and delivered fraction vs N here")
    ap.add_argument("--plot", nargs="+", default=None, metavar="JSON",
                    help="no run: plot rows saved by --json (one line per file) to --png")
    ns = ap.parse_args(argv)
    if ns.policy == "commgen" and not (Path(ns.checkpoint) / "config.json").is_file():
        ap.error(f"--checkpoint {ns.checkpoint}: no commgen checkpoint there (config.json missing)")
    if ns.plot:
        if not ns.png:
            ap.error("--plot needs --png")
        groups = []
        for path in ns.plot:
            try:
                rows = json.loads(Path(path).read_text())
            except (OSError, ValueError) as e:
                ap.error(f"cannot read {path}: {e}")
            if not isinstance(rows, list) or not rows:
                ap.error(f"{path} holds no rows")
            groups.append((_label(rows), rows))
        plot(groups, ns.png)
        return 0
    network = {k: v for k, v in (("radio_range_m", ns.radio_range_m), ("loss", ns.loss),
                                 ("comm_window_ms", ns.comm_window_ms), ("coalesce_ms", ns.coalesce_ms))
               if v is not None}
    runtime = {} if ns.radio_poll_ms is None else {"radio_poll_ms": ns.radio_poll_ms}
    for item in ns.runtime_set or []:  # runtime.<field>=<value>, e.g. radio_idle=false
        key, _, value = item.partition("=")
        runtime[key] = yaml.safe_load(value)
    os.environ.setdefault("XDG_CONFIG_HOME", tempfile.mkdtemp())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        sizes = [int(x) for x in ns.agents.split(",") for _ in range(max(ns.repeat, 1))]
        for k, n in enumerate(sizes):
            if k:
                time.sleep(ns.pause)
            row = run(n, ns.steps, ns.policy, Path(tmp) / f"n{n}_{k}", network, ns.checkpoint, runtime)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"{'N':>4} {'tick Hz':>8} {'late %':>7} {'no grace':>8} {'up s':>6} {'delivered':>9} {'RSS MB':>7} "
          f"{'PSS MB':>7} {'load':>5} {'stall p99.9/max ms':>19} {'grace ticks/ms':>14} {'overload':>8}")
    for r in rows:
        f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
        grace_ms = None if r.get("stall_grace_s") is None else 1e3 * r["stall_grace_s"]
        print(f"{r['agents']:>4} {f(r['tick_rate_hz'], '.2f'):>8} {100 * r['late_fraction']:>7.3f} "
              f"{100 * r.get('late_without_grace_fraction', r['late_fraction']):>8.3f} "
              f"{f(r['agents_up_s'], '.2f'):>6} {f(r['delivered_fraction'], '.3f'):>9} "
              f"{f(r['rss_mb_per_agent'], '.0f'):>7} {f(r['pss_mb_per_agent'], '.1f'):>7} {r['load']:>5.1f} "
              f"{f(r.get('stall_p999_ms'), '.1f'):>9}/{f(r.get('stall_max_ms'), '.1f'):<9}"
              f"{f(r.get('stall_ticks'), 'd'):>5}/{f(grace_ms, '.0f'):<8} {f(r.get('overload_fraction'), '.3f'):>8}")
    for r in rows:
        if overloaded(r.get("radio_losses")):
            print(f"warning: {r['agents']} agents: {r['overload_fraction']:.3f} of the expected messages were lost "
                  f"to overload, not to the configured network model ({describe(r['radio_losses'])})")
    for r in rows:
        if r.get("cpu"):
            b = {k: v for k, v in r["cpu"].items() if k != "wall_s"}
            print(f"CPU, {r['agents']} {r['policy']} agents, {r['cpu']['wall_s']:.1f} s of the run "
                  f"(ms per agent-tick; per thread kind):\n{cpu_cost.format_breakdown(b)}")
    if ns.json:
        Path(ns.json).write_text(json.dumps(rows, indent=1))
    if ns.png:
        plot([(_label(rows), rows)], ns.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
