"""How much of its previous plan the warm start keeps (docs/POLICY.md, "Why S > 1 costs").

    python benchmarks/warm_start_commitment.py [--checkpoints checkpoints/commgen-paper,checkpoints/commgen-paper-plan]
        [--agents 4] [--episodes 50] [--seed 1001] [--euler-steps 5] [--guidance 1]

Each checkpoint drives random cases with the warm start of Eqs. 17-18 (S Euler steps, alpha =
1 - 1/S). At every decision of every agent three first commands are compared: the warm-started
one ``a``, the one the previous plan had for this step (its second command, ``p``: what the
agent would do if it kept its plan), and a fresh sample ``f`` of the same network at the same
state (S steps from new noise, no warm start). The commitment per channel is
``1 - sum|a - p| / sum|f - p|``: 0 when the warm start moves as far from the old plan as a
fresh sample would, 1 when it keeps the old plan whole. Prints one row per checkpoint.
"""

from __future__ import annotations

import argparse

import numpy as np

from commgen_swarm.evaluation import rollout
from commgen_swarm.generators import generate
from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.observation import local_observations
from commgen_swarm.policies.commgen import CommgenPolicy
from commgen_swarm.simulator import Simulator


def commitment(checkpoint: str, n: int, episodes: int, seed: int, steps: int, w: float) -> tuple[np.ndarray, int]:
    """-> (commitment [2] for speed and heading change, decisions counted)."""
    driver = CommgenPolicy.from_options(checkpoint=checkpoint, seed=seed, shield=False, euler_steps=steps,
                                        guidance_weight=w)
    if driver.swarm.model.config.message_pose:
        raise SystemExit(f"{checkpoint}: a message_pose model; this probe feeds observations only")
    fresh = SwarmPolicy(driver.swarm.model, driver.swarm.inference.model_copy(update={"warm_start": False}))
    fresh.reset(n, seed + 1, episodes)
    sim = Simulator(generate("random", n, episodes, seed))
    names = np.full((episodes, n), "commgen")
    kept, moved, free = np.zeros(2), np.zeros(2), np.zeros(2)
    count, memory = 0, {}

    def on_step(state, _actions):
        nonlocal count
        plans = driver.swarm.current_plans()                       # [B, N, K, 2] after this decision
        active = state.active
        obs = local_observations(state.position, state.velocity, state.heading, state.goal,
                                 state.radius, state.pref_speed)
        fresh.act_batch(obs, driver.comm_mask(state, np.ones_like(active)), active)
        sample = fresh.current_plans()[:, :, 0]
        previous = memory.get("plans")
        if previous is not None:
            rows = active & memory["active"]
            p = previous[:, :, 1][rows]
            moved[:] += np.abs(plans[:, :, 0][rows] - p).sum(0)
            free[:] += np.abs(sample[rows] - p).sum(0)
            count += int(rows.sum())
        memory["plans"], memory["active"] = plans.copy(), active.copy()

    rollout(sim, {"commgen": driver}, names, on_step=on_step)
    return 1.0 - moved / np.maximum(free, 1e-12), count


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoints", default="checkpoints/commgen-paper,checkpoints/commgen-paper-plan")
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1001)
    p.add_argument("--euler-steps", type=int, default=5)
    p.add_argument("--guidance", type=float, default=1.0)
    args = p.parse_args(argv)
    print(f"N={args.agents}, S={args.euler_steps}, w={args.guidance}, {args.episodes} cases of seed {args.seed}")
    print("| checkpoint | commitment: speed | commitment: heading change | decisions |")
    print("| --- | --- | --- | --- |")
    for ckpt in args.checkpoints.split(","):
        c, count = commitment(ckpt, args.agents, args.episodes, args.seed, args.euler_steps, args.guidance)
        print(f"| {ckpt} | {c[0]:.2f} | {c[1]:.2f} | {count} |")


if __name__ == "__main__":
    main()
