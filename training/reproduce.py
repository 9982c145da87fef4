"""Reproduce the paper's Section IV (and more) with one command.

    commgen-swarm reproduce [--quick] [--out results] [--workers 2] [--data data/cadrl_4agents]

Trains what is missing, evaluates everything in the batched harness, writes ``OUT/`` (JSON + CSV
+ PNG) and regenerates ``RESULTS.md`` (``RESULTS.quick.md`` and ``results/quick/`` with
``--quick``, which runs the same pipeline on tiny budgets for CI: its numbers mean nothing).

The work is a list of *units* (collect the data, train one method with one seed, evaluate one
method-seed on one setting, ...). A unit writes its result to ``OUT/units/NAME.json`` and then a
done-marker ``OUT/units/NAME.done`` holding its parameters' hash and its duration; a restarted run
skips every unit whose marker matches, so a killed run resumes without redoing finished work
(a killed training unit also resumes from its last checkpoint, via the trainers' own ``latest/``).
The report (tables, figures, ``RESULTS.md``) is rebuilt from the unit results on every run.

Experiments (budgets in :data:`FULL` / :data:`QUICK`):

* **Table I** -- success / collision (and time-out, time-to-goal) on random cases with 4 and 8
  agents (plus 6 and 16), cooperative and with 2 non-cooperative agents; rates over the agents
  that run the method; mean ± std over (training seed x evaluation seed) runs. Methods: the
  proposed policy, its ablations (w/o auxiliary loss: lambda_2 = 0; w/o unconditioned loss:
  lambda_1 = 0; w/o communication: needs a training switch, see :data:`NO_COMM_SWITCH`), the
  proposed policy with messages ignored at test time (w = 0; no retraining), decentralized BC,
  decentralized BC with graph-attention communication, centralized BC (4 agents only), and the
  privileged SA-CADRL expert, ORCA and go-to-goal (no training seeds: ± over evaluation seeds).
* **Training curves** from the proposed runs' ``metrics.jsonl`` ("kind": "eval" records).
* **Communication dropout** 0-95% of timesteps without messages (the batched mask model), with
  the real lossy network's curve from a ``world.sweep`` result when one exists; trajectories of a
  representative case at 50/75/95%.
* **Guidance sweep** w in {0, 0.5, 1, 2}: trajectories of a 2-agent swap, success on random cases.
* **Real-robot-style execution** (:mod:`commgen_swarm.executor`): raw actions vs look-ahead
  waypoint tracking, without and with sensing + actuation noise, on the 4-robot diagonal swap and
  random cases.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import importlib.util
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from commgen_swarm.executor import ExecutorConfig, NoiseConfig
from commgen_swarm.shield import ShieldConfig
from commgen_swarm.simulator import Cases, SimConfig

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_TRAIN_YAML = REPO_ROOT / "training" / "configs" / "default.yaml"

SHIPPED_CHECKPOINT = REPO_ROOT / "checkpoints" / "commgen-default"
UNTRAINED = ("expert", "shipped")  # method families the pipeline evaluates but never trains

DEFAULT_DATA = Path("data/cadrl_4agents_margin010")
"""The shipped recipe's demonstrations (training/recipe_default.sh), collected when missing."""

NO_COMM_SWITCH = "communication"
"""The TrainConfig field that trains the proposed model without messages."""


# =========================================================================== budgets
class Budget(BaseModel):
    """How much of everything to do. Two presets: :data:`FULL` and :data:`QUICK`."""

    model_config = ConfigDict(extra="forbid")

    name: str
    seeds: list[int] = Field(description="training seeds of every learned method")
    data_episodes: int = Field(gt=0, description="expert episodes to collect when the dataset is missing")
    data_radius_margin: float = Field(0.1, ge=0.0, description="expert clearance margin of a collected dataset "
                                      "(training/recipe_default.sh's)")
    proposed: dict = Field(description="dotted TrainConfig overrides on top of training/configs/default.yaml")
    bc: dict = Field(description="BaselineTrainConfig fields (model sizes under 'model')")
    table_agents: list[int] = Field(description="Table I agent counts (paper: 4 and 8)")
    extra_agents: list[int] = Field(description="more agent counts (6, 16)")
    noncooperative: list[int] = Field(description="non-cooperative agents per episode (0 and 2)")
    eval_seeds: list[int]
    eval_episodes: int = Field(gt=0, description="random cases per (method-seed, setting, eval seed)")
    cadrl_agents: list[int] | None = Field(None, description="agent counts for the (slow) SA-CADRL expert "
                                           "(None: every count)")
    timeout_ratio: float = Field(8.0, gt=0.0, description="episode time limit / straight-line time")
    dropout_levels: list[float]
    dropout_episodes: int = Field(gt=0, description="per level and training seed (paper: 50)")
    dropout_trajectory_levels: list[float]
    guidance_weights: list[float]
    guidance_episodes: int = Field(gt=0)
    executor_methods: list[str]
    executor_swap_episodes: int = Field(gt=0, description="diagonal-swap repetitions (policy + noise seeds)")
    executor_random_episodes: int = Field(gt=0)
    noise_levels: dict[str, NoiseConfig]
    chunk_size: int | None = Field(None, gt=0, description="episodes per worker task (default: the "
                                   "episodes split evenly over the workers; outcomes do not depend on it)")


MODERATE_NOISE = NoiseConfig(position=0.03, heading=0.05, velocity=0.05, speed_noise=0.05, turn_noise=0.03)
HIGH_NOISE = NoiseConfig(position=0.10, heading=0.15, velocity=0.15, speed_noise=0.15, turn_noise=0.10)

FULL = Budget(
    name="full",
    seeds=[0, 1, 2, 3],
    data_episodes=2000,
    proposed={},  # training/configs/default.yaml as is (8000 steps, curves every 2000 on 4/6/8 agents)
    bc={"steps": 20000, "batch_scenes": 256, "warmup_steps": 500},
    table_agents=[4, 8], extra_agents=[6, 16], noncooperative=[0, 2],
    eval_seeds=[10_000, 10_001, 10_002, 10_003], eval_episodes=25,
    dropout_levels=[0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95], dropout_episodes=50,
    dropout_trajectory_levels=[0.5, 0.75, 0.95],
    guidance_weights=[0.0, 0.5, 1.0, 2.0], guidance_episodes=50,
    executor_methods=["proposed", "bc_attention"], executor_swap_episodes=20, executor_random_episodes=50,
    noise_levels={"none": NoiseConfig(), "moderate": MODERATE_NOISE, "high": HIGH_NOISE},
)

