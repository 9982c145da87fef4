"""Why cooperative agents fail beside non-cooperative ones: each failure classified by what it hit.

    python benchmarks/noncoop_failures.py [--agents 4] [--noncooperative 2] [--seeds 1001,1002,1003] \
        [--episodes 50] [--policies commgen,cadrl]

For every cooperative agent that did not arrive: a time-out, or a collision with a non-cooperative
agent, with a cooperative one, or with an agent already at its goal (done agents stay where they
stopped); and for collisions, whether the agent it hit was the neighbour its own 8-number
observation showed the step before (the learner sees one neighbour), whether it came from
behind (outside the agent's front half-plane), and whether it had collided before (it stands
where it stopped). ``commgen`` is the shipped network alone;
``commgen-talk`` is the counterfactual where the non-cooperative agents also broadcast the
network's message of their own observation and pose (they still act non-cooperatively): what
the cooperative agents would do if the silent agents were not silent; ``commgen-filter`` is the
shipped network behind the safety filter as ``random_8_noncoop_2.yaml`` ships it. Prints one table; the
rates are over cooperative agents.
"""

from __future__ import annotations

import argparse

import numpy as np

from commgen_swarm.episode import ARRIVED, COLLIDED, TIMED_OUT
from commgen_swarm.evaluation import rollout
from commgen_swarm.generators import generate
from commgen_swarm.observation import nearest_neighbours
from commgen_swarm.policies import make_policies
from commgen_swarm.policies.commgen import CommgenPolicy
from commgen_swarm.simulator import Simulator


FILTER_AS_SHIPPED = {"messages": "senders", "silent_horizon_s": 1.5, "silent_margin": 0.4}


class _EveryoneTalks(CommgenPolicy):
    """The learned policy, hearing every agent's message, its own or not (a counterfactual probe)."""

    def comm_mask(self, state, controlled):
        return super().comm_mask(state, np.ones_like(controlled))


def classify(policy: str, n: int, k: int, seed: int, episodes: int) -> dict[str, int]:
    talk, filtered = policy == "commgen-talk", policy == "commgen-filter"
    policy = "commgen" if (talk or filtered) else policy
    names = np.array([policy] * (n - k) + ["noncooperative"] * k)
    options = {"checkpoint": "checkpoints/commgen-default", "seed": seed, "shield": False} if policy == "commgen" else {}
    if filtered:  # behind the filter as random_8_noncoop_2.yaml ships it
        options.update(shield=dict(FILTER_AS_SHIPPED), ignore_arrived=0.2)
    policies = make_policies(tuple(sorted(set(names))), **options)
    if talk:
        policies["commgen"] = _EveryoneTalks.from_options(**options)
    sim = Simulator(generate("random", n, episodes, seed))
    assignment = np.broadcast_to(names, (episodes, n))
    coop = assignment != "noncooperative"
    counts = dict.fromkeys(["agents", "arrived", "timeout", "hit_noncoop", "hit_coop", "hit_done",
                            "partner_was_observed", "partner_from_behind", "partner_stopped"], 0)
    seen = {}

    def before(state, _actions):
        seen["nearest"] = nearest_neighbours(state.position, state.radius, None)[0]
        seen["status"], seen["position"], seen["heading"] = state.status.copy(), state.position.copy(), state.heading.copy()

    def after(state):
        new = (state.status == COLLIDED) & (seen["status"] != COLLIDED) & coop
        for b, i in zip(*np.nonzero(new)):
            gap = np.linalg.norm(state.position[b] - state.position[b, i], axis=-1) - state.radius[b] - state.radius[b, i]
            gap[i] = np.inf
            j = int(np.argmin(gap))
            if seen["status"][b, j] == ARRIVED:
                counts["hit_done"] += 1
            elif assignment[b, j] == "noncooperative":
                counts["hit_noncoop"] += 1
            else:
                counts["hit_coop"] += 1
            counts["partner_was_observed"] += int(seen["nearest"][b, i] == j)
            counts["partner_stopped"] += int(seen["status"][b, j] == COLLIDED)  # collided before: it stands there
            rel = seen["position"][b, j] - seen["position"][b, i]
            ahead = rel @ np.array([np.cos(seen["heading"][b, i]), np.sin(seen["heading"][b, i])])
            counts["partner_from_behind"] += int(ahead < 0)

    rollout(sim, policies, assignment, on_step=before, after_step=after)
    status = sim.state.status
    counts["agents"] = int(coop.sum())
    counts["arrived"] = int(((status == ARRIVED) & coop).sum())
    counts["timeout"] = int(((status == TIMED_OUT) & coop).sum())
    return counts


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--noncooperative", type=int, default=2)
    p.add_argument("--seeds", default="1001,1002,1003")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--policies", default="commgen,cadrl")
    args = p.parse_args(argv)
    print(f"N={args.agents}, {args.noncooperative} non-cooperative; rates over cooperative agents")
    print("| policy | success | time-out | hit a non-coop | hit a coop | hit a done agent | of the hits: partner observed / from behind / had collided before |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for policy in args.policies.split(","):
        total: dict[str, int] = {}
        for seed in (int(s) for s in args.seeds.split(",")):
            for key, value in classify(policy, args.agents, args.noncooperative, seed, args.episodes).items():
                total[key] = total.get(key, 0) + value
        a = total["agents"]
        hits = total["hit_noncoop"] + total["hit_coop"] + total["hit_done"]
        print(f"| {policy} | {total['arrived'] / a:.3f} | {total['timeout'] / a:.3f} | {total['hit_noncoop'] / a:.3f} | "
              f"{total['hit_coop'] / a:.3f} | {total['hit_done'] / a:.3f} | "
              f"{total['partner_was_observed'] / max(hits, 1):.2f} / {total['partner_from_behind'] / max(hits, 1):.2f} / "
              f"{total['partner_stopped'] / max(hits, 1):.2f} |")


if __name__ == "__main__":
    main()
