"""ORCA on the reference random cases: success, collision and time-out rates, and decision time.

    python benchmarks/orca_random_cases.py                       # 100 cases each of 4 and 8 agents
    python benchmarks/orca_random_cases.py --max-heading-change 0.5236 --full-turn-slowdown

An episode succeeds when every agent arrives; it counts as a collision (time-out) when any agent
collides (times out). Agent-level rates are over all agents of all episodes. Every case of one
size runs as one batch, so the decision time is amortised over the batch.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.generators import generate
from commgen_swarm.policies.orca import ORCAPolicy
from commgen_swarm.simulator import SimConfig, Simulator


def evaluate(policy: ORCAPolicy, num_agents: int, episodes: int, seed: int,
             config: SimConfig) -> dict[str, float]:
    sim = Simulator(generate("random", num_agents, episodes, seed=seed), config)
    controlled = np.ones(sim.state.status.shape, bool)
    policy.reset(sim.state, controlled, sim.config)
    decisions, start = 0, time.perf_counter()
    for _ in range(sim.max_steps()):
        if sim.done:
            break
        decisions += int(sim.state.active.sum())
        sim.step(policy.act(sim.state, controlled))
    elapsed = time.perf_counter() - start
    m = sim.agent_metrics()
    return {
        "success": m["success"].all(axis=1).mean(),
        "collision": m["collision"].any(axis=1).mean(),
        "timeout": m["timeout"].any(axis=1).mean(),
        "agent_success": m["success"].mean(),
        "agent_collision": m["collision"].mean(),
        "time_to_goal": float(np.nanmean(m["time_to_goal"])),
        "ms_per_decision": 1e3 * elapsed / max(decisions, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-agents", type=int, nargs="+", default=[4, 8])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-horizon", type=float, default=2.5, help="ORCA tau, s")
    parser.add_argument("--safety-margin", type=float, default=0.05, help="m")
    parser.add_argument("--sidestep-angle", type=float, default=math.pi / 2,
                        help="rad; 0 = textbook ORCA")
    parser.add_argument("--full-turn-slowdown", action="store_true")
    parser.add_argument("--max-heading-change", type=float, default=math.pi, help="rad per step")
    args = parser.parse_args()

    config = SimConfig(limits=AgentLimits(max_heading_change=args.max_heading_change))
    policy = ORCAPolicy(args.time_horizon, args.safety_margin, args.sidestep_angle,
                        args.full_turn_slowdown)
    print(f"{'N':>3} {'success':>8} {'collision':>9} {'timeout':>8} {'agent_succ':>10} "
          f"{'agent_coll':>10} {'ttg_s':>6} {'ms/dec':>7}")
    for n in args.num_agents:
        r = evaluate(policy, n, args.episodes, args.seed, config)
        print(f"{n:>3} {r['success']:>8.2f} {r['collision']:>9.2f} {r['timeout']:>8.2f} "
              f"{r['agent_success']:>10.3f} {r['agent_collision']:>10.3f} "
              f"{r['time_to_goal']:>6.2f} {r['ms_per_decision']:>7.3f}")


if __name__ == "__main__":
    main()
