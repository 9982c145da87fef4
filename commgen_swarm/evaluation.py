"""Closed-loop evaluation in the batched simulator.

``run_episodes`` rolls a batch of cases to the end with a mix of policies (each agent is
assigned a policy by name) and returns the per-agent metrics of :meth:`Simulator.agent_metrics`.
``summarize`` turns them into the rates reported in the paper (success = fraction of agents that
reach their goal without collision, collision, time-out) with mean and std over episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from commgen_swarm.policies.base import Policy
from commgen_swarm.simulator import Cases, SimConfig, Simulator, WorldState


@dataclass
class EpisodeResult:
    """metrics: dict of [B, N] arrays; assignment: [B, N] policy names; steps: steps run."""

    metrics: dict[str, np.ndarray]
    assignment: np.ndarray
    steps: int


def assignment_array(assignment, batch_size: int, num_agents: int) -> np.ndarray:
    """Broadcast a policy assignment ([N] or [B, N] of names, or one name) to [B, N]."""
    arr = np.asarray(assignment, dtype=object)
    if arr.ndim == 0:
        arr = np.full((num_agents,), arr.item(), dtype=object)
    if arr.ndim == 1:
        if arr.shape[0] != num_agents:
            raise ValueError(f"assignment names {arr.shape[0]} agents, the cases have {num_agents}")
        arr = np.broadcast_to(arr, (batch_size, num_agents))
    if arr.shape != (batch_size, num_agents):
        raise ValueError(f"assignment must be [N] or [B, N] = {(batch_size, num_agents)}, got {arr.shape}")
    return np.array(arr, dtype=object)


def rollout(
    sim: Simulator,
    policies: Mapping[str, Policy],
    assignment: np.ndarray,
    on_step: Callable[[WorldState, np.ndarray], None] | None = None,
    after_step: Callable[[WorldState], None] | None = None,
    max_steps: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Step ``sim`` until every agent is done (or max_steps). assignment: [B, N] policy names.
    on_step(state_before, actions) is called before each step, after_step(state) after it. Returns the number of steps."""
    masks = {name: assignment == name for name in policies}
    unknown = set(np.unique(assignment)) - set(policies)
    if unknown:
        raise ValueError(f"no policy given for {sorted(unknown)}")
    for name, policy in policies.items():
        if masks[name].any():
            policy.reset(sim.state, masks[name], sim.config)
    limit = max_steps if max_steps is not None else sim.max_steps()
    steps = 0
    while not sim.done and steps < limit:
        actions = np.zeros(sim.state.position.shape)
        for name, policy in policies.items():
            mask = masks[name] & sim.state.active
            if mask.any():
                out = policy.act(sim.state, masks[name])
                actions = np.where(mask[..., None], out, actions)
        if on_step is not None:
            on_step(sim.state, actions)
        sim.step(actions)
        if after_step is not None:
            after_step(sim.state)
        steps += 1
        if progress is not None:
            progress(steps)
    return steps