QUICK = Budget(
    name="quick",
    seeds=[0, 1],
    data_episodes=4,
    proposed={
        "steps": 8, "batch_scenes": 16, "warmup_steps": 2, "log_every": 2, "eval_every": 4,
        "checkpoint_every": 4, "eval_episodes": 1, "eval_agent_counts": [4, 6, 8], "num_threads": 1,
        "model.message_dim": 8, "model.comm_dim": 16, "model.comm_hidden": 32, "model.field_hidden": 32,
        "model.field_layers": 1, "model.tau_embed_dim": 8, "model.teacher_dim": 16, "model.teacher_layers": 1,
        "model.teacher_heads": 2, "model.decoder_hidden": 16, "inference.euler_steps": 4,
    },
    bc={"steps": 8, "batch_scenes": 16, "warmup_steps": 2, "log_every": 2, "checkpoint_every": 4,
        "num_threads": 1, "model": {"hidden": 32, "layers": 1, "message_dim": 8, "attention_dim": 8,
                                    "attention_heads": 1, "comm_hidden": 16}},
    table_agents=[4, 8], extra_agents=[6, 16], noncooperative=[0, 2],
    eval_seeds=[10_000, 10_001], eval_episodes=1, cadrl_agents=[4], timeout_ratio=1.5,
    dropout_levels=[0.0, 0.5, 0.95], dropout_episodes=1, dropout_trajectory_levels=[0.5, 0.75, 0.95],
    guidance_weights=[0.0, 0.5, 1.0, 2.0], guidance_episodes=1,
    executor_methods=["proposed", "bc"], executor_swap_episodes=1, executor_random_episodes=1,
    noise_levels={"none": NoiseConfig(), "high": HIGH_NOISE},
)


# =========================================================================== methods
@dataclass(frozen=True)
class Method:
    key: str
    label: str
    family: str                      # "proposed" (TrainConfig), "bc" (BaselineTrainConfig), "expert",
    #                                  "shipped" (the repository's trained checkpoint, not retrained)
    train: dict = field(default_factory=dict)   # TrainConfig overrides / BC kind
    eval_options: dict = field(default_factory=dict)
    trained_as: str | None = None    # evaluate another method's checkpoints (inference-only variants)
    agent_counts: tuple[int, ...] | None = None  # None: every count
    paper: str | None = None         # the paper's row name


METHODS = [
    Method("proposed", "Proposed", "proposed", paper="Proposed"),
    Method("no_comm", "Proposed w/o communication", "proposed", train={NO_COMM_SWITCH: False, "inference.guidance_weight": 0.0},
           eval_options={"guidance_weight": 0.0}, paper="Proposed w/o Communication"),
    Method("no_aux", "Proposed w/o auxiliary loss (λ2 = 0)", "proposed", train={"lambda_2": 0.0},
           paper="Proposed w/o Auxiliary Loss"),
    Method("no_uncond", "Proposed w/o unconditioned loss (λ1 = 0)", "proposed", train={"lambda_1": 0.0},
           paper="Proposed w/o Unconditioned Loss"),
    Method("proposed_w0", "Proposed, messages ignored at test (w = 0, not retrained)", "proposed",
           eval_options={"guidance_weight": 0.0}, trained_as="proposed"),
    Method("shipped", "Proposed, shipped checkpoint (+ DAgger, not retrained here)", "shipped",
           eval_options={"shield": False}),
    Method("shipped_shield", "Proposed, shipped checkpoint + local safety filter (beyond the paper)", "shipped",
           eval_options={"shield": True}),
    Method("bc", "Decentralized BC", "bc", train={"kind": "decentralized"}, paper="Decentralized BC"),
    Method("bc_attention", "Decentralized BC w/ attention communication", "bc", train={"kind": "attention"},
           paper="Decentralized BC w/ Attention-Based Communication"),
    Method("bc_centralized", "Centralized BC", "bc", train={"kind": "centralized"}, agent_counts=(4,),
           paper="Centralized BC"),
    Method("cadrl", "Privileged SA-CADRL (expert)", "expert", paper="Privileged CADRL"),
    Method("ga3c", "Privileged GA3C-CADRL", "expert"),
    Method("orca", "ORCA", "expert"),
    Method("noncooperative", "Go-to-goal (floor)", "expert"),
    Method("noncooperative_shield", "Go-to-goal + local safety filter (the filter alone)", "expert",
           eval_options={"shield": True}),
]
METHOD = {m.key: m for m in METHODS}

PAPER_TABLE_I = {
    # the paper's Table I (success, collision) per setting, for comparison only
    "Proposed": {"N4_nc0": (0.97, 0.03), "N4_nc2": (0.80, 0.19), "N8_nc0": (0.92, 0.06), "N8_nc2": (0.79, 0.19)},
    "Proposed w/o Communication": {"N4_nc0": (0.31, 0.69), "N4_nc2": (0.36, 0.64), "N8_nc0": (0.52, 0.47), "N8_nc2": (0.48, 0.50)},
    "Proposed w/o Auxiliary Loss": {"N4_nc0": (0.86, 0.14), "N4_nc2": (0.75, 0.25), "N8_nc0": (0.93, 0.07), "N8_nc2": (0.77, 0.23)},
    "Proposed w/o Unconditioned Loss": {"N4_nc0": (0.87, 0.13), "N4_nc2": (0.81, 0.19), "N8_nc0": (0.88, 0.11), "N8_nc2": (0.81, 0.17)},
    "Decentralized BC": {"N4_nc0": (0.62, 0.38), "N4_nc2": (0.56, 0.44), "N8_nc0": (0.48, 0.52), "N8_nc2": (0.67, 0.33)},
    "Decentralized BC w/ Attention-Based Communication": {"N4_nc0": (0.79, 0.21), "N4_nc2": (0.70, 0.30), "N8_nc0": (0.83, 0.17), "N8_nc2": (0.71, 0.29)},
    "Centralized BC": {"N4_nc0": (0.63, 0.37), "N4_nc2": (0.56, 0.44)},
    "Privileged CADRL": {"N4_nc0": (1.0, 0.0), "N4_nc2": (0.90, 0.05), "N8_nc0": (0.98, 0.00), "N8_nc2": (0.95, 0.00)},
}


def method_unavailable(method: Method) -> str | None:
    """Why a method cannot run here (None: it can)."""
    if method.key == "no_comm":
        from training.config import TrainConfig

        if NO_COMM_SWITCH not in TrainConfig.model_fields:
            return (f"not available: TrainConfig has no switch to train without messages (needs a "
                    f"`{NO_COMM_SWITCH}: bool` field; see training/reproduce.py)")
    if method.key == "cadrl" and importlib.util.find_spec("gym_collision_avoidance") is None:
        return "not available: gym-collision-avoidance is not installed (scripts/install.sh)"
    if method.key == "ga3c":
        from commgen_swarm.policies.ga3c import checkpoint_prefix

        try:
            checkpoint_prefix()  # the package and its pretrained checkpoint (no TensorFlow needed)
        except (ImportError, FileNotFoundError) as exc:
            return f"not available: {exc}"
    return None


# =========================================================================== units
def _hash(params) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _write_json(path: Path, payload) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=_json_default))
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, BaseModel):
        return o.model_dump(mode="json")
    raise TypeError(type(o))


