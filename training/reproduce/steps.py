"""The pipeline's steps, each a list of units: collect the data, train, Table I, communication
dropout, guidance sweep, real-robot-style execution; and the evaluation they share."""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from commgen_swarm.executor import ExecutorConfig
from commgen_swarm.resources import shipped_checkpoint
from commgen_swarm.simulator import Cases, SimConfig
from commgen_swarm.training.reproduce.experiments import (
    Budget, DEFAULT_TRAIN_YAML, METHOD, Method, method_unavailable, METHODS, UNTRAINED
)
from commgen_swarm.training.reproduce.units import Units


# =========================================================================== policies
def build_policies(learner: dict) -> dict:
    """{"learner": the evaluated policy, "noncooperative": go-to-goal agents}; runs in workers.

    learner: {"type": "commgen"|"bc"|"expert", "checkpoint", "name", "options", "executor", "shield"
    (experts: behind the local safety filter)}."""
    import torch

    from commgen_swarm.policies.noncooperative import NonCooperativePolicy

    torch.set_num_threads(1)  # one thread per worker process
    kind = learner["type"]
    if kind == "commgen":
        from commgen_swarm.policies.commgen import CommgenPolicy

        policy = CommgenPolicy.from_options(checkpoint=learner["checkpoint"], **learner.get("options", {}))
    elif kind == "bc":
        from commgen_swarm.policies.bc import BCPolicy

        policy = BCPolicy.from_pretrained(learner["checkpoint"])
    else:
        from commgen_swarm.policies import make_policy

        policy = make_policy(learner["name"])
        if learner.get("shield"):
            from commgen_swarm.policies.shielded import ShieldedPolicy
            from commgen_swarm.shield import shield_setting

            policy = ShieldedPolicy(policy, shield_setting(learner["shield"]))
    if learner.get("executor"):
        from commgen_swarm.executor import ExecutedPolicy

        policy = ExecutedPolicy(policy, ExecutorConfig(**learner["executor"]))
    return {"learner": policy, "noncooperative": NonCooperativePolicy()}


def assignment_for(n: int, noncooperative: int) -> list[str]:
    if noncooperative >= n:
        raise ValueError(f"{noncooperative} non-cooperative agents need more than {n} agents")
    return ["learner"] * (n - noncooperative) + ["noncooperative"] * noncooperative


def evaluate(cases: Cases, learner: dict, noncooperative: int, sim_config: SimConfig, ctx: "Context",
             description: str):
    from commgen_swarm.evaluation import run_episodes_parallel

    names = assignment_for(cases.num_agents, noncooperative)
    chunk = ctx.budget.chunk_size or max(1, math.ceil(cases.batch_size / max(1, ctx.workers)))
    chunks = math.ceil(cases.batch_size / chunk)
    return run_episodes_parallel(cases, functools.partial(build_policies, learner), names, sim_config,
                                 workers=min(ctx.workers, chunks), chunk_size=chunk,
                                 progress=ctx.progress, description=description)


def summarize_slices(result, sizes: list[int]) -> list[dict]:
    """Summaries of consecutive episode slices (one per evaluation seed) over the learner agents."""
    from commgen_swarm.evaluation import EpisodeResult, summarize

    out, lo = [], 0
    for size in sizes:
        sl = slice(lo, lo + size)
        part = EpisodeResult({k: v[sl] for k, v in result.metrics.items()}, result.assignment[sl], -1)
        out.append(summarize(part, agents="learner"))
        lo += size
    return out


def record_trajectories(cases: Cases, learner: dict, noncooperative: int, sim_config: SimConfig) -> dict:
    """Roll cases in-process and keep every agent's position at every step."""
    from commgen_swarm.evaluation import assignment_array, rollout
    from commgen_swarm.simulator import STATUS_NAMES, Simulator

    sim = Simulator(cases, sim_config)
    positions = [sim.state.position.copy()]
    headings = [sim.state.heading.copy()]

    def after(state):
        positions.append(state.position.copy())
        headings.append(state.heading.copy())

    names = assignment_for(cases.num_agents, noncooperative)
    rollout(sim, build_policies(learner), assignment_array(names, cases.batch_size, cases.num_agents),
            after_step=after)
    pos = np.stack(positions, axis=1)  # [B, T+1, N, 2]
    return {
        "positions": np.round(pos, 3).tolist(),
        "headings": np.round(np.stack(headings, axis=1), 3).tolist(),
        "goal": cases.goal.tolist(), "radius": cases.radius.tolist(), "start": cases.start.tolist(),
        "status": [[STATUS_NAMES[int(s)] for s in row] for row in sim.state.status],
        "end_step": sim.end_step.tolist(), "dt": sim_config.dt, "assignment": names,
    }