def run_to_end(
    sim: Simulator,
    policies: Mapping[str, Policy],
    assignment: np.ndarray,
    max_steps: int | None = None,
    compact_below: float = 0.5,
) -> tuple[dict[str, np.ndarray], int]:
    """Step ``sim`` until every agent is done (or max_steps) and return (per-agent metrics [B, N]
    of :meth:`Simulator.agent_metrics`, steps run).

    Same outcome as :func:`rollout`, faster: when every policy can follow a smaller batch (has
    ``select_episodes(index)``), the finished episodes are dropped from the simulator and the
    policies once fewer than ``compact_below`` of the batch is still running, so the last long
    episodes run alone. Policies must give each episode's outcome independently of the others
    in its batch (the learned policy's noise is keyed per episode, the experts are deterministic).
    """
    b = sim.state.batch_size
    assignment = assignment_array(assignment, b, sim.state.num_agents)
    unknown = set(np.unique(assignment)) - set(policies)
    if unknown:
        raise ValueError(f"no policy given for {sorted(unknown)}")
    masks = {name: assignment == name for name in policies}
    for name, policy in policies.items():
        if masks[name].any():
            policy.reset(sim.state, masks[name], sim.config)
    can_compact = all(hasattr(p, "select_episodes") for p in policies.values())
    limit = max_steps if max_steps is not None else sim.max_steps()
    rows = np.arange(b)              # original episode of each row of the current batch
    finished: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    steps = 0
    while not sim.done and steps < limit:
        active = sim.state.active
        actions = np.zeros(sim.state.position.shape)
        for name, policy in policies.items():
            mask = masks[name] & active
            if mask.any():
                actions = np.where(mask[..., None], policy.act(sim.state, masks[name]), actions)
        sim.step(actions)
        steps += 1
        live = ~sim.episode_done
        if can_compact and live.sum() < compact_below * len(rows) and live.any():
            done_rows = np.flatnonzero(~live)
            metrics = sim.agent_metrics()
            finished.append((rows[done_rows], {k: v[done_rows] for k, v in metrics.items()}))
            keep = np.flatnonzero(live)
            sim = sim.subset(keep)
            for policy in policies.values():
                policy.select_episodes(keep)
            masks = {k: v[keep] for k, v in masks.items()}
            rows = rows[keep]
    finished.append((rows, sim.agent_metrics()))
    out = {k: np.empty((b,) + v.shape[1:], dtype=v.dtype) for k, v in finished[-1][1].items()}
    for index, metrics in finished:
        for k, v in metrics.items():
            out[k][index] = v
    return out, steps


def run_episodes(
    cases: Cases,
    policies: Mapping[str, Policy],
    assignment,
    sim_config: SimConfig | None = None,
    progress: bool = False,
    chunk_size: int | None = None,
    description: str = "episodes",
) -> EpisodeResult:
    """Run every case to the end. Cases are stepped together in chunks of ``chunk_size`` episodes
    (default: all at once). Returns per-agent metrics [B, N]."""
    b, n = cases.batch_size, cases.num_agents
    assign = assignment_array(assignment, b, n)
    chunk = chunk_size or b
    parts, total_steps = [], 0
    bar = _progress_bar(b, description) if progress else None
    for lo in range(0, b, chunk):
        sl = slice(lo, min(lo + chunk, b))
        metrics, steps = run_to_end(Simulator(cases.select(sl), sim_config), policies, assign[sl])
        total_steps += steps
        parts.append(metrics)
        if bar is not None:
            bar.update(sl.stop - sl.start)
    if bar is not None:
        bar.close()
    metrics = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return EpisodeResult(metrics=metrics, assignment=assign, steps=total_steps)


def summarize(result: EpisodeResult, agents: np.ndarray | str | None = None) -> dict[str, float]:
    """Rates over agents, mean and std over episodes.

    agents: None (all agents), a policy name (only agents running it), or a [B, N] bool mask.
    Keys: success, collision, timeout (+ _std), time_to_goal (mean over successful agents, + _std),
    path_length, min_separation (min over agents per episode, then mean), episodes, agents.
    """
    m = result.metrics
    if agents is None:
        sel = np.ones(m["success"].shape, dtype=bool)
    elif isinstance(agents, str):
        sel = result.assignment == agents
    else:
        sel = np.asarray(agents, dtype=bool)
    per_ep = sel.sum(axis=1)
    keep = per_ep > 0
    out: dict[str, float] = {"episodes": int(keep.sum()), "agents": int(sel.sum())}
    for key in ("success", "collision", "timeout"):
        rate = (m[key] & sel).sum(axis=1)[keep] / per_ep[keep]
        out[key] = float(rate.mean()) if rate.size else float("nan")
        out[key + "_std"] = float(rate.std()) if rate.size else float("nan")
    ttg = m["time_to_goal"][sel & m["success"]]
    out["time_to_goal"] = float(np.mean(ttg)) if ttg.size else float("nan")
    out["time_to_goal_std"] = float(np.std(ttg)) if ttg.size else float("nan")
    out["path_length"] = float(np.mean(m["path_length"][sel])) if sel.any() else float("nan")
    sep = np.where(sel, m["min_separation"], np.inf).min(axis=1)[keep]
    sep = sep[np.isfinite(sep)]
    out["min_separation"] = float(np.mean(sep)) if sep.size else float("nan")
    return out


