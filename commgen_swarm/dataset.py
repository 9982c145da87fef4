"""Expert demonstrations: collection and the on-disk format.

A dataset is a folder::

    scenes.npz   uncompressed numpy arrays (np.load(..., mmap_mode="r") friendly), S scenes
    meta.json    how it was made (generator, seed, episodes, horizon, dt, limits, timings)

One *scene* is one episode at one step, with all N agents (messages need peers):

==============  ==================  ==========================================================
key             shape / dtype       meaning
==============  ==================  ==========================================================
obs             [S, N, 8] float32   local observation o_t (commgen_swarm.observation)
next_obs        [S, N, 8] float32   local observation o_{t+1}, after the step was executed
actions         [S, N, K, 2] f32    the expert's executed actions a_t .. a_{t+K-1}
                                    ([speed, heading change]); past the agent's last action
                                    padded with [0, 0] (a done agent stands still)
action_mask     [S, N, K] bool      True where ``actions`` is a real executed action
global_ref      [S, N, 4] float32   privileged g_t = [p_x, p_y, goal_x, goal_y] (world frame)
state           [S, N, 7] float32   full state [p_x, p_y, heading, v_x, v_y, radius, v_pref]
active          [S, N] bool         the agent acts at this step (not yet done)
expert          [S, N] bool         the agent is driven by the expert (False: non-cooperative)
episode         [S] int32           episode index (seed of the case: [seed, episode])
step            [S] int32           step index t within the episode
==============  ==================  ==========================================================

Scenes are recorded while at least one agent of the episode is active. Done agents stay in the
scene as obstacles (``active`` False) and have ``action_mask`` False.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.evaluation import rollout
from commgen_swarm.generators import random_case
from commgen_swarm.simulator import Cases, SimConfig, Simulator

FORMAT_VERSION = 1
FIELDS = ("obs", "next_obs", "actions", "action_mask", "global_ref", "state", "active",
          "expert", "episode", "step")


@dataclass
class SceneDataset:
    """In-memory view of a dataset folder (see module doc for the fields)."""

    obs: np.ndarray
    next_obs: np.ndarray
    actions: np.ndarray
    action_mask: np.ndarray
    global_ref: np.ndarray
    state: np.ndarray
    active: np.ndarray
    expert: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def num_agents(self) -> int:
        return self.obs.shape[1]

    @property
    def horizon(self) -> int:
        return self.actions.shape[2]

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in FIELDS}

    def select_episodes(self, episodes: np.ndarray) -> "SceneDataset":
        keep = np.isin(self.episode, episodes)
        return SceneDataset(**{k: v[keep] for k, v in self.arrays().items()}, meta=dict(self.meta))


def save_dataset(data: SceneDataset, folder: str | os.PathLike) -> Path:
    """Write ``scenes.npz`` and ``meta.json`` (atomically: a crash leaves no half file)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / "scenes.tmp.npz"
    np.savez(tmp, **data.arrays())
    os.replace(tmp, folder / "scenes.npz")
    meta = dict(data.meta, format_version=FORMAT_VERSION, scenes=len(data),
                num_agents=data.num_agents, horizon=data.horizon)
    (folder / "meta.json").write_text(json.dumps(meta, indent=2))
    return folder


def load_dataset(folder: str | os.PathLike) -> SceneDataset:
    """Load a dataset folder written by :func:`save_dataset` / ``commgen-swarm collect``."""
    folder = Path(folder)
    path = folder / "scenes.npz"
    if not path.exists():
        raise FileNotFoundError(
            f"no dataset at {folder} (missing scenes.npz); make one with `commgen-swarm collect --out {folder}`"
        )
    meta = json.loads((folder / "meta.json").read_text()) if (folder / "meta.json").exists() else {}
    if meta.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
        raise ValueError(f"{folder}: dataset format {meta.get('format_version')} != {FORMAT_VERSION}")
    with np.load(path) as z:
        missing = set(FIELDS) - set(z.files)
        if missing:
            raise ValueError(f"{path} lacks fields {sorted(missing)}")
        arrays = {k: z[k] for k in FIELDS}
    return SceneDataset(**arrays, meta=meta)