# =========================================================================== context
@dataclass
class Context:
    budget: Budget
    out: Path
    runs: Path
    data_path: Path
    workers: int
    progress: bool
    units: Units
    sim_config: SimConfig = field(default_factory=SimConfig)
    data: object = None
    horizon: int = 8
    checkpoints: dict = field(default_factory=dict)   # (method key, seed) -> final folder
    device: str = "cpu"                                # training device
    train_workers: int = 1                             # training units run this many at a time


# =========================================================================== steps
def step_data(ctx: Context) -> None:
    """The 4-agent expert demonstrations: load them, or collect them when missing."""
    from commgen_swarm.dataset import CollectSpec, collect, load_dataset

    path = ctx.data_path
    if not (path / "scenes.npz").exists():
        spec = CollectSpec(episodes=ctx.budget.data_episodes, chunk=min(16, ctx.budget.data_episodes),
                           expert_radius_margin=ctx.budget.data_radius_margin)
        if method_unavailable(METHOD["cadrl"]):
            raise SystemExit(f"no dataset at {path} and the SA-CADRL expert is not installed to collect one "
                             f"(scripts/install.sh), or pass --data")

        def run():
            data = collect(spec, path, workers=ctx.workers, progress=ctx.progress)
            return {"scenes": len(data), "episodes": spec.episodes}
        ctx.units.run("data", {"path": str(path), "episodes": spec.episodes,
                               "expert_radius_margin": spec.expert_radius_margin}, run)
    ctx.data = load_dataset(path)
    if ctx.data.num_agents != 4:
        print(f"note: the dataset has {ctx.data.num_agents} agents per scene (the paper trains on 4)")
    ctx.horizon = ctx.data.horizon
    meta = ctx.data.meta
    from commgen_swarm.agent_model import AgentLimits

    ctx.sim_config = SimConfig(dt=meta.get("dt", 0.1), goal_tolerance=meta.get("goal_tolerance", 0.2),
                               timeout_ratio=ctx.budget.timeout_ratio,
                               limits=AgentLimits(max_heading_change=meta.get("max_heading_change", math.pi)))


def proposed_config(ctx: Context, method: Method, seed: int):
    from commgen_swarm.training.config import TrainConfig

    overrides = {**ctx.budget.proposed, **method.train, "seed": seed, "data": str(ctx.data_path),
                 "output_dir": str(ctx.runs / method.key / f"seed{seed}"), "model.horizon": ctx.horizon,
                 "eval_seed": 1_000_000, "device": ctx.device}
    if method.key != "proposed":
        overrides["eval_every"] = 0  # training curves are drawn for the proposed method only
    return TrainConfig.from_yaml(DEFAULT_TRAIN_YAML, overrides)


def bc_config(ctx: Context, method: Method, seed: int):
    from commgen_swarm.training.baselines import BaselineTrainConfig

    fields = dict(ctx.budget.bc)
    model = {**fields.pop("model", {}), **method.train, "horizon": ctx.horizon,
             "num_agents": ctx.data.num_agents}
    return BaselineTrainConfig(data=str(ctx.data_path), output_dir=str(ctx.runs / method.key / f"seed{seed}"),
                               model=model, seed=seed, device=ctx.device, **fields)


def step_train(ctx: Context) -> None:
    """One unit per (method, seed): train to ``final/``. With ``ctx.train_workers`` > 1 the units
    run that many at a time, each in its own process on one torch thread
    (:mod:`commgen_swarm.training.side_by_side`: 1.3-1.45x on these units, docs/BENCHMARKS.md). A
    unit's numbers depend on its thread count (which its hash holds), not on which units share
    the machine."""
    from commgen_swarm.training.side_by_side import one_thread

    jobs = []
    for method in METHODS:
        if method.family in UNTRAINED or method.trained_as or method_unavailable(method):
            continue
        for seed in ctx.budget.seeds:
            config = proposed_config(ctx, method, seed) if method.family == "proposed" else bc_config(ctx, method, seed)
            if ctx.train_workers > 1:
                config = one_thread(config)
            params = training_params(config)
            final = Path(config.output_dir) / "final"
            name = f"train/{method.key}/seed{seed}"
            if ctx.units.done(name, params) and not (final / "model.safetensors").exists():
                ctx.units.paths(name)[1].unlink()  # its checkpoint was deleted: train again
            ctx.checkpoints[(method.key, seed)] = str(final)
            jobs.append((name, params, method.family, config))
    todo = [job for job in jobs if not ctx.units.done(job[0], job[1])]
    params_of = {name: params for name, params, _, _ in jobs}
    for name, result in _train_units(ctx, todo):  # each unit's marker as soon as it finishes
        ctx.units.run(name, params_of[name], lambda result=result: result)
    for name, params, _, _ in jobs:  # the units done before: their cached results
        if name not in ctx.units.ran:
            ctx.units.run(name, params, lambda: None)


