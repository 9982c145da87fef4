"""How fast SA-CADRL decides: the package's query agent by agent against the batched query.

The privileged expert labels every demonstration and DAgger round and is a Table I row, so its
speed is much of data collection, relabelling and `reproduce`'s evaluation. This times, on the
same states, ``CADRLPolicy.act_row_by_row`` (the package's ``find_next_action`` for one agent at a
time) and ``CADRLPolicy.act`` (one batched query for every agent of the step,
``commgen_swarm.policies.cadrl_batched``), checks that they agree bit for bit, and then runs whole
episodes both ways.

    .venv/bin/python benchmarks/expert_speed.py [--agents 4,8] [--episodes 32] [--seed 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from commgen_swarm.evaluation import run_to_end
from commgen_swarm.generators import generate
from commgen_swarm.policies.cadrl import CADRLPolicy
from commgen_swarm.simulator import Simulator


class _RowByRow(CADRLPolicy):
    def act(self, state, controlled):
        return self.act_row_by_row(state, controlled)


def one_step(num_agents: int, episodes: int, seed: int, repeats: int = 3) -> dict:
    """ms per decision of one step of ``episodes`` x ``num_agents`` agents, 5 steps into the episodes."""
    sim = Simulator(generate("random", num_agents, episodes, seed))
    controlled = np.ones((episodes, num_agents), dtype=bool)
    driver = CADRLPolicy()
    driver.reset(sim.state, controlled, sim.config)
    for _ in range(5):
        sim.step(driver.act(sim.state, controlled))
    decisions = int(np.sum(sim.state.active))
    times = {}
    outs = {}
    for name, method in (("row_by_row", "act_row_by_row"), ("batched", "act")):
        best = np.inf
        for _ in range(repeats):
            policy = CADRLPolicy()
            policy.reset(sim.state, controlled, sim.config)
            t0 = time.perf_counter()
            outs[name] = getattr(policy, method)(sim.state, controlled)
            best = min(best, time.perf_counter() - t0)
        times[name] = 1e3 * best / decisions
    if not np.array_equal(outs["row_by_row"], outs["batched"]):
        raise SystemExit("the batched query and the package's disagree on this step")
    return {"decisions": decisions, **times}


def whole_episodes(num_agents: int, episodes: int, seed: int) -> dict:
    cases = generate("random", num_agents, episodes, seed)
    names = np.full((episodes, num_agents), "cadrl", dtype=object)
    out, metrics = {}, {}
    for name, cls in (("row_by_row", _RowByRow), ("batched", CADRLPolicy)):
        t0 = time.perf_counter()
        metrics[name], _ = run_to_end(Simulator(cases), {"cadrl": cls()}, names)
        out[name] = time.perf_counter() - t0
    same = all(np.array_equal(metrics["row_by_row"][k], metrics["batched"][k],
                              equal_nan=metrics["batched"][k].dtype.kind == "f") for k in metrics["batched"])
    return {**out, "identical": same, "success": float(metrics["batched"]["success"].mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", default="4,8")
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    for n in [int(x) for x in args.agents.split(",")]:
        step = one_step(n, args.episodes, args.seed)
        print(f"N={n}: one step of {step['decisions']} decisions: agent by agent {step['row_by_row']:.3f} ms, "
              f"batched {step['batched']:.3f} ms per decision ({step['row_by_row'] / step['batched']:.1f}x)")
        ep = whole_episodes(n, max(4, args.episodes // 4), args.seed + 1)
        print(f"N={n}: {max(4, args.episodes // 4)} whole episodes: agent by agent {ep['row_by_row']:.1f} s, "
              f"batched {ep['batched']:.1f} s ({ep['row_by_row'] / ep['batched']:.1f}x), outcomes identical: "
              f"{ep['identical']}, success {ep['success']:.3f}")


if __name__ == "__main__":
    main()