class Units:
    """Resumable steps: result in ``units/NAME.json``, then the marker ``units/NAME.done``."""

    def __init__(self, root: Path, progress: bool) -> None:
        self.root = root / "units"
        self.progress = progress
        self.ran: list[str] = []
        self.skipped: list[str] = []

    def paths(self, name: str) -> tuple[Path, Path]:
        return self.root / f"{name}.json", self.root / f"{name}.done"

    def done(self, name: str, params) -> bool:
        result, marker = self.paths(name)
        if not (marker.exists() and result.exists()):
            return False
        return json.loads(marker.read_text()).get("params") == _hash(params)

    def run(self, name: str, params, fn):
        result_path, marker = self.paths(name)
        if self.done(name, params):
            self.skipped.append(name)
            return json.loads(result_path.read_text())
        marker.unlink(missing_ok=True)
        t0 = time.time()
        result = fn()
        seconds = time.time() - t0
        _write_json(result_path, result)
        _write_json(marker, {"params": _hash(params), "seconds": round(seconds, 2),
                             "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        self.ran.append(name)
        return result

    def seconds(self) -> dict[str, float]:
        """Duration of every finished unit (over all runs that contributed). A training unit that
        found its run already trained (a changed setting re-ran the unit, the trainer resumed at
        its last step) took a moment; it counts the training run's own clock instead."""
        out = {}
        for marker in sorted(self.root.rglob("*.done")):
            name = str(marker.relative_to(self.root))[:-5]
            seconds = json.loads(marker.read_text())["seconds"]
            if name.startswith("train/"):
                seconds = max(seconds, self._logged_training_seconds(name))
            out[name] = seconds
        return out

    def _logged_training_seconds(self, name: str) -> float:
        """The last ``elapsed_s`` in the unit's training log (``metrics.jsonl`` beside its
        checkpoint), 0 when there is none."""
        try:
            ckpt = json.loads(self.paths(name)[0].read_text()).get("checkpoint")
            lines = (Path(ckpt).parent / "metrics.jsonl").read_text().splitlines()
        except (OSError, ValueError, TypeError, AttributeError):
            return 0.0
        for line in reversed(lines):
            try:
                elapsed = json.loads(line).get("elapsed_s")
            except ValueError:
                continue
            if isinstance(elapsed, (int, float)):
                return float(elapsed)
        return 0.0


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
    from training.config import TrainConfig

    overrides = {**ctx.budget.proposed, **method.train, "seed": seed, "data": str(ctx.data_path),
                 "output_dir": str(ctx.runs / method.key / f"seed{seed}"), "model.horizon": ctx.horizon,
                 "eval_seed": 1_000_000, "device": ctx.device}
    if method.key != "proposed":
        overrides["eval_every"] = 0  # training curves are drawn for the proposed method only
    return TrainConfig.from_yaml(DEFAULT_TRAIN_YAML, overrides)


def bc_config(ctx: Context, method: Method, seed: int):
    from training.baselines import BaselineTrainConfig

    fields = dict(ctx.budget.bc)
    model = {**fields.pop("model", {}), "kind": method.train["kind"], "horizon": ctx.horizon,
             "num_agents": ctx.data.num_agents}
    return BaselineTrainConfig(data=str(ctx.data_path), output_dir=str(ctx.runs / method.key / f"seed{seed}"),
                               model=model, seed=seed, device=ctx.device, **fields)


def step_train(ctx: Context) -> None:
    """One unit per (method, seed): train to ``final/``."""
    from training.baselines import train_baseline
    from training.train import train

    for method in METHODS:
        if method.family in UNTRAINED or method.trained_as or method_unavailable(method):
            continue
        for seed in ctx.budget.seeds:
            if method.family == "proposed":
                config = proposed_config(ctx, method, seed)
                trainer = train
            else:
                config = bc_config(ctx, method, seed)
                trainer = train_baseline
            params = config.model_dump(mode="json")
            final = Path(config.output_dir) / "final"

            def run(config=config, trainer=trainer, final=final):
                t0 = time.time()
                last = trainer(config, data=ctx.data, progress=ctx.progress)
                return {"checkpoint": str(final), "train_seconds": round(time.time() - t0, 1),
                        "steps": config.steps, "last": last}
            name = f"train/{method.key}/seed{seed}"
            if ctx.units.done(name, params) and not (final / "model.safetensors").exists():
                ctx.units.paths(name)[1].unlink()  # its checkpoint was deleted: train again
            ctx.units.run(name, params, run)
            ctx.checkpoints[(method.key, seed)] = str(final)


def learner_spec(ctx: Context, method: Method, seed: int | None, eval_seed: int, **options) -> dict:
    if method.family == "expert":
        return {"type": "expert", "name": method.key.removesuffix("_shield"), **method.eval_options}
    if method.family == "shipped":
        return {"type": "commgen", "checkpoint": str(SHIPPED_CHECKPOINT),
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


@functools.lru_cache(maxsize=1)
def _shipped_digest() -> str:
    """The shipped checkpoint's weights and stored inference settings (both change its numbers)."""
    inference = json.loads((SHIPPED_CHECKPOINT / "config.json").read_text()).get("inference", {})
    digest = hashlib.sha256((SHIPPED_CHECKPOINT / "model.safetensors").read_bytes())
    digest.update(json.dumps(inference, sort_keys=True).encode())
    return digest.hexdigest()[:16]


def _ckpt_marker(ctx: Context, method: Method, seed: int | None) -> str | None:
    """The training unit's marker content, so an evaluation is redone when its model was retrained."""
    if method.family == "shipped":  # re-evaluated when the checkpoint's weights or settings change
        return _shipped_digest()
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
    candidates = [ctx.out / "network_sweep" / "sweep.json", REPO_ROOT / "results" / "network_sweep" / "sweep.json",
                  REPO_ROOT / "results" / "sweep" / "sweep.json"]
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


# =========================================================================== aggregation
def aggregate(records: list[dict], group_keys: tuple[str, ...], metrics=("success", "collision", "timeout",
                                                                         "time_to_goal")) -> list[dict]:
    """Mean ± std over the runs (records) of each group. Also the std of the per-training-seed
    means (``*_seed_std``) where records carry a training seed."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault(tuple(r[k] for k in group_keys), []).append(r)
    rows = []
    for key, group in groups.items():
        row = dict(zip(group_keys, key))
        row["runs"] = len(group)
        row["episodes"] = int(sum(g.get("episodes", 0) for g in group))
        for m in metrics:
            vals = np.array([g[m] for g in group], dtype=float)
            finite = vals[np.isfinite(vals)]
            row[m] = float(finite.mean()) if finite.size else float("nan")
            row[f"{m}_std"] = float(finite.std()) if finite.size else float("nan")
            seeds = sorted({g.get("seed") for g in group if g.get("seed") is not None})
            if len(seeds) > 1:
                per = np.array([_nanmean([g[m] for g in group if g.get("seed") == s]) for s in seeds])
                per = per[np.isfinite(per)]
                row[f"{m}_seed_std"] = float(per.std()) if per.size else float("nan")
        rows.append(row)
    return rows


def _nanmean(values) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


# =========================================================================== figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_curves(ctx: Context) -> list[dict]:
    """The proposed runs' closed-loop evaluation records (metrics.jsonl, "kind": "eval")."""
    out = []
    for seed in ctx.budget.seeds:
        path = ctx.runs / "proposed" / f"seed{seed}" / "metrics.jsonl"
        if not path.exists():
            continue
        by_step = {}
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            if rec.get("kind") == "eval":
                by_step[rec["step"]] = rec  # a resumed run may log a step twice: keep the last
        out += [{"seed": seed, **r} for r in by_step.values()]
    return out


def plot_curves(curves: list[dict], path: Path) -> bool:
    if not curves:
        return False
    plt = _plt()
    counts = sorted({int(k.split("_")[1]) for r in curves for k in r if k.startswith("success_")})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for n in counts:
        steps = sorted({r["step"] for r in curves if f"success_{n}" in r})
        for ax, key in zip(axes, ("success", "collision")):
            vals = [[r[f"{key}_{n}"] for r in curves if r["step"] == s and f"{key}_{n}" in r] for s in steps]
            mean = np.array([np.mean(v) for v in vals])
            std = np.array([np.std(v) for v in vals])
            ax.plot(steps, mean, marker="o", ms=3, label=f"{n} agents")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    for ax, key in zip(axes, ("success", "collision")):
        ax.set(xlabel="training step", ylabel=f"{key} rate", ylim=(-0.02, 1.02), title=f"{key} during training")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Proposed, trained on 4-agent demonstrations (mean ± std over training seeds)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_trajectories(panels: dict[str, dict], path: Path, title: str) -> None:
    plt = _plt()
    keys = list(panels)
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.8), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key in zip(axes[0], keys):
        tr = panels[key]
        pos = np.asarray(tr["positions"])[0]  # first episode [T+1, N, 2]
        t_len, n = pos.shape[:2]
        radius, goal = np.asarray(tr["radius"])[0], np.asarray(tr["goal"])[0]
        frames = np.linspace(0, t_len - 1, 5).astype(int)
        for i in range(n):
            c = colors[i % len(colors)]
            end = tr["end_step"][0][i]
            stop = t_len - 1 if end < 0 else end
            ax.plot(pos[: stop + 1, i, 0], pos[: stop + 1, i, 1], color=c, lw=1.2)
            for j, f in enumerate(frames):
                f = min(f, stop)
                ax.add_patch(plt.Circle(pos[f, i], radius[i], color=c, alpha=0.1 + 0.15 * j, lw=0))
            ax.plot(*goal[i], marker="*", ms=11, color=c, mec="k", mew=0.5)
            if tr["status"][0][i] == "collided":
                ax.plot(*pos[stop, i], marker="x", ms=10, color="k")
        ok = sum(s == "arrived" for s in tr["status"][0])
        ax.set_title(f"{key}\n{ok}/{n} reached the goal", fontsize=9)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_rate_curve(rows: list[dict], x: str, path: Path, xlabel: str, title: str,
                    network: dict | None = None) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    rows = sorted(rows, key=lambda r: r[x])
    xs = [r[x] for r in rows]
    for key, style in (("success", "-o"), ("collision", "--x")):
        mean = np.array([r[key] for r in rows])
        std = np.array([r[f"{key}_seed_std"] if f"{key}_seed_std" in r else r[f"{key}_std"] for r in rows])
        ax.errorbar(xs, mean, yerr=std, fmt=style, capsize=3, label=f"{key} (batched mask model)")
    if network:
        net = network["rows"]
        sub = [r for r in net if r.get("loss", 0) == 0 and r.get("success") is not None]
        nx = "blackout"
        if len({r["blackout"] for r in sub}) < 2:
            sub, nx = [r for r in net if r.get("blackout", 0) == 0 and r.get("success") is not None], "loss"
        sub = sorted(sub, key=lambda r: r[nx])
        label = "timesteps blacked out" if nx == "blackout" else "per-link loss p"
        ax.errorbar([r[nx] for r in sub], [r["success"] for r in sub], yerr=[r.get("success_std") or 0 for r in sub],
                    fmt="-s", capsize=3, label=f"success, real lossy network, the sweep's policy (x = {label})")
    ax.set(xlabel=xlabel, ylabel="fraction of agents", ylim=(-0.02, 1.02), title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# =========================================================================== report
def _cell(row: dict | None, key: str) -> str:
    if row is None:
        return "–"
    m, s = row.get(key, float("nan")), row.get(f"{key}_std", float("nan"))
    if not np.isfinite(m):
        return "n/a"
    return f"{m:.2f} ± {s:.2f}"


def setting_key(n: int, k: int) -> str:
    return f"N{n}_nc{k}"


def build_report(ctx: Context, table_rows, curves, dropout, guidance, executor, timing) -> str:
    b = ctx.budget
    by = {(r["method"], r["n"], r["noncooperative"]): r for r in table_rows}
    present = [m for m in METHODS if any(k[0] == m.key for k in by)]
    skipped = [(m, method_unavailable(m)) for m in METHODS if method_unavailable(m)]
    lines: list[str] = []
    quick = b.name == "quick"
    reduced = b.name.startswith("reduced")
    lines.append("# RESULTS" + (" (quick mode: tiny budgets, the numbers mean nothing)" if quick else
                                " (reduced budget: not the full reproduction)" if reduced else ""))
    lines.append("")
    flags = " --quick" if quick else (" " + b.name[len("reduced ("):-1] if reduced else "")
    if not quick and Path(ctx.data_path) != DEFAULT_DATA:
        flags += f" --data {_rel(Path(ctx.data_path))}"
    lines.append(f"Generated by `commgen-swarm reproduce{flags}` on "
                 f"{time.strftime('%Y-%m-%d %H:%M')}. Every number below comes from the run that wrote this "
                 f"file (`{_rel(ctx.out)}/`), except the table marked *paper*, which is copied from the paper "
                 "for comparison.")
    lines.append("")
    lines += _timing_section(timing)
    lines += _setup_section(ctx)
    # ---- Table I
    cols = [(n, k) for n in b.table_agents for k in b.noncooperative if k < n]
    lines.append("## Table I: success and collision (random cases)")
    lines.append("")
    lines.append("Rates over the agents that run the method (non-cooperative agents drive straight to their "
                 "goal and are not scored); mean ± std over all (training seed × evaluation seed) runs "
                 f"({len(b.seeds)} training seeds × {len(b.eval_seeds)} evaluation seeds × {b.eval_episodes} "
                 "episodes; experts have no training seed). All learned methods are trained on the same "
                 f"{ctx.data.num_agents}-agent demonstrations.")
    lines.append("")
    head = "| Method | " + " | ".join(f"{n} agents{', ' + str(k) + ' non-coop' if k else ', coop'} success ↑ | "
                                     f"collision ↓" for n, k in cols) + " |"
    lines.append(head)
    lines.append("|" + "---|" * (1 + 2 * len(cols)))
    for m in present:
        cells = []
        for n, k in cols:
            r = by.get((m.key, n, k))
            cells += [_cell(r, "success"), _cell(r, "collision")]
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    for m, why in skipped:
        lines.append(f"| {m.label} | " + " | ".join(["–"] * 2 * len(cols)) + f" |")
    lines.append("")
    for m, why in skipped:
        lines.append(f"* {m.label}: {why}.")
    lines.append("")
    extra = [(n, k) for n in b.extra_agents for k in b.noncooperative if k < n]
    if extra:
        lines.append("### More agent counts")
        lines.append("")
        lines.append("| Method | " + " | ".join(f"{n} agents{', ' + str(k) + ' non-coop' if k else ', coop'} success | "
                                               "collision" for n, k in extra) + " |")
        lines.append("|" + "---|" * (1 + 2 * len(extra)))
        for m in present:
            cells = []
            for n, k in extra:
                r = by.get((m.key, n, k))
                cells += [_cell(r, "success"), _cell(r, "collision")]
            lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
        lines.append("")
    allset = table_settings(ctx)
    lines.append("### Time to goal [s] (successful agents) and time-out rate")
    lines.append("")
    lines.append("| Method | " + " | ".join(f"N={n}{' nc' + str(k) if k else ''} time / time-out" for n, k in allset) + " |")
    lines.append("|" + "---|" * (1 + len(allset)))
    for m in present:
        cells = []
        for n, k in allset:
            r = by.get((m.key, n, k))
            cells.append("–" if r is None else f"{_cell(r, 'time_to_goal')} / {r['timeout']:.2f}")
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("*Paper* (Table I of the paper, for comparison):")
    lines.append("")
    lines.append("| Method | " + " | ".join(f"N={n} nc{k} success / collision" for n, k in
                                           [(4, 0), (4, 2), (8, 0), (8, 2)]) + " |")
    lines.append("|---|---|---|---|---|")
    for name, vals in PAPER_TABLE_I.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{vals[s][0]:.2f} / {vals[s][1]:.2f}" if s in vals else "–"
            for s in ("N4_nc0", "N4_nc2", "N8_nc0", "N8_nc2")) + " |")
    lines.append("")
    lines.append(f"Files: `{_rel(ctx.out)}/table.json`, `{_rel(ctx.out)}/table.csv` (aggregated), "
                 f"`{_rel(ctx.out)}/table_runs.csv` (every run).")
    lines.append("")
    # ---- figures
    lines.append("## Training curves")
    lines.append("")
    if curves:
        lines.append(f"![training curves]({_rel(ctx.out)}/training_curves.png)")
        lines.append("")
        last = max(r["step"] for r in curves)
        fin = [r for r in curves if r["step"] == last]
        desc = ", ".join(f"{n} agents {np.mean([r[f'success_{n}'] for r in fin if f'success_{n}' in r]):.2f}"
                         for n in sorted({int(k.split('_')[1]) for r in fin for k in r if k.startswith('success_')}))
        lines.append(f"Success at the last evaluated step ({last}): {desc} (training-curve cases, "
                     "not the Table I cases).")
    else:
        lines.append("No evaluation records in the proposed runs' metrics.jsonl (eval_every = 0).")
    lines.append("")
    lines += _dropout_section(ctx, dropout)
    lines += _guidance_section(ctx, guidance)
    lines += _executor_section(ctx, executor)
    lines += _discussion(ctx, by, dropout, guidance, executor)
    return "\n".join(lines) + "\n"


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _timing_section(timing: dict) -> list[str]:
    units = timing["units"]
    train = sum(v for k, v in units.items() if k.startswith("train/"))
    ev = sum(v for k, v in units.items() if not k.startswith("train/") and k != "data")
    per_method: dict[str, float] = {}
    for k, v in units.items():
        if k.startswith("train/"):
            per_method[k.split("/")[1]] = per_method.get(k.split("/")[1], 0.0) + v
    lines = ["## How long it took", ""]
    lines.append(f"This invocation: {_hms(timing['wall'])} wall time on {timing['cpus']} CPU cores "
                 f"({timing['ran']} units run, {timing['skipped']} reused from earlier runs). "
                 f"All finished units together (over every run that contributed): {_hms(sum(units.values()))} "
                 f"= data {_hms(units.get('data', 0.0))} + training {_hms(train)} + evaluation {_hms(ev)} "
                 "(a training unit that found its run already trained counts the run's own logged time).")
    if per_method:
        lines.append("Training time per method (all seeds): " +
                     ", ".join(f"{k} {_hms(v)}" for k, v in per_method.items()) + ".")
    lines.append("")
    return lines


def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else (f"{m} min {s:02d} s" if m else f"{s} s")


def _filter_paragraph(by: dict, settings) -> list[str]:
    """What the local safety filter changes, from the table's own rows: the shipped checkpoint with
    and without it, and go-to-goal with and without it."""
    cells = []
    for n, k in settings:
        keys = ("shipped", "shipped_shield", "noncooperative", "noncooperative_shield")
        r = [by.get((key, n, k)) for key in keys]
        if None in r:
            continue
        cells.append(f"N={n} {'nc' + str(k) if k else 'coop'}: shipped {r[0]['success']:.2f} -> "
                     f"{r[1]['success']:.2f} with the filter, go-to-goal {r[2]['success']:.2f} -> {r[3]['success']:.2f}")
    if not cells:
        return []
    return ["Local safety filter (success without -> with): " + "; ".join(cells) + ". The difference between "
            "the two pairs is what the learned policy adds beyond what the filter does alone.", ""]


def _setup_section(ctx: Context) -> list[str]:
    d, b = ctx.data, ctx.budget
    meta = d.meta
    from training.config import TrainConfig

    proposed = proposed_config(ctx, METHOD["proposed"], b.seeds[0])
    lines = ["## Setup", ""]
    lines.append(f"* Demonstrations: `{_rel(ctx.data_path)}`: {len(d)} scenes of {d.num_agents} agents "
                 f"({int(d.active.sum())} active agent-steps, {len(np.unique(d.episode))} episodes), horizon K = "
                 f"{d.horizon}; expert: {meta.get('expert', 'unknown (no meta.json)')}.")
    lines.append(f"* Proposed: training/configs/default.yaml with {json.dumps(b.proposed) if b.proposed else 'no changes'}"
                 f" ({proposed.steps} steps, batch {proposed.batch_scenes} scenes, λ1 = {proposed.lambda_1}, "
                 f"λ2 = {proposed.lambda_2}, S = {proposed.inference.euler_steps} Euler steps, w = "
                 f"{proposed.inference.guidance_weight}).")
    lines.append(f"* BC baselines: {json.dumps(b.bc)}; same normaliser and scenes as the proposed model.")
    lines.append("* Local safety filter (rows marked so; ours, not the paper's, `commgen_swarm/shield.py`): each "
                 "agent checks its command against the nearest neighbour of its own 8-number observation "
                 "(velocity-obstacle test, neighbour assumed to keep its velocity and to have the agent's radius) "
                 "and, when it would collide within the look-ahead, executes the nearest safe candidate command "
                 f"instead ({ShieldConfig().model_dump_json()}). The go-to-goal row behind it shows what the "
                 "filter does on its own.")
    lines.append(f"* Episodes: dt = {ctx.sim_config.dt} s, goal tolerance {ctx.sim_config.goal_tolerance} m, "
                 f"time limit {ctx.sim_config.timeout_ratio} × the straight-line time; a time-out is a failure.")
    lines.append(f"* Training seeds {b.seeds}; evaluation seeds {b.eval_seeds} (random cases of the reference "
                 "distribution, disjoint from the training episodes).")
    lines.append("")
    return lines


def _dropout_section(ctx: Context, dropout: dict) -> list[str]:
    rows = aggregate(dropout["records"], ("dropout",))
    lines = ["## Communication dropout", ""]
    lines.append(f"A fraction d of each episode's timesteps has no messages for anyone (agents are not told); "
                 f"4 agents, {ctx.budget.dropout_episodes} random cases per level and training seed "
                 f"({ctx.budget.dropout_episodes * 4} agent trials), ± = std over training seeds.")
    lines.append("")
    lines.append(f"![dropout]({_rel(ctx.out)}/dropout.png)")
    lines.append("")
    lines.append("| dropout d | success | collision | time-out |")
    lines.append("|---|---|---|---|")
    for r in sorted(rows, key=lambda r: r["dropout"]):
        lines.append(f"| {r['dropout']:.2f} | {_seed_cell(r, 'success')} | {_seed_cell(r, 'collision')} | "
                     f"{r['timeout']:.2f} |")
    lines.append("")
    net = dropout.get("network")
    if net:
        lines.append(f"The real-network curve is read from `{_rel(Path(net['path']))}` (`commgen-swarm sweep`): "
                     "it runs the policy its scenario file names (for `scenarios/random_4.yaml`, the shipped "
                     "checkpoint), not this run's models, through the multi-process runtime and the lossy relay; "
                     "the sweep's own plot beside it compares it with the mask model of the same policy.")
    else:
        lines.append("No real-network sweep found (run `commgen-swarm sweep scenarios/random_4.yaml --blackout "
                     f"0,0.25,0.5,0.75,0.95 --loss 0 --out {_rel(ctx.out)}/network_sweep` to add it).")
    lines.append("")
    lines.append(f"![dropout trajectories]({_rel(ctx.out)}/dropout_trajectories.png)")
    lines.append("")
    lines.append("Representative case: 4 agents (radius 0.5 m, 1.5 m/s, the means of the random-case "
                 "distribution's radius and speed) swapping across a circle; training seed "
                 f"{ctx.budget.seeds[0]}.")
    lines.append("")
    return lines


def _seed_cell(r: dict, key: str) -> str:
    s = r.get(f"{key}_seed_std", r.get(f"{key}_std"))
    return f"{r[key]:.2f} ± {s:.2f}"


def _guidance_section(ctx: Context, guidance: dict) -> list[str]:
    rows = aggregate(guidance["records"], ("guidance_weight",))
    lines = ["## Guidance sweep", ""]
    lines.append("u = (1 - w) u_uncond + w u_cond, trained on 4 agents. Trajectories: a 2-agent head-on swap "
                 f"(zero-shot on 2 agents), training seed {ctx.budget.seeds[0]}.")
    lines.append("")
    lines.append(f"![guidance trajectories]({_rel(ctx.out)}/guidance_trajectories.png)")
    lines.append("")
    lines.append(f"Success vs w on {ctx.budget.guidance_episodes} random 4-agent cases per training seed "
                 "(± over training seeds):")
    lines.append("")
    lines.append(f"![guidance success]({_rel(ctx.out)}/guidance_success.png)")
    lines.append("")
    lines.append("| w | success | collision | time-out | time to goal [s] |")
    lines.append("|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: r["guidance_weight"]):
        lines.append(f"| {r['guidance_weight']:g} | {_seed_cell(r, 'success')} | {_seed_cell(r, 'collision')} | "
                     f"{r['timeout']:.2f} | {r['time_to_goal']:.2f} |")
    lines.append("")
    return lines


def _executor_section(ctx: Context, executor: dict) -> list[str]:
    rows = aggregate(executor["records"], ("method", "scene", "noise", "mode"))
    lines = ["## Real-robot-style execution (Sec. IV-D)", ""]
    ex = ExecutorConfig()
    lines.append(f"`waypoint`: the predicted chunk is propagated through the unicycle dynamics for "
                 f"L = {ex.lookahead} steps to a look-ahead waypoint, tracked by a proportional controller "
                 f"(k_heading = {ex.k_heading}, k_speed = {ex.k_speed}); `raw`: the first action is executed. "
                 "Noise levels (std): " + "; ".join(
                     f"{name}: " + (", ".join(f"{k} {v:g}" for k, v in NoiseConfig(**n).model_dump().items() if v)
                                    if NoiseConfig(**n).any else "none")
                     for name, n in ((k, v.model_dump() if isinstance(v, BaseModel) else v)
                                     for k, v in executor["noise_levels"].items())) +
                 " (position m, heading rad, velocity m/s, speed relative, turn rad). Diagonal swap: "
                 f"{ctx.budget.executor_swap_episodes} repetitions per training seed (policy and noise seeds "
                 f"differ); random: {ctx.budget.executor_random_episodes} cases per training seed.")
    lines.append("")
    lines.append("| method | scene | noise | raw success | raw collision | waypoint success | waypoint collision |")
    lines.append("|---|---|---|---|---|---|---|")
    idx = {(r["method"], r["scene"], r["noise"], r["mode"]): r for r in rows}
    for (m, scene, noise, mode) in idx:
        if mode != "raw":
            continue
        raw, wp = idx[(m, scene, noise, "raw")], idx.get((m, scene, noise, "waypoint"))
        lines.append(f"| {METHOD[m].label} | {scene} | {noise} | {_seed_cell(raw, 'success')} | "
                     f"{_seed_cell(raw, 'collision')} | {_seed_cell(wp, 'success') if wp else '–'} | "
                     f"{_seed_cell(wp, 'collision') if wp else '–'} |")
    lines.append("")
    lines.append(f"![executor trajectories]({_rel(ctx.out)}/executor_trajectories.png)")
    lines.append("")
    return lines


def _discussion(ctx: Context, by: dict, dropout: dict, guidance: dict, executor: dict) -> list[str]:
    """Statements computed from this run's numbers (and, labelled, the paper's)."""
    b = ctx.budget
    lines = ["## Discussion (generated from the numbers above)", ""]
    settings = table_settings(ctx)
    beats = []
    for m in METHODS:
        if m.key == "proposed":
            continue
        cells = []
        for n, k in settings:
            p, r = by.get(("proposed", n, k)), by.get((m.key, n, k))
            if p is not None and r is not None and r["success"] > p["success"]:
                cells.append(f"N={n} {'nc' + str(k) if k else 'coop'} {r['success']:.2f} vs {p['success']:.2f}")
        if cells:
            kind = "privileged expert" if m.family == "expert" and m.key in ("cadrl", "ga3c") else \
                "variant of the method" if m.family in ("proposed", "shipped") else "baseline"
            beats.append(f"{m.label} ({kind}), success vs proposed: " + "; ".join(cells))
    if beats:
        lines.append("**Where another method beats the proposed one (higher success rate):**")
        lines.append("")
        lines += [f"* {s}" for s in beats]
    else:
        lines.append("No other method has a higher success rate than the proposed one in any setting.")
    lines.append("")
    diffs = []
    for m in METHODS:
        if not m.paper or m.paper not in PAPER_TABLE_I:
            continue
        for skey, (ps, pc) in PAPER_TABLE_I[m.paper].items():
            n, k = int(skey[1:].split("_")[0]), int(skey.split("nc")[1])
            r = by.get((m.key, n, k))
            if r is None:
                continue
            d = r["success"] - ps
            if abs(d) >= 0.05:
                diffs.append(f"{m.label}, N={n} nc{k}: success {r['success']:.2f} here vs {ps:.2f} in the paper "
                             f"({'+' if d > 0 else ''}{d:.2f}); collision {r['collision']:.2f} vs {pc:.2f}")
    if diffs:
        lines.append("**Where this run differs from the paper's Table I by 0.05 or more in success:**")
        lines.append("")
        lines += [f"* {s}" for s in diffs]
        lines.append("")
    ordering = []
    for n, k in [(n, k) for n in b.table_agents for k in b.noncooperative if k < n]:
        rows = [(m, by[(m.key, n, k)]) for m in METHODS if (m.key, n, k) in by and m.family not in UNTRAINED]
        if rows:
            rows.sort(key=lambda t: -t[1]["success"])
            ordering.append(f"N={n} nc{k}: " + " > ".join(f"{m.key} {r['success']:.2f}" for m, r in rows))
    if ordering:
        lines.append("Learned methods ranked by success: " + "; ".join(ordering) + ".")
        lines.append("")
    lines += _filter_paragraph(by, settings)
    drows = sorted(aggregate(dropout["records"], ("dropout",)), key=lambda r: r["dropout"])
    if len(drows) >= 2:
        lines.append(f"Dropout: success {drows[0]['success']:.2f} at d = {drows[0]['dropout']:.2f}, "
                     + ", ".join(f"{r['success']:.2f} at {r['dropout']:.2f}" for r in drows[1:]) + ".")
        mono = all(drows[i + 1]["success"] <= drows[i]["success"] + 0.02 for i in range(len(drows) - 1))
        lines.append("Success " + ("never rises with d (within 0.02)" if mono else "is not monotone in d") +
                     "; the paper reports a smooth decrease.")
        lines.append("")
    grows = sorted(aggregate(guidance["records"], ("guidance_weight",)), key=lambda r: r["guidance_weight"])
    if grows:
        best = max(grows, key=lambda r: r["success"])
        lines.append("Guidance: success " + ", ".join(f"{r['success']:.2f} at w = {r['guidance_weight']:g}" for r in grows)
                     + f"; best w = {best['guidance_weight']:g}.")
        lines.append("")
    erows = aggregate(executor["records"], ("method", "scene", "noise", "mode"))
    idx = {(r["method"], r["scene"], r["noise"], r["mode"]): r for r in erows}
    ex_lines = []
    for (m, scene, noise, mode), r in idx.items():
        if mode != "waypoint" or (m, scene, noise, "raw") not in idx:
            continue
        raw = idx[(m, scene, noise, "raw")]
        d = r["success"] - raw["success"]
        verdict = "better" if d > 0.02 else "worse" if d < -0.02 else "the same (within 0.02)"
        ex_lines.append(f"{m} / {scene} / {noise} noise: waypoint {r['success']:.2f} vs raw {raw['success']:.2f} ({verdict})")
    if ex_lines:
        lines.append("Execution: " + "; ".join(ex_lines) + ".")
        lines.append("")
    lines.append("**Known differences from the paper's setup** (facts about this run, to read the numbers with):")
    lines.append("")
    lines.append(f"* Expert: {ctx.data.meta.get('expert', 'see the dataset meta.json')}; the paper collects with "
                 "CADRL in the Gym Collision Avoidance environment. Our SA-CADRL is the expert's own "
                 "pretrained 4-agent network run in our simulator, so the demonstrations (and the expert row) "
                 "need not match the paper's.")
    lines.append(f"* Data and budget: {len(np.unique(ctx.data.episode))} demonstration episodes; "
                 f"{proposed_config(ctx, METHOD['proposed'], b.seeds[0]).steps} training steps per run on "
                 f"{ctx.device}. The paper does not state its dataset size or training length.")
    if method_unavailable(METHOD["no_comm"]):
        lines.append("* 'w/o communication' is not trained here (no training switch yet). The row "
                     "'messages ignored at test (w = 0)' evaluates the proposed checkpoints with the "
                     "unconditioned field only; it is not the paper's ablation, whose model was trained "
                     "without messages.")
    else:
        lines.append("* 'w/o communication' is trained with the TrainConfig switch "
                     f"`{NO_COMM_SWITCH}: false` and evaluated with w = 0.")
    lines.append("* The BC baselines are our implementation from the paper's one-line descriptions (MLP "
                 "chunk regressors with the main model's normaliser; GAT-style attention; a concatenating "
                 "centralized MLP); their sizes and training are in the Setup section.")
    lines.append("")
    return lines


# =========================================================================== main
def run_pipeline(ctx: Context) -> dict:
    t0 = time.time()
    from tqdm.auto import tqdm

    stages = [("data", step_data), ("train", step_train), ("table", step_table), ("dropout", step_dropout),
              ("guidance", step_guidance), ("executor", step_executor)]
    results = {}
    bar = tqdm(stages, desc="reproduce", unit="stage", disable=not ctx.progress, dynamic_ncols=True)
    for name, fn in bar:
        bar.set_postfix(stage=name)
        results[name] = fn(ctx)
    bar.close()
    out = ctx.out
    table_rows = aggregate(results["table"], ("method", "n", "noncooperative"))
    for r in table_rows:
        r["label"] = METHOD[r["method"]].label
    _write_json(out / "table.json", {"rows": table_rows, "runs": results["table"],
                                     "unavailable": {m.key: method_unavailable(m) for m in METHODS if method_unavailable(m)}})
    write_csv(out / "table.csv", table_rows)
    write_csv(out / "table_runs.csv", results["table"])
    curves = read_curves(ctx)
    _write_json(out / "training_curves.json", curves)
    plot_curves(curves, out / "training_curves.png")
    dropout = results["dropout"]
    drows = aggregate(dropout["records"], ("dropout",))
    _write_json(out / "dropout.json", {"rows": drows, "runs": dropout["records"], "network": dropout["network"]})
    write_csv(out / "dropout.csv", drows)
    plot_rate_curve(drows, "dropout", out / "dropout.png", "fraction of timesteps without messages d",
                    "Proposed, 4 agents: communication dropout", dropout["network"])
    plot_trajectories({f"dropout {d:.0%}": t for d, t in dropout["trajectories"].items()},
                      out / "dropout_trajectories.png", "Trajectories under communication dropout")
    guidance = results["guidance"]
    grows = aggregate(guidance["records"], ("guidance_weight",))
    _write_json(out / "guidance.json", {"rows": grows, "runs": guidance["records"]})
    write_csv(out / "guidance.csv", grows)
    plot_rate_curve(grows, "guidance_weight", out / "guidance_success.png", "guidance weight w",
                    "Proposed, 4 agents: success vs guidance weight")
    plot_trajectories({f"w = {w:g}": t for w, t in guidance["trajectories"].items()},
                      out / "guidance_trajectories.png", "2-agent swap, policy trained on 4 agents")
    executor = results["executor"]
    erows = aggregate(executor["records"], ("method", "scene", "noise", "mode"))
    _write_json(out / "executor.json", {"rows": erows, "runs": executor["records"],
                                        "noise_levels": executor["noise_levels"]})
    write_csv(out / "executor.csv", erows)
    plot_trajectories(executor["trajectories"], out / "executor_trajectories.png",
                      f"Diagonal swap, {METHOD[ctx.budget.executor_methods[0]].label}")
    timing = {"wall": time.time() - t0, "units": ctx.units.seconds(), "ran": len(ctx.units.ran),
              "skipped": len(ctx.units.skipped), "cpus": os.cpu_count()}
    _write_json(out / "timing.json", timing)
    return {"table": table_rows, "curves": curves, "dropout": dropout, "guidance": guidance,
            "executor": executor, "timing": timing}



def scaled_budget(budget: Budget, parser: argparse.ArgumentParser, seeds: int | None = None,
                  steps: int | None = None, eval_seeds: int | None = None, eval_episodes: int | None = None,
                  sweep_episodes: int | None = None) -> Budget:
    """The budget with the command line's smaller (or larger) counts; a changed full budget is
    named "reduced", and the report says so."""
    given = {"--seeds": seeds, "--steps": steps, "--eval-seeds": eval_seeds, "--eval-episodes": eval_episodes,
             "--sweep-episodes": sweep_episodes}
    for flag, value in given.items():
        if value is not None and value < 1:
            parser.error(f"{flag} must be >= 1, got {value}")
    update: dict = {}
    if seeds is not None:
        update["seeds"] = list(range(seeds))
    if steps is not None:
        update["proposed"] = {**budget.proposed, "steps": steps}
        update["bc"] = {**budget.bc, "steps": steps}
    if eval_seeds is not None:
        update["eval_seeds"] = [budget.eval_seeds[0] + i for i in range(eval_seeds)]
    if eval_episodes is not None:
        update["eval_episodes"] = eval_episodes
    if sweep_episodes is not None:
        update.update(dropout_episodes=sweep_episodes, guidance_episodes=sweep_episodes,
                      executor_random_episodes=sweep_episodes,
                      executor_swap_episodes=min(sweep_episodes, budget.executor_swap_episodes))
    if update and budget.name == "full":
        flags = " ".join(f"{f} {v}" for f, v in given.items() if v is not None)
        update["name"] = f"reduced ({flags})"
    return budget.model_copy(update=update)

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="commgen-swarm reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny budgets, end to end in minutes (for CI)")
    parser.add_argument("--out", default=None, help="results folder (default results, or results/quick)")
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes (default 2)")
    parser.add_argument("--data", default=None, help="4-agent demonstration dataset (default data/cadrl_4agents_margin010, "
                        "the shipped recipe's; "
                        "--quick: a tiny one collected under the runs folder)")
    parser.add_argument("--runs", default=None, help="checkpoints folder (default runs/reproduce[-quick])")
    parser.add_argument("--results-md", default=None, help="report path (default RESULTS.md / RESULTS.quick.md "
                        "for the default --out, else OUT/RESULTS.md)")
    parser.add_argument("--seeds", type=int, default=None, help="number of training seeds (default: the budget's)")
    parser.add_argument("--steps", type=int, default=None, help="training steps of every learned method "
                        "(default: the budget's; full: training/configs/default.yaml's)")
    parser.add_argument("--eval-episodes", type=int, default=None,
                        help="Table I episodes per (method-seed, setting, evaluation seed)")
    parser.add_argument("--eval-seeds", type=int, default=None,
                        help="number of Table I evaluation seeds (default: the budget's)")
    parser.add_argument("--sweep-episodes", type=int, default=None,
                        help="episodes per level of the dropout and guidance sweeps and per executor setting")
    parser.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="training device (default cpu)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    budget = scaled_budget(QUICK if args.quick else FULL, parser, seeds=args.seeds, steps=args.steps,
                           eval_seeds=args.eval_seeds, eval_episodes=args.eval_episodes,
                           sweep_episodes=args.sweep_episodes)
    default_out = Path("results/quick" if args.quick else "results")
    out = Path(args.out) if args.out else default_out
    runs = Path(args.runs) if args.runs else Path("runs/reproduce-quick" if args.quick else "runs/reproduce")
    data = Path(args.data) if args.data else (runs / "data" if args.quick else DEFAULT_DATA)
    if args.results_md:
        md = Path(args.results_md)
    elif args.out is None or out.resolve() == default_out.resolve():
        md = Path("RESULTS.quick.md" if args.quick else "RESULTS.md")
    else:
        md = out / ("RESULTS.quick.md" if args.quick else "RESULTS.md")
    out.mkdir(parents=True, exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    ctx = Context(budget=budget, out=out, runs=runs, data_path=data, workers=args.workers,
                  progress=not args.no_progress, units=Units(out, not args.no_progress), device=args.device)
    res = run_pipeline(ctx)
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(build_report(ctx, res["table"], res["curves"], res["dropout"], res["guidance"], res["executor"],
                               res["timing"]))
    print(f"wrote {md} and {out}/ ({len(ctx.units.ran)} units run, {len(ctx.units.skipped)} reused, "
          f"{_hms(res['timing']['wall'])})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