def future_actions(executed: np.ndarray, acted: np.ndarray, horizon: int):
    """Chunks of the next K executed actions.

    executed: [T, N, 2] actions executed at each step; acted: [T, N] bool (agent was active).
    Returns (actions [T, N, K, 2], mask [T, N, K]); padding is [0, 0] with mask False.
    """
    t_len, n = acted.shape
    padded = np.zeros((t_len + horizon, n, 2), dtype=executed.dtype)
    padded_mask = np.zeros((t_len + horizon, n), dtype=bool)
    padded[:t_len] = np.where(acted[..., None], executed, 0.0)
    padded_mask[:t_len] = acted
    idx = np.arange(t_len)[:, None] + np.arange(horizon)[None, :]  # [T, K]
    actions = padded[idx].transpose(0, 2, 1, 3)  # [T, K, N, 2] -> [T, N, K, 2]
    mask = padded_mask[idx].transpose(0, 2, 1)
    return actions, mask


def record_episodes(
    cases: Cases,
    policies: dict,
    assignment: np.ndarray,
    sim_config: SimConfig,
    horizon: int,
    episode_ids: np.ndarray,
    expert_name: str = "cadrl",
) -> SceneDataset:
    """Roll a batch of cases and return their scenes (see module doc)."""
    sim = Simulator(cases, sim_config)
    frames: list[dict] = []

    def on_step(state, actions):
        frames.append({
            "obs": sim.observations(),
            "global_ref": sim.global_reference(),
            "state": np.concatenate([state.position, state.heading[..., None], state.velocity,
                                     state.radius[..., None], state.pref_speed[..., None]], -1),
            "active": state.active.copy(),
            "live": ~sim.episode_done,
        })

    executed, next_obs = [], []

    def after_step(state):  # executed (clipped) actions and o_{t+1}
        executed.append(state.last_action.copy())
        next_obs.append(sim.observations())

    rollout(sim, policies, assignment, on_step=on_step, after_step=after_step)

    b = cases.batch_size
    stack = lambda key: np.stack([f[key] for f in frames], axis=1)  # [B, T, ...]
    obs, gref, state = stack("obs"), stack("global_ref"), stack("state")
    active, live = stack("active"), stack("live")
    exec_a = np.stack(executed, axis=1)
    nxt = np.stack(next_obs, axis=1)
    expert = np.asarray(assignment == expert_name)
    out = {k: [] for k in FIELDS}
    for e in range(b):
        t_mask = live[e]
        acts, amask = future_actions(exec_a[e][t_mask], active[e][t_mask], horizon)
        t_count = int(t_mask.sum())
        out["obs"].append(obs[e][t_mask])
        out["next_obs"].append(nxt[e][t_mask])
        out["actions"].append(acts)
        out["action_mask"].append(amask)
        out["global_ref"].append(gref[e][t_mask])
        out["state"].append(state[e][t_mask])
        out["active"].append(active[e][t_mask])
        out["expert"].append(np.broadcast_to(expert[e], (t_count, cases.num_agents)))
        out["episode"].append(np.full(t_count, episode_ids[e]))
        out["step"].append(np.arange(t_count))
    cat = {k: np.concatenate(v) for k, v in out.items()}
    dtypes = {"action_mask": bool, "active": bool, "expert": bool, "episode": np.int32, "step": np.int32}
    return SceneDataset(**{k: v.astype(dtypes.get(k, np.float32)) for k, v in cat.items()})


@dataclass
class CollectSpec:
    """What to collect (kept in meta.json)."""

    episodes: int = 4000
    num_agents: int = 4
    seed: int = 0
    horizon: int = 8
    noncooperative_fraction: float = 0.25
    dt: float = 0.1
    goal_tolerance: float = 0.2
    timeout_ratio: float = 8.0
    max_heading_change: float = float(np.pi)
    expert_radius_margin: float = 0.0
    chunk: int = 16

    def sim_config(self) -> SimConfig:
        return SimConfig(self.dt, self.goal_tolerance, self.timeout_ratio,
                         AgentLimits(max_heading_change=self.max_heading_change))


def episode_setup(spec: CollectSpec, episode: int):
    """Case and policy assignment of one demonstration episode (seeded by [seed, episode]).

    A fraction ``noncooperative_fraction`` of episodes has 1 or 2 non-cooperative agents, so the
    learner also sees peers that do not react (their actions are not imitated).
    ``expert_radius_margin`` > 0 makes the expert keep that much more clearance per agent (it plans
    with grown radii; the recorded observations keep the true radii), a demonstration that leaves
    the imitator room for its own errors."""
    rng = np.random.default_rng([spec.seed, episode])
    case = random_case(rng, spec.num_agents)
    names = np.array(["cadrl"] * spec.num_agents, dtype=object)
    if spec.num_agents > 1 and rng.uniform() < spec.noncooperative_fraction:
        k = int(rng.integers(1, min(2, spec.num_agents - 1) + 1))
        names[rng.choice(spec.num_agents, size=k, replace=False)] = "noncooperative"
    return case, names


