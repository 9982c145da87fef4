"""CPU time of a run's processes, by role and by thread, from ``/proc`` (Linux).

:func:`snapshot` reads every thread's user + system time of the given processes; two snapshots
taken while a run is steady give :func:`breakdown`: cores used and CPU milliseconds per
agent-tick (CPU time / (agents x ticks)) for each role (agent, relay, router, world, ...) and,
within a role, for each kind of thread (Python's main thread, Zenoh's rx/tx/net/... runtime
threads; a thread's kind is its name without the digits Zenoh numbers them with). The
benchmark ``benchmarks/runtime_scale.py`` prints it (``--cpu``)."""

from __future__ import annotations

import os
import re

_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
_DIGITS = re.compile(r"[-_:]?\d+$")


def thread_kind(name: str) -> str:
    """A thread's kind: its name less a trailing number (``rx-3`` -> ``rx``); empty -> ``?``."""
    name = name.strip()
    return _DIGITS.sub("", name) or name or "?"


def _cpu_s(stat: str) -> tuple[str, float]:
    """(thread name, user + system seconds) from one ``/proc/.../stat`` line."""
    head, tail = stat.rsplit(")", 1)
    fields = tail.split()
    return head.split("(", 1)[1], (int(fields[11]) + int(fields[12])) / _CLK_TCK


def process_threads(pid: int) -> dict[str, float]:
    """Thread kind -> CPU seconds summed over the process's live threads (empty if it is gone).
    The main thread is named ``main`` whatever the process calls itself."""
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                name, cpu = _cpu_s(f.read())
        except (OSError, IndexError, ValueError):
            continue
        kind = "main" if tid == str(pid) else thread_kind(name)
        out[kind] = out.get(kind, 0.0) + cpu
    return out


def snapshot(processes) -> dict[int, tuple[str, dict[str, float]]]:
    """``processes``: (pid, role) pairs -> pid -> (role, thread kind -> CPU seconds)."""
    return {pid: (role, process_threads(pid)) for pid, role in processes}


def breakdown(before: dict, after: dict, wall_s: float, agents: int, ticks: float) -> dict:
    """CPU between two snapshots of the same processes (those in both): per role ``cores``
    (CPU seconds over ``wall_s``), ``ms_per_agent_tick`` (CPU ms over ``agents x ticks``),
    ``processes``, and ``threads`` (kind -> ms per agent-tick). ``total`` sums the roles."""
    if wall_s <= 0 or agents <= 0 or ticks <= 0:
        raise ValueError(f"breakdown needs wall_s, agents and ticks > 0 (got {wall_s}, {agents}, {ticks})")
    roles: dict[str, dict] = {}
    per = 1e3 / (agents * ticks)
    for pid, (role, late) in after.items():
        if pid not in before:
            continue
        early = before[pid][1]
        r = roles.setdefault(role, {"cpu_s": 0.0, "processes": 0, "threads": {}})
        r["processes"] += 1
        for kind, cpu in late.items():
            d = max(cpu - early.get(kind, 0.0), 0.0)
            r["cpu_s"] += d
            r["threads"][kind] = r["threads"].get(kind, 0.0) + d
    out = {}
    for role, r in sorted(roles.items()):
        out[role] = {"processes": r["processes"], "cores": r["cpu_s"] / wall_s,
                     "ms_per_agent_tick": r["cpu_s"] * per,
                     "threads": {k: v * per for k, v in sorted(r["threads"].items(), key=lambda kv: -kv[1])
                                 if v * per >= 0.005}}
    total = sum(r["cpu_s"] for r in roles.values())
    out["total"] = {"processes": sum(r["processes"] for r in roles.values()), "cores": total / wall_s,
                    "ms_per_agent_tick": total * per, "threads": {}}
    return out


def format_breakdown(b: dict) -> str:
    """One line per role: cores, ms per agent-tick, and its costliest thread kinds."""
    lines = []
    for role, r in b.items():
        threads = ", ".join(f"{k} {v:.2f}" for k, v in list(r["threads"].items())[:6])
        lines.append(f"  {role:<8} x{r['processes']:<3} {r['cores']:5.2f} cores {r['ms_per_agent_tick']:6.3f} "
                     f"ms/agent-tick" + (f"  ({threads})" if threads else ""))
    return "\n".join(lines)
