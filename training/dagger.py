"""DAgger relabelling: roll the learned policy, ask the expert what it would do in the states the
learner actually visits (Ross et al., 2011).

Behaviour cloning only sees states on the expert's own paths; small errors carry the learner off
them and it has never seen how to recover. Here the current checkpoint drives the agents (random
4-agent cases, some episodes with non-cooperative agents, as in the demonstrations) while
the expert (SA-CADRL, or with ``--expert`` ORCA or GA3C-CADRL) runs in shadow mode on the same world state and labels every learner agent's step with
its command. The learner is the network alone (no safety filter), with the agent count and the
share of silent timesteps (``--dropout``, the evaluation's blackout model) given, so the states it
visits with more agents or without messages get labels too. The result is a scene dataset in the usual format whose action chunks hold only the
first action (``action_mask[..., 0]``; the rest is unknown, not "stand still"), marked
``meta["labels"] = "first_action"`` so training does not read the padding as a stop.

    python -m commgen_swarm.training.dagger --checkpoint runs/r2/latest --episodes 300 --seed 7 --out data/dagger_r2
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from commgen_swarm.dataset import FIELDS, CollectSpec, SceneDataset, episode_setup, save_dataset
from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.policies import make_policy
from commgen_swarm.policies.cadrl import CADRLPolicy
from commgen_swarm.policies.commgen import CommgenPolicy
from commgen_swarm.policies.noncooperative import NonCooperativePolicy
from commgen_swarm.policies.registry import PRIVILEGED_POLICIES
from commgen_swarm.simulator import Cases, Simulator


EXPERTS = PRIVILEGED_POLICIES  # the registry's privileged policies: cadrl, ga3c, orca


def make_expert(name: str, radius_margin: float = 0.0, others_margin: float = 0.0,
                others_radius: float | None = None):
    """The relabelling expert: SA-CADRL (``cadrl``, the demonstrations' expert; ``radius_margin``
    grows the radii it plans with, ``others_margin`` those of the agents the learner does not
    drive: the non-cooperative ones; ``others_radius`` plans those as that large, whatever their
    size), ORCA or GA3C-CADRL (beyond the paper: other privileged experts)."""
    if name not in EXPERTS:
        raise ValueError(f"unknown expert {name!r}; choose one of {', '.join(EXPERTS)}")
    if name == "cadrl":
        return CADRLPolicy(radius_margin, others_margin=others_margin, others_radius=others_radius)
    if radius_margin or others_margin or others_radius is not None:
        raise ValueError(f"--expert-radius-margin / --expert-others-margin apply to the cadrl expert only, not {name}")
    return make_policy(name)


def relabel(swarm: SwarmPolicy, episodes: int, seed: int, horizon: int, batch: int = 50,
            radius_margin: float = 0.0, max_steps: int | None = None, noncooperative_fraction: float = 0.25,
            progress: bool = True, num_agents: int = 4, dropout: float = 0.0, expert: str = "cadrl",
            workers: int = 2, others_margin: float = 0.0, others_radius: float | None = None) -> SceneDataset:
    """Roll ``swarm`` (the network alone) on ``episodes`` random cases, ``batch`` episodes stepped
    together, and label every learner step with the expert's command. The batches are spread over
    ``workers`` processes of one thread each (the learner's steps and the expert's batched query,
    ``CADRLPolicy.act``, share the time); the dataset does not depend on ``workers`` (each batch's cases and noise are keyed
    on its episodes, and the batches are joined in order)."""
    import functools
    import multiprocessing as mp

    from commgen_swarm.compute import set_compute_threads

    if expert not in EXPERTS:
        raise ValueError(f"unknown expert {expert!r}; choose one of {', '.join(EXPERTS)}")
    make_expert(expert, radius_margin, others_margin, others_radius)  # a bad expert or margin fails here, not in a worker
    spec = CollectSpec(episodes=episodes, seed=seed, horizon=horizon, noncooperative_fraction=noncooperative_fraction,
                       num_agents=num_agents)
    batches = [np.arange(lo, min(lo + batch, episodes)) for lo in range(0, episodes, batch)]
    task = functools.partial(_relabel_batch, swarm, spec, seed, dropout, expert, (radius_margin, others_margin, others_radius),
                             max_steps)
    t0 = time.time()
    pool = None
    if workers <= 1 or len(batches) <= 1:
        results = map(task, batches)
    else:
        pool = mp.get_context("fork").Pool(workers, initializer=set_compute_threads, initargs=(1,))
        results = pool.imap(task, batches)
    parts, scenes = [], 0
    try:
        for ids, part in zip(batches, results):
            parts.append(part)
            scenes += len(part["episode"])
            if progress:
                print(f"dagger: {ids[-1] + 1}/{episodes} episodes, {scenes} scenes, {time.time() - t0:.0f} s", flush=True)
    finally:
        if pool is not None:
            pool.terminate()
    dtypes = {"action_mask": bool, "active": bool, "expert": bool, "episode": np.int32, "step": np.int32}
    cat = {k: np.concatenate([p[k] for p in parts]).astype(dtypes.get(k, np.float32)) for k in FIELDS}
    return SceneDataset(**cat, meta={"labels": "first_action", "generator": "random", "seed": seed,
                                     "episodes": episodes, "relabel_expert": {"cadrl": "SA-CADRL", "orca": "ORCA", "ga3c": "GA3C-CADRL"}[expert],
                                     "expert_radius_margin": radius_margin, "expert_others_margin": others_margin,
                                     "expert_others_radius": others_radius,
                                     "noncooperative_fraction": noncooperative_fraction, "num_agents": num_agents,
                                     "dropout": dropout, "seconds": round(time.time() - t0, 1), "workers": workers})


def _relabel_batch(swarm: SwarmPolicy, spec: CollectSpec, seed: int, dropout: float, expert_name: str,
                   margins: tuple[float, float, float | None], max_steps: int | None, ids: np.ndarray) -> dict[str, np.ndarray]:
    """One batch of episodes ``ids`` rolled to the end: every field of the scenes it visited.
    margins: the expert's (radius_margin, others_margin, others_radius)."""
    horizon = spec.horizon
    out = {k: [] for k in FIELDS}
    expert = make_expert(expert_name, *margins)
    setups = [episode_setup(spec, int(e)) for e in ids]
    cases = Cases.concatenate([c for c, _ in setups])
    names = np.stack([a for _, a in setups])
    learner_mask = names == "cadrl"  # the learner takes the expert's seats
    sim = Simulator(cases, spec.sim_config())
    learner = CommgenPolicy(swarm, seed=seed * 7919 + int(ids[0]), dropout=dropout)
    noncoop = NonCooperativePolicy()
    learner.reset(sim.state, learner_mask, sim.config)
    expert.reset(sim.state, learner_mask, sim.config)
    noncoop.reset(sim.state, ~learner_mask, sim.config)
    steps = np.zeros(len(ids), dtype=np.int32)
    for _ in range(min(sim.max_steps(), max_steps or 10**9)):
        if sim.done:
            break
        s = sim.state
        live = ~sim.episode_done
        obs, gref = sim.observations(), sim.global_reference()
        state = np.concatenate([s.position, s.heading[..., None], s.velocity, s.radius[..., None],
                                s.pref_speed[..., None]], -1)
        active = s.active.copy()
        a_learn = learner.act(s, learner_mask)
        a_exp = sim.config.limits.clip(expert.act(s, learner_mask), s.pref_speed)
        a_nc = noncoop.act(s, ~learner_mask)
        sim.step(np.where(learner_mask[..., None], a_learn, a_nc))
        nxt = sim.observations()
        labelled = learner_mask & active
        actions = np.zeros(obs.shape[:2] + (horizon, 2), dtype=np.float32)
        actions[:, :, 0] = np.where(labelled[..., None], a_exp, 0.0)
        mask = np.zeros(obs.shape[:2] + (horizon,), dtype=bool)
        mask[:, :, 0] = labelled
        rows = np.nonzero(live)[0]
        for key, val in (("obs", obs), ("next_obs", nxt), ("actions", actions), ("action_mask", mask),
                         ("global_ref", gref), ("state", state), ("active", active), ("expert", learner_mask)):
            out[key].append(val[rows])
        out["episode"].append(ids[rows])
        out["step"].append(steps[rows])
        steps += 1
    return {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m commgen_swarm.training.dagger", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--seed", type=int, default=7, help="case seed (use one the demonstrations did not)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--euler-steps", type=int, default=None)
    parser.add_argument("--guidance", type=float, default=None)
    parser.add_argument("--expert", choices=EXPERTS, default="cadrl",
                        help="who labels the visited states (default cadrl: SA-CADRL, the demonstrations' expert)")
    parser.add_argument("--expert-radius-margin", type=float, default=0.0)
    parser.add_argument("--expert-others-margin", type=float, default=0.0,
                        help="m: SA-CADRL also plans as if the agents the learner does not drive (the "
                             "non-cooperative ones) were this much larger (beyond the paper: a warier expert)")
    parser.add_argument("--expert-others-radius", type=float, default=None,
                        help="m: SA-CADRL plans the agents the learner does not drive as this large, "
                             "whatever their size (their radius is not in the learner's view; beyond the paper)")
    parser.add_argument("--max-steps", type=int, default=None, help="record at most this many steps per episode")
    parser.add_argument("--batch", type=int, default=50, help="episodes stepped together")
    parser.add_argument("--noncooperative-fraction", type=float, default=0.25,
                        help="share of episodes with 1-2 non-cooperative agents (as in the demonstrations)")
    parser.add_argument("--agents", type=int, default=4, help="agents per case")
    parser.add_argument("--dropout", type=float, default=0.0,
                        help="fraction of each episode's timesteps without messages while the learner drives")
    parser.add_argument("--workers", type=int, default=2, help="processes the batches are spread over")
    args = parser.parse_args(argv)
    if args.agents < 2 or not 0.0 <= args.dropout <= 1.0:
        parser.error("--agents must be >= 2 and --dropout in [0, 1]")
    overrides = {k: v for k, v in (("euler_steps", args.euler_steps), ("guidance_weight", args.guidance)) if v is not None}
    swarm = SwarmPolicy.from_pretrained(args.checkpoint, shield=False, **overrides)
    data = relabel(swarm, args.episodes, args.seed, swarm.horizon, batch=args.batch,
                   radius_margin=args.expert_radius_margin, max_steps=args.max_steps,
                   noncooperative_fraction=args.noncooperative_fraction, num_agents=args.agents,
                   dropout=args.dropout, expert=args.expert, workers=args.workers,
                   others_margin=args.expert_others_margin, others_radius=args.expert_others_radius)
    save_dataset(data, args.out)
    print(f"wrote {args.out}: {len(data)} scenes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