def _collect_chunk(args) -> SceneDataset:
    spec, episodes = args
    from commgen_swarm.policies.cadrl import CADRLPolicy
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy

    setups = [episode_setup(spec, int(e)) for e in episodes]
    cases = Cases.concatenate([c for c, _ in setups])
    assignment = np.stack([a for _, a in setups])
    policies = {"cadrl": _worker_expert(CADRLPolicy, spec.expert_radius_margin),
                "noncooperative": NonCooperativePolicy()}
    return record_episodes(cases, policies, assignment, spec.sim_config(), spec.horizon,
                           np.asarray(episodes))


_EXPERT = None


def _worker_expert(factory, radius_margin: float):
    global _EXPERT  # one expert per worker process, loaded once (policy state is reset per chunk)
    if _EXPERT is None or _EXPERT.radius_margin != radius_margin:
        _EXPERT = factory(radius_margin)
    return _EXPERT


def _chunk_path(parts: Path, episodes: np.ndarray) -> Path:
    return parts / f"episodes_{int(episodes[0]):06d}_{int(episodes[-1]):06d}.npz"


def _load_part(path: Path) -> SceneDataset:
    with np.load(path) as z:
        return SceneDataset(**{k: z[k] for k in FIELDS})


def _save_part(data: SceneDataset, path: Path) -> None:
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **data.arrays())
    os.replace(tmp, path)


def collect(spec: CollectSpec, out: str | os.PathLike, workers: int = 2, progress: bool = True) -> SceneDataset:
    """Roll the expert on ``spec.episodes`` random cases in parallel and write the dataset.

    Every finished chunk of episodes is saved at once under ``OUT/parts/``; a killed collection
    restarted with the same spec resumes from the chunks already there. The result does not
    depend on ``workers`` (episode e always uses seed [seed, e])."""
    import multiprocessing as mp

    from tqdm.auto import tqdm

    out = Path(out)
    parts_dir = out / "parts"
    parts_dir.mkdir(parents=True, exist_ok=True)
    spec_file = parts_dir / "spec.json"
    # chunks only depend on everything but the episode count: a shorter or longer collection with
    # the same spec reuses them
    spec_json = json.dumps({k: getattr(spec, k) for k in spec.__dataclass_fields__ if k != "episodes"},
                           sort_keys=True)
    if spec_file.exists() and spec_file.read_text() != spec_json:
        raise ValueError(f"{parts_dir} holds chunks of a different collection; delete it or use another --out")
    spec_file.write_text(spec_json)

    chunks = [np.arange(lo, min(lo + spec.chunk, spec.episodes)) for lo in range(0, spec.episodes, spec.chunk)]
    todo = [c for c in chunks if not _chunk_path(parts_dir, c).exists()]
    t0 = time.time()
    bar = tqdm(total=spec.episodes, initial=spec.episodes - sum(len(c) for c in todo), desc="collect",
               unit="ep", disable=not progress, dynamic_ncols=True)
    tasks = [(spec, c) for c in todo]
    if workers <= 1 or len(todo) <= 1:
        results = map(_collect_chunk, tasks)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(workers)
        results = pool.imap(_collect_chunk, tasks)
    try:
        for c, part in zip(todo, results):
            _save_part(part, _chunk_path(parts_dir, c))
            bar.update(len(c))
    finally:
        if pool is not None:
            pool.terminate()
        bar.close()
    parts = [_load_part(_chunk_path(parts_dir, c)) for c in chunks]
    merged = SceneDataset(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in FIELDS})
    merged.meta = {
        "generator": "random",
        "expert": "SA-CADRL (gym-collision-avoidance 0.0.3, no_constr/none iter 1000)",
        **{k: getattr(spec, k) for k in spec.__dataclass_fields__},
        "collection_seconds_this_run": round(time.time() - t0, 1),
        "resumed_chunks": len(chunks) - len(todo),
        "workers": workers,
    }
    save_dataset(merged, out)
    return merged