def format_table(rows: list[dict], columns: list[tuple[str, str]] | None = None) -> str:
    """A plain-text table: rows of summaries with a 'label' key."""
    columns = columns or [
        ("success", "success"), ("collision", "collision"), ("timeout", "time-out"),
        ("time_to_goal", "time to goal [s]"),
    ]
    header = ["setting"] + [title for _, title in columns] + ["episodes"]
    lines = []
    for row in rows:
        cells = [str(row.get("label", ""))]
        for key, _ in columns:
            mean, std = row.get(key, float("nan")), row.get(key + "_std", float("nan"))
            cells.append(f"{mean:.3f} ± {std:.3f}")
        cells.append(str(row.get("episodes", "")))
        lines.append(cells)
    widths = [max(len(r[i]) for r in [header] + lines) for i in range(len(header))]
    fmt = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths))
    return "\n".join([fmt(header), fmt(["-" * w for w in widths])] + [fmt(r) for r in lines])


def _progress_bar(total: int, description: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=description, unit="ep", leave=False, dynamic_ncols=True)


def _one_thread_per_worker() -> None:
    """Worker processes share the cores: one thread each for torch and for NumPy's BLAS (two
    2-thread processes on two cores slow each other down many times over, their threads spin)."""
    from commgen_swarm.compute import set_compute_threads

    set_compute_threads(1)


def _run_chunk(args):
    make_policies, cases, assignment, sim_config = args
    return run_episodes(cases, make_policies(), assignment, sim_config).metrics


def run_episodes_parallel(
    cases: Cases,
    make_policies: Callable[[], Mapping[str, Policy]],
    assignment,
    sim_config: SimConfig | None = None,
    workers: int = 2,
    chunk_size: int | None = None,
    progress: bool = False,
    description: str = "episodes",
) -> EpisodeResult:
    """Like :func:`run_episodes`, with chunks of episodes spread over ``workers`` processes.
    ``make_policies`` (picklable, e.g. a functools.partial) builds the policies in each worker.
    Results are in case order and independent of ``workers`` and ``chunk_size`` (default: one
    chunk per worker, the batch stepped together being what makes evaluation fast)."""
    import multiprocessing as mp

    b, n = cases.batch_size, cases.num_agents
    assign = assignment_array(assignment, b, n)
    chunk_size = chunk_size or max(1, -(-b // max(1, workers)))
    bounds = [(lo, min(lo + chunk_size, b)) for lo in range(0, b, chunk_size)]
    tasks = [(make_policies, cases.select(slice(lo, hi)), assign[lo:hi], sim_config) for lo, hi in bounds]
    bar = _progress_bar(b, description) if progress else None
    parts = []
    if workers <= 1:
        for t, (lo, hi) in zip(tasks, bounds):
            parts.append(_run_chunk(t))
            if bar is not None:
                bar.update(hi - lo)
    else:
        make_policies()  # in this process once: forked workers inherit its imports (torch: ~2 s each time)
        with mp.get_context("fork").Pool(workers, initializer=_one_thread_per_worker) as pool:
            for part, (lo, hi) in zip(pool.imap(_run_chunk, tasks), bounds):
                parts.append(part)
                if bar is not None:
                    bar.update(hi - lo)
    if bar is not None:
        bar.close()
    metrics = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return EpisodeResult(metrics=metrics, assignment=assign, steps=-1)