def _train_unit(family: str, config, data=None, progress: bool = False) -> dict:
    """Train one unit's run to ``final/`` (its data from ``config.data`` unless given) -> its unit result."""
    from commgen_swarm.training.baselines import train_baseline
    from commgen_swarm.training.train import train

    t0 = time.time()
    last = (train if family == "proposed" else train_baseline)(config, data=data, progress=progress)
    return {"checkpoint": str(Path(config.output_dir) / "final"), "train_seconds": round(time.time() - t0, 1),
            "steps": config.steps, "last": last}


def _train_units(ctx: Context, todo: list):
    """(name, result) of every unit in ``todo``: in this process one after another, or on
    ``ctx.train_workers`` spawned processes (the longest first), as each finishes."""
    if ctx.train_workers <= 1 or len(todo) == 1:
        for name, _, family, config in todo:
            yield name, _train_unit(family, config, ctx.data, ctx.progress)
        return
    from tqdm.auto import tqdm

    from commgen_swarm.training.side_by_side import run_side_by_side

    todo = sorted(todo, key=lambda job: -job[3].steps * (2 if job[2] == "proposed" else 1))
    bar = tqdm(total=len(todo), desc=f"train ({ctx.train_workers} at a time)", disable=not ctx.progress)
    for name, result in run_side_by_side([(name, _train_unit, (family, config)) for name, _, family, config in todo],
                                         ctx.train_workers):
        bar.update(1)
        bar.set_postfix_str(name.removeprefix("train/"))
        yield name, result
    bar.close()


def learner_spec(ctx: Context, method: Method, seed: int | None, eval_seed: int, **options) -> dict:
    if method.family == "expert":
        return {"type": "expert", "name": method.key.removesuffix("_shield"), **method.eval_options}
    if method.family == "shipped":
        return {"type": "commgen", "checkpoint": str(shipped_checkpoint(method.checkpoint)),
                "options": {"seed": eval_seed, **method.eval_options}}
    source = method.trained_as or method.key
    ckpt = ctx.checkpoints[(source, seed)]
    if method.family == "bc":
        return {"type": "bc", "checkpoint": ckpt}
    return {"type": "commgen", "checkpoint": ckpt,
            "options": {"seed": eval_seed, **method.eval_options, **options}}


def table_settings(ctx: Context) -> list[tuple[int, int]]:
    counts = list(dict.fromkeys(ctx.budget.table_agents + ctx.budget.extra_agents))
    return [(n, k) for n in counts for k in ctx.budget.noncooperative if k < n]


def step_table(ctx: Context) -> list[dict]:
    """Table I: one unit per (method, training seed, setting); per-eval-seed summaries inside."""
    from commgen_swarm.generators import generate

    records = []
    for method in METHODS:
        if method_unavailable(method):
            continue
        seeds = [None] if method.family in UNTRAINED else ctx.budget.seeds
        for n, k in table_settings(ctx):
            if method.agent_counts and n not in method.agent_counts:
                continue
            if method.key == "cadrl" and ctx.budget.cadrl_agents is not None and n not in ctx.budget.cadrl_agents:
                continue
            for seed in seeds:
                name = f"table/{method.key}/" + (f"seed{seed}/" if seed is not None else "") + f"N{n}_nc{k}"
                eseeds, eps = ctx.budget.eval_seeds, ctx.budget.eval_episodes
                spec = learner_spec(ctx, method, seed, eseeds[0])

                def run(method=method, seed=seed, n=n, k=k, name=name):
                    # all evaluation seeds' cases in one batch (summarised per seed below); the policy's
                    # noise is seeded per episode from the first evaluation seed
                    cases = Cases.concatenate([generate("random", n, eps, s) for s in eseeds])
                    result = evaluate(cases, learner_spec(ctx, method, seed, eseeds[0]), k, ctx.sim_config,
                                      ctx, name)
                    return {"per_eval_seed": summarize_slices(result, [eps] * len(eseeds)),
                            "eval_seeds": eseeds}
                params = {"learner": spec, "n": n, "k": k, "eval_seeds": eseeds, "episodes": eps,
                          "timeout_ratio": ctx.sim_config.timeout_ratio, "ckpt_unit": _ckpt_marker(ctx, method, seed)}
                res = ctx.units.run(name, params, run)
                for es, summ in zip(res["eval_seeds"], res["per_eval_seed"]):
                    records.append({"method": method.key, "seed": seed, "eval_seed": es, "n": n,
                                    "noncooperative": k, **summ})
    return records


