"""What the local safety filter does on its own: go-to-goal agents behind it, random cases.

The shipped learned policy runs behind the filter (commgen_swarm/shield.py); this puts the
simplest policy there is, "turn to the goal and drive", behind the same filter, on the benchmark
seeds, so the difference between the two is what the learned policy adds. Non-cooperative agents
(when asked for) drive to their goal without any filter and are not scored.

    .venv/bin/python benchmarks/filter_alone.py [--agents 4,8] [--noncooperative 0,2]
        [--seeds 1001,1002,1003] [--episodes 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from commgen_swarm.evaluation import run_episodes, summarize
from commgen_swarm.generators import generate
from commgen_swarm.policies.noncooperative import NonCooperativePolicy
from commgen_swarm.policies.shielded import ShieldedPolicy
from commgen_swarm.simulator import SimConfig


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def filter_alone(n: int, noncooperative: int, seed: int, episodes: int) -> dict:
    """Success / collision / time-out of the filtered go-to-goal agents of one (N, k, seed) cell."""
    cases = generate("random", n, episodes, seed)
    names = ["filtered"] * (n - noncooperative) + ["noncooperative"] * noncooperative
    policies = {"filtered": ShieldedPolicy(NonCooperativePolicy()), "noncooperative": NonCooperativePolicy()}
    result = run_episodes(cases, policies, names, SimConfig(), chunk_size=25)
    return summarize(result, agents=np.isin(result.assignment, ["filtered"]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=_ints, default=[4, 8])
    p.add_argument("--noncooperative", type=_ints, default=[0, 2])
    p.add_argument("--seeds", type=_ints, default=[1001, 1002, 1003])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--json")
    args = p.parse_args(argv)
    rows = []
    print("go-to-goal behind the local safety filter (mean ± std over seeds)")
    print(f"{'setting':<22} {'success':>14} {'collision':>14} {'time-out':>10}")
    for n in args.agents:
        for k in args.noncooperative:
            if k >= n:
                continue
            cells = [filter_alone(n, k, s, args.episodes) for s in args.seeds]
            stat = {key: (float(np.mean([c[key] for c in cells])), float(np.std([c[key] for c in cells])))
                    for key in ("success", "collision", "timeout")}
            rows.append({"n": n, "noncooperative": k, **{key: v[0] for key, v in stat.items()},
                         "success_std": stat["success"][1], "seeds": args.seeds, "episodes": args.episodes})
            label = f"N={n}" + (f" ({k} non-coop)" if k else "")
            print(f"{label:<22} {stat['success'][0]:>7.3f} ± {stat['success'][1]:.3f} "
                  f"{stat['collision'][0]:>7.3f} ± {stat['collision'][1]:.3f} {stat['timeout'][0]:>10.3f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
