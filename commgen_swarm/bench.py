"""``commgen-swarm bench``: how fast a decision is, and how fast the batched harness runs.

* **decision**: one agent's full decision in the runtime's per-agent form (encode its message,
  aggregate the k received messages, one warm-started flow step), CPU, 1 thread: median and p99
  over many decisions, next to SA-CADRL's per-decision time measured in the same run on the same
  kind of scene.
* **throughput**: batched closed-loop evaluation (CommgenPolicy over B episodes at once) in
  agent-steps per second with the given torch threads.

    commgen-swarm bench [--checkpoint checkpoints/commgen-default] [--decisions 2000] [--json out.json]

Without a checkpoint it times a randomly initialised model of the default size (the time does not
depend on the weights) and says so.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _load_policy(checkpoint: str | None):
    from commgen_swarm.model.config import InferenceConfig, ModelConfig
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.model.policy import SwarmPolicy

    if checkpoint and Path(checkpoint).exists():
        return SwarmPolicy.from_pretrained(checkpoint), checkpoint
    return SwarmPolicy(CommGenModel(ModelConfig()), InferenceConfig()), "random init (default ModelConfig)"


def _scene(num_agents: int, seed: int, warm_steps: int = 5):
    """A mid-episode world state of a random case."""
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy
    from commgen_swarm.simulator import Simulator

    sim = Simulator(generate("random", num_agents, 1, seed))
    ctrl = np.ones((1, num_agents), dtype=bool)
    mover = NonCooperativePolicy()
    for _ in range(warm_steps):
        sim.step(mover.act(sim.state, ctrl) * np.array([0.7, 0.3]))
    return sim


def time_commgen_decision(policy, num_agents: int, decisions: int, seed: int = 0) -> np.ndarray:
    """Seconds per decision of agent 0 given the messages of the other agents: [decisions]."""
    sim = _scene(num_agents, seed)
    obs = sim.observations()[0]
    ctrl = policy.agent_controller(0, seed)
    peers = [policy.agent_controller(j, seed) for j in range(1, num_agents)]
    received = np.stack([p.message(obs[j + 1]) for j, p in enumerate(peers)])
    ctrl.act(obs[0], received)  # the first decision integrates S steps from noise; time the rest
    out = np.empty(decisions)
    for k in range(decisions):
        t0 = time.perf_counter()
        ctrl.message(obs[0])
        ctrl.act(obs[0], received)
        out[k] = time.perf_counter() - t0
    return out


def time_cadrl_decision(num_agents: int, decisions: int, seed: int = 0) -> np.ndarray | None:
    try:
        from commgen_swarm.policies.cadrl import CADRLPolicy, legacy_states
    except ImportError:
        return None
    sim = _scene(num_agents, seed)
    expert = CADRLPolicy()
    ctrl = np.ones((1, num_agents), dtype=bool)
    expert.reset(sim.state, ctrl, sim.config)
    legacy = legacy_states(sim.state, expert.turning_dir)
    out = np.empty(decisions)
    for k in range(decisions):
        t0 = time.perf_counter()
        expert.decide(sim.state, legacy, 0, k % num_agents)
        out[k] = time.perf_counter() - t0
    return out


def batched_throughput(checkpoint: str | None, num_agents: int, episodes: int, threads: int, seed: int = 0):
    """Agent-steps per second of closed-loop batched evaluation."""
    import torch

    from commgen_swarm.evaluation import rollout
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.simulator import Simulator

    torch.set_num_threads(threads)
    policy, _ = _load_policy(checkpoint)
    harness = CommgenPolicy(policy, seed=seed)
    sim = Simulator(generate("random", num_agents, episodes, seed))
    count = [0]

    def on_step(state, actions):
        count[0] += int(state.active.sum())

    t0 = time.perf_counter()
    rollout(sim, {"commgen": harness}, np.full((episodes, num_agents), "commgen", dtype=object), on_step=on_step)
    seconds = time.perf_counter() - t0
    return {"agent_steps": count[0], "seconds": seconds, "agent_steps_per_s": count[0] / seconds,
            "episodes": episodes, "agents": num_agents, "threads": threads}


def _stats(samples: np.ndarray | None) -> dict | None:
    if samples is None:
        return None
    ms = samples * 1e3
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "n": int(ms.size)}


def time_shield_replacement(decisions: int) -> np.ndarray:
    """Seconds of one full candidate search of the safety filter (a command that must be replaced,
    the filter's worst case per decision): [decisions]."""
    from commgen_swarm.agent_model import AgentLimits
    from commgen_swarm.shield import ShieldConfig, shield_commands

    obs = np.array([[5.0, 0.0, 1.0, 0.5, 1.5, 0.0, -1.0, 0.0]])  # a standing neighbour dead ahead
    command, last, limits, config = np.array([[1.0, 0.0]]), np.array([1.0]), AgentLimits(), ShieldConfig()
    out = np.empty(decisions)
    for k in range(decisions):
        t0 = time.perf_counter()
        shield_commands(obs, command, last, limits, config)
        out[k] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    import torch

    p = argparse.ArgumentParser(prog="commgen-swarm bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="checkpoints/commgen-default")
    p.add_argument("--agents", type=int, default=4, help="agents in the timed scene (k = agents - 1 messages)")
    p.add_argument("--decisions", type=int, default=2000)
    p.add_argument("--cadrl-decisions", type=int, default=300)
    p.add_argument("--episodes", type=int, default=64, help="episodes in the throughput run")
    p.add_argument("--threads", type=int, default=2, help="torch threads for the throughput run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    args = p.parse_args(argv)

    torch.set_num_threads(1)
    policy, source = _load_policy(args.checkpoint)
    commgen = _stats(time_commgen_decision(policy, args.agents, args.decisions, args.seed))
    shield_on = policy.inference.shield is not None
    if shield_on:
        from commgen_swarm.model.policy import SwarmPolicy

        bare = SwarmPolicy(policy.model, policy.inference.model_copy(update={"shield": None}), policy.limits)
        unshielded = _stats(time_commgen_decision(bare, args.agents, args.decisions, args.seed))
    else:
        unshielded = commgen
    replacement = _stats(time_shield_replacement(max(200, args.decisions // 4)))
    cadrl = _stats(time_cadrl_decision(args.agents, args.cadrl_decisions, args.seed))
    thr = batched_throughput(args.checkpoint, args.agents, args.episodes, args.threads, args.seed)
    print(f"model: {source}")
    print(f"decision, 1 thread, {args.agents} agents ({args.agents - 1} messages received):")
    print(f"  commgen  median {commgen['median_ms']:.3f} ms   p99 {commgen['p99_ms']:.3f} ms   (n={commgen['n']}; "
          f"safety filter {'on: its check of the command included' if shield_on else 'off'})")
    if shield_on:
        print(f"  commgen without the filter  median {unshielded['median_ms']:.3f} ms   p99 {unshielded['p99_ms']:.3f} ms")
    print(f"  filter replacing a command (full candidate search, added when it intervenes)  median "
          f"{replacement['median_ms']:.3f} ms   p99 {replacement['p99_ms']:.3f} ms")
    if cadrl:
        print(f"  SA-CADRL median {cadrl['median_ms']:.3f} ms   p99 {cadrl['p99_ms']:.3f} ms   (n={cadrl['n']})")
    print(f"batched evaluation: {thr['agent_steps_per_s']:.0f} agent-steps/s "
          f"({thr['episodes']} episodes x {thr['agents']} agents, {thr['threads']} threads, {thr['seconds']:.1f} s)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"model": source, "commgen_decision": commgen,
                                               "shield": shield_on, "commgen_decision_unshielded": unshielded,
                                               "shield_replacement": replacement,
                                               "cadrl_decision": cadrl, "throughput": thr}, indent=2))
    return 0
