"""Fidelity check: SA-CADRL in our simulator vs. the package's own environment.

Reference figures (SA-CADRL measured in gym-collision-avoidance's own environment on its random
cases, 100 episodes per cell, dt 0.1, time-out 8x): success .995 / .988 / .990 for N = 4 / 6 / 8,
and .940 / .958 / .962 with 2 non-cooperative agents.

    .venv/bin/python benchmarks/expert_fidelity.py [--episodes 100] [--seed 0] [--json out.json]
        [--max-heading-change 0.5236]

Our success is over the SA-CADRL agents of each episode (the non-cooperative ones are not scored).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

from commgen_swarm.cli import main as cli_main

REFERENCE = {(4, 0): 0.995, (6, 0): 0.988, (8, 0): 0.990, (4, 2): 0.940, (6, 2): 0.958, (8, 2): 0.962}


def run(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--policy", default="cadrl")
    p.add_argument("--max-heading-change", type=float, default=math.pi)
    p.add_argument("--json")
    args = p.parse_args(argv)
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "eval.json"
        rc = cli_main(["eval", "--policy", args.policy, "--agents", "4,6,8", "--noncooperative", "0,2",
                       "--episodes", str(args.episodes), "--seed", str(args.seed), "--workers", str(args.workers),
                       "--max-heading-change", str(args.max_heading_change), "--json", str(out)])
        if rc:
            return rc
        rows = json.loads(out.read_text())["runs"]
    print(f"\nfidelity vs the reference environment ({args.policy}, {args.episodes} episodes per cell, "
          f"max heading change {args.max_heading_change:.4f} rad/step, {time.time() - t0:.0f} s)")
    print(f"{'N':>3} {'non-coop':>8} {'ours':>7} {'reference':>9} {'diff':>7}")
    table = []
    for row in rows:
        n = row["agents_per_episode"]
        k = 2 if "non-coop" in row["label"] else 0
        ref = REFERENCE.get((n, k))
        diff = row["success"] - ref if ref is not None else float("nan")
        print(f"{n:>3} {k:>8} {row['success']:>7.3f} {ref if ref is not None else float('nan'):>9.3f} {diff:>+7.3f}")
        table.append({"agents": n, "noncooperative": k, "success": row["success"], "collision": row["collision"],
                      "timeout": row["timeout"], "reference": ref, "difference": diff})
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": table, "seconds": time.time() - t0,
                                               "max_heading_change": args.max_heading_change}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(run())
