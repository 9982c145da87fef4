"""How much of the expert's success its wider view buys: SA-CADRL seeing 3, 2 or 1 nearest agents.

The learned policy's own observation holds one neighbour (the nearest); everything else it knows
of the others comes through the messages. SA-CADRL, the expert it imitates, considers the 3
nearest. This runs the privileged expert with its view cut to k nearest agents on the benchmark
seeds, so the row with k = 1 says what a perfect imitation of the expert would reach if the
messages added nothing, and the gap to k = 3 what they would have to carry.

``learner`` is the expert with the learner's information: the 3 nearest of the agents it could
know of, the cooperative ones (they talk, and their messages carry pose and radius) and its own
nearest neighbour (its observation), so a non-cooperative agent counts only while it is the
nearest; ``learner-r0.5`` takes such an agent's radius as 0.5 m (the random cases' mean: the
observation does not carry it), so the row says what a perfect imitation could reach with the
learner's view and what its messages can carry.

    .venv/bin/python benchmarks/expert_local_view.py [--agents 4,8,16] [--noncooperative 0,2]
        [--views 3,1,learner,learner-r0.5] [--seeds 1001,1002,1003] [--episodes 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from commgen_swarm.evaluation import run_episodes, summarize
from commgen_swarm.generators import generate
from commgen_swarm.policies.cadrl import CADRLPolicy
from commgen_swarm.policies.noncooperative import NonCooperativePolicy
from commgen_swarm.simulator import SimConfig


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def expert(view: str) -> CADRLPolicy:
    """The expert of a view: ``k`` (an integer: the k nearest), ``learner`` or ``learner-r<R>``."""
    if view.isdigit():
        return CADRLPolicy(max_observed=int(view))
    if view == "learner":
        return CADRLPolicy(learner_view=True)
    if view.startswith("learner-r"):
        return CADRLPolicy(learner_view=True, others_radius=float(view[len("learner-r"):]))
    raise ValueError(f"unknown view {view!r}: k (1-3), learner or learner-r<radius>")


def expert_cell(n: int, noncooperative: int, view: str, seed: int, episodes: int) -> dict:
    """Success / collision / time-out of the expert agents of one (N, k, view, seed) cell."""
    cases = generate("random", n, episodes, seed)
    names = ["cadrl"] * (n - noncooperative) + ["noncooperative"] * noncooperative
    policies = {"cadrl": expert(view), "noncooperative": NonCooperativePolicy()}
    result = run_episodes(cases, policies, names, SimConfig(), chunk_size=25)
    return summarize(result, agents=np.isin(result.assignment, ["cadrl"]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=_ints, default=[4, 8, 16])
    p.add_argument("--noncooperative", type=_ints, default=[0, 2])
    p.add_argument("--views", type=lambda t: [v for v in t.split(",") if v], default=["3", "1"],
                   help="what the expert considers: k nearest agents (1-3), learner, learner-r<radius>")
    p.add_argument("--seeds", type=_ints, default=[1001, 1002, 1003])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--json")
    args = p.parse_args(argv)
    rows = []
    print("SA-CADRL with its view cut to the k nearest agents (mean ± std over seeds)")
    for view in args.views:
        expert(view)  # a bad view fails here
    print(f"{'setting':<24} {'view':>12} {'success':>14} {'collision':>14} {'time-out':>10}")
    for n in args.agents:
        for nc in args.noncooperative:
            if nc >= n:
                continue
            for view in args.views:
                cells = [expert_cell(n, nc, view, s, args.episodes) for s in args.seeds]
                stat = {key: (float(np.mean([c[key] for c in cells])), float(np.std([c[key] for c in cells])))
                        for key in ("success", "collision", "timeout")}
                rows.append({"n": n, "noncooperative": nc, "view": view, **{k: v[0] for k, v in stat.items()},
                             "success_std": stat["success"][1], "seeds": args.seeds, "episodes": args.episodes})
                label = f"N={n}" + (f" ({nc} non-coop)" if nc else "")
                print(f"{label:<24} {view:>12} {stat['success'][0]:>7.3f} ± {stat['success'][1]:.3f} "
                      f"{stat['collision'][0]:>7.3f} ± {stat['collision'][1]:.3f} {stat['timeout'][0]:>10.3f}",
                      flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