# Options added after units were cached: switched off they change nothing, so they stay out of a
# training unit's hash, and finished units survive the options' arrival.
_LATER_OPTIONS = ("clearance_weight", "clearance_margin", "clearance_hold_steps", "clearance_silent_weight")


def training_params(config) -> dict:
    """What identifies a training unit: the config's dump, less the later options while they are off."""
    params = config.model_dump(mode="json")
    if not params.get("clearance_weight"):
        for key in _LATER_OPTIONS:
            params.pop(key, None)
    for key in ("clearance_hold_steps", "clearance_silent_weight"):
        if not params.get(key):
            params.pop(key, None)
    if params.get("inference", {}).get("ignore_arrived", 0) is None:
        params["inference"].pop("ignore_arrived")
    for key in ("ignore_arrived", "distill_guidance", "distill_shield"):
        if key in params and params[key] is None:
            params.pop(key)
    if "distill_shield" not in params:
        params.pop("distill_shield_weight", None)
        params.pop("distill_shield_silent", None)
    return params


@functools.lru_cache(maxsize=4)
def _shipped_digest(name: str) -> str:
    """A shipped checkpoint's weights and stored inference settings (both change its numbers)."""
    folder = shipped_checkpoint(name)
    inference = json.loads((folder / "config.json").read_text()).get("inference", {})
    digest = hashlib.sha256((folder / "model.safetensors").read_bytes())
    digest.update(json.dumps(inference, sort_keys=True).encode())
    return digest.hexdigest()[:16]


def _ckpt_marker(ctx: Context, method: Method, seed: int | None) -> str | None:
    """The training unit's marker content, so an evaluation is redone when its model was retrained."""
    if method.family == "shipped":  # re-evaluated when the checkpoint's weights or settings change
        return _shipped_digest(method.checkpoint)
    if method.family == "expert" or seed is None:
        return None
    marker = ctx.units.paths(f"train/{method.trained_as or method.key}/seed{seed}")[1]
    return marker.read_text() if marker.exists() else None


def sweep_option(ctx: Context, unit: str, option: str, levels: list[float], episodes: int, case_seed: int,
                 level_name) -> list[dict]:
    """The proposed method's success on 4-agent random cases (seed ``case_seed``) at each value of one
    inference option, one unit per (training seed, level): records ``{seed, option: level, ...}``."""
    from commgen_swarm.generators import generate

    method, records = METHOD["proposed"], []
    for seed in ctx.budget.seeds:
        for level in levels:
            name = f"{unit}/seed{seed}/{level_name(level)}"
            spec = learner_spec(ctx, method, seed, case_seed, **{option: level})

            def run(spec=spec, name=name):
                cases = generate("random", 4, episodes, case_seed)
                return summarize_slices(evaluate(cases, spec, 0, ctx.sim_config, ctx, name), [episodes])[0]
            res = ctx.units.run(name, {"learner": spec, "episodes": episodes, "ckpt": _ckpt_marker(ctx, method, seed),
                                       "timeout_ratio": ctx.sim_config.timeout_ratio}, run)
            records.append({"seed": seed, option: level, **res})
    return records


def step_dropout(ctx: Context) -> dict:
    """Success vs fraction of timesteps without messages (mask model), and trajectories."""
    from commgen_swarm.generators import circle_swap

    method = METHOD["proposed"]
    records = sweep_option(ctx, "dropout", "dropout", ctx.budget.dropout_levels, ctx.budget.dropout_episodes,
                           20_000, lambda d: f"d{int(round(d * 100)):02d}")
    trajectories = {}
    case = circle_swap(4, radius=0.5, pref_speed=1.5)
    seed0 = ctx.budget.seeds[0]
    for d in ctx.budget.dropout_trajectory_levels:
        name = f"dropout_traj/d{int(round(d * 100)):02d}"
        spec = learner_spec(ctx, method, seed0, 0, dropout=d)
        trajectories[d] = ctx.units.run(
            name, {"learner": spec, "ckpt": _ckpt_marker(ctx, method, seed0), "case": "circle4"},
            lambda spec=spec: record_trajectories(case, spec, 0, ctx.sim_config))
    return {"records": records, "trajectories": trajectories, "network": load_network_sweep(ctx)}


def load_network_sweep(ctx: Context) -> dict | None:
    """The real lossy network's fault sweep (``commgen-swarm sweep``), if one was run."""
    candidates = [ctx.out / "network_sweep" / "sweep.json", Path("results") / "network_sweep" / "sweep.json",
                  Path("results") / "sweep" / "sweep.json"]  # a repository checkout's, run from its root
    for path in candidates:
        if path.exists():
            return {"path": str(path), "rows": json.loads(path.read_text())}
    return None


def step_guidance(ctx: Context) -> dict:
    from commgen_swarm.generators import pair_swap

    method, trajectories = METHOD["proposed"], {}
    records = sweep_option(ctx, "guidance", "guidance_weight", ctx.budget.guidance_weights,
                           ctx.budget.guidance_episodes, 30_000, lambda w: f"w{w:g}")
    seed0 = ctx.budget.seeds[0]
    for w in ctx.budget.guidance_weights:
        spec = learner_spec(ctx, method, seed0, 0, guidance_weight=w)
        trajectories[w] = ctx.units.run(
            f"guidance_traj/w{w:g}", {"learner": spec, "ckpt": _ckpt_marker(ctx, method, seed0), "case": "pair_swap"},
            lambda spec=spec: record_trajectories(pair_swap(), spec, 0, ctx.sim_config))
    return {"records": records, "trajectories": trajectories}


def step_executor(ctx: Context) -> dict:
    """Raw vs waypoint execution, with and without noise, on the diagonal swap and random cases."""
    from commgen_swarm.generators import diagonal_swap, generate

    records, trajectories = [], {}
    scenes = {"diagonal_swap": lambda e: generate("diagonal_swap", 4, e, 0),
              "random": lambda e: generate("random", 4, e, 40_000)}
    episodes = {"diagonal_swap": ctx.budget.executor_swap_episodes, "random": ctx.budget.executor_random_episodes}
    for key in ctx.budget.executor_methods:
        method = METHOD[key]
        if method_unavailable(method):
            continue
        for seed in ctx.budget.seeds:
            for scene, make in scenes.items():
                for level, noise in ctx.budget.noise_levels.items():
                    for mode in ("raw", "waypoint"):
                        name = f"executor/{key}/seed{seed}/{scene}_{level}_{mode}"
                        ex = ExecutorConfig(mode=mode, noise=noise, seed=seed).model_dump(mode="json")
                        spec = {**learner_spec(ctx, method, seed, 40_000), "executor": ex}

                        def run(spec=spec, make=make, scene=scene, name=name):
                            e = episodes[scene]
                            return summarize_slices(evaluate(make(e), spec, 0, ctx.sim_config, ctx, name), [e])[0]
                        res = ctx.units.run(name, {"learner": spec, "episodes": episodes[scene],
                                                   "ckpt": _ckpt_marker(ctx, method, seed),
                                                   "timeout_ratio": ctx.sim_config.timeout_ratio}, run)
                        records.append({"method": key, "seed": seed, "scene": scene, "noise": level,
                                        "mode": mode, **res})
    key, seed0 = ctx.budget.executor_methods[0], ctx.budget.seeds[0]
    worst = list(ctx.budget.noise_levels)[-1]
    for mode in ("raw", "waypoint"):
        ex = ExecutorConfig(mode=mode, noise=ctx.budget.noise_levels[worst], seed=seed0).model_dump(mode="json")
        spec = {**learner_spec(ctx, METHOD[key], seed0, 0), "executor": ex}
        trajectories[f"{mode} ({worst} noise)"] = ctx.units.run(
            f"executor_traj/{mode}_{worst}", {"learner": spec, "ckpt": _ckpt_marker(ctx, METHOD[key], seed0)},
            lambda spec=spec: record_trajectories(diagonal_swap(), spec, 0, ctx.sim_config))
    return {"records": records, "trajectories": trajectories, "noise_levels": ctx.budget.noise_levels}
