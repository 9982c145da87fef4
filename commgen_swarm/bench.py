"""``commgen-swarm bench``: how fast a decision is, and how fast the batched harness runs.

* **decision**: one agent's full decision in the runtime's per-agent form (encode its message,
  aggregate the k received messages, one warm-started flow step), CPU, 1 thread: median and p99
  over many decisions, next to SA-CADRL's per-decision time measured in the same run on the same
  kind of scene.
* **batched evaluation**: closed-loop episodes of the learned policy (network, guidance and the
  simulator's step; with and without the safety filter) at N = 4 and N = 8, B episodes at once,
  in agent-steps per second: one process with 1 thread and with 2 inference threads
  (:func:`~commgen_swarm.compute.inference_threads`), and the evaluator's two worker processes
  (``run_episodes_parallel``, what ``eval`` and ``reproduce`` use). Each run is timed twice: to
  the end of its last episode (the tail of a few long episodes, time-outs running to their limit
  with a handful of agents, is half of such a run), and over its first steps, while every
  episode is still running (what a step of B x N agents costs, the batched form's throughput);
* **matrix products alone**: the multiply-adds of one agent-step of the batched form and the
  agent-steps/s its matrix products alone would allow on one thread (a ceiling the evaluation
  cannot pass: element-wise work, the simulator and the tail of long episodes come on top);
* **training**: optimiser steps per second of the training loop (batch of 128 scenes of 4 agents,
  the default model), 2 threads; and two one-thread trainings side by side in their own processes
  (what ``reproduce`` runs), each's steps/s and their sum.

Every time is also given as a ratio to SA-CADRL's decision time measured in the same run, since
this machine's speed drifts through the day.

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

    from commgen_swarm.resources import checkpoint_folder

    checkpoint = checkpoint and checkpoint_folder(checkpoint)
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
    from commgen_swarm.observation import shared_pose

    sim = _scene(num_agents, seed)
    obs = sim.observations()[0]
    if policy.input_dim > obs.shape[-1]:  # a message_pose model: each agent's own shared-frame pose too
        st = sim.state
        obs = policy.inputs(obs, shared_pose(st.position[0], st.heading[0], st.velocity[0]))
    ctrl = policy.agent_controller(0, seed)
    peers = [policy.agent_controller(j, seed) for j in range(1, num_agents)]
    received = np.stack([p.message(obs[j + 1]) for j, p in enumerate(peers)])
    senders = list(range(1, num_agents))
    ctrl.act(obs[0], received, senders)  # the first decision integrates S steps from noise; time the rest
    # two observations in turn, a millimetre apart: every decision encodes its own (as every tick does)
    mine = [obs[0], obs[0] + np.eye(obs.shape[1])[0] * 1e-3]
    out = np.empty(decisions)
    for k in range(decisions):
        o = mine[k % 2]
        t0 = time.perf_counter()
        ctrl.message(o)
        ctrl.act(o, received, senders)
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


def time_cadrl_step(num_agents: int, episodes: int, seed: int = 0, repeats: int = 3) -> dict | None:
    """ms per decision of SA-CADRL's batched query (``CADRLPolicy.act``: every agent of a step at
    once) on one step of ``episodes`` x ``num_agents`` agents, five steps into the episodes (the
    best of ``repeats``); None without the expert."""
    try:
        from commgen_swarm.policies.cadrl import CADRLPolicy
    except ImportError:
        return None
    from commgen_swarm.generators import generate
    from commgen_swarm.simulator import Simulator

    sim = Simulator(generate("random", num_agents, episodes, seed))
    controlled = np.ones((episodes, num_agents), dtype=bool)
    expert = CADRLPolicy()
    expert.reset(sim.state, controlled, sim.config)
    for _ in range(5):
        sim.step(expert.act(sim.state, controlled))
    decisions = int(sim.state.active.sum())
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        expert.act(sim.state, controlled)
        best = min(best, time.perf_counter() - t0)
    return {"ms_per_decision": 1e3 * best / max(1, decisions), "decisions": decisions,
            "episodes": episodes, "agents": num_agents}


def batched_throughput(checkpoint: str | None, num_agents: int, episodes: int, threads: int, seed: int = 0,
                       shield: bool = False, workers: int = 0, full_steps: int = 20) -> dict:
    """Agent-steps (decisions of active agents) per second of closed-loop batched evaluation:
    ``episodes`` random cases of ``num_agents`` run to the end in one process with ``threads``
    inference threads (workers 0), or spread over ``workers`` processes of one thread each.
    In one process, also ``full_batch_agent_steps_per_s``: the same batch's first ``full_steps``
    steps after two of warm-up (every episode still running), run again and timed alone."""
    import functools

    from commgen_swarm.compute import set_compute_threads
    from commgen_swarm.evaluation import run_episodes_parallel, run_to_end
    from commgen_swarm.generators import generate
    from commgen_swarm.simulator import Simulator

    cases = generate("random", num_agents, episodes, seed)
    names = np.full((episodes, num_agents), "commgen", dtype=object)
    # more threads for the inference graphs only: torch's and BLAS's pools at 2 spin against them
    set_compute_threads(1, inference_threads=threads if not workers else 1)
    t0 = time.perf_counter()
    if workers:
        metrics = run_episodes_parallel(cases, functools.partial(_commgen_policies, checkpoint, shield, seed),
                                        names, workers=workers).metrics
    else:
        metrics, _ = run_to_end(Simulator(cases), _commgen_policies(checkpoint, shield, seed), names)
    seconds = time.perf_counter() - t0
    steps = int(metrics["steps"].sum())
    out = {"agent_steps": steps, "seconds": seconds, "agent_steps_per_s": steps / seconds,
           "episodes": episodes, "agents": num_agents, "threads": threads if not workers else 1,
           "workers": workers or 1, "shield": shield, "success": float(metrics["success"].mean())}
    if not workers:
        out.update(full_batch_throughput(_commgen_policies(checkpoint, shield, seed), cases, full_steps))
    set_compute_threads(1)
    return out


def full_batch_throughput(policies: dict, cases, steps: int, warmup: int = 2) -> dict:
    """Agent-steps/s of ``steps`` closed-loop steps of the batch ``cases`` (after ``warmup``) while
    its episodes run: what one step of B x N deciding agents costs, without the run's tail."""
    from commgen_swarm.evaluation import rollout
    from commgen_swarm.simulator import Simulator

    names = np.full((cases.batch_size, cases.num_agents), "commgen", dtype=object)
    sim = Simulator(cases)
    rollout(sim, policies, names, max_steps=warmup)
    active = []
    t0 = time.perf_counter()
    for _ in range(steps):  # the policies keep their state: one more step each call
        active.append(int(sim.state.active.sum()))
        _step_once(sim, policies["commgen"], names == "commgen")
    seconds = time.perf_counter() - t0
    return {"full_batch_agent_steps_per_s": sum(active) / seconds, "full_batch_steps": steps,
            "full_batch_active_fraction": sum(active) / (steps * names.size)}


def _step_once(sim, policy, controlled: np.ndarray) -> None:
    actions = policy.act(sim.state, controlled)
    sim.step(np.where(sim.state.active[..., None], actions, 0.0))


def _commgen_policies(checkpoint: str | None, shield: bool, seed: int) -> dict:
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.commgen import CommgenPolicy

    policy, _ = _load_policy(checkpoint)
    if shield:
        from commgen_swarm.shield import ShieldConfig

        policy = SwarmPolicy(policy.model, policy.inference.model_copy(update={"shield": ShieldConfig()}), policy.limits)
    return {"commgen": CommgenPolicy(policy, seed=seed)}


def training_throughput(steps: int = 30, threads: int = 2, batch_scenes: int = 128, seed: int = 0) -> dict:
    """Optimiser steps per second of the training loop on synthetic scenes (the step's cost does
    not depend on the values): the default model, a batch of ``batch_scenes`` 4-agent scenes."""
    import torch

    from commgen_swarm.compute import set_compute_threads
    from commgen_swarm.dataset import SceneDataset
    from commgen_swarm.model.network import CommGenModel
    from commgen_swarm.training.config import TrainConfig
    from commgen_swarm.training.train import SceneTensors, adamw, compute_losses, fit_normalizer

    set_compute_threads(threads)
    rng = np.random.default_rng(seed)
    s, n, k = 4096, 4, 8
    f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)
    obs = f32(s, n, 8)
    obs[..., 2:4] = np.abs(obs[..., 2:4]) + 0.2  # positive preferred speed and radius
    data = SceneDataset(obs=obs, next_obs=obs + 0.01 * f32(s, n, 8), actions=f32(s, n, k, 2),
                        action_mask=np.ones((s, n, k), bool), global_ref=f32(s, n, 4), state=f32(s, n, 7),
                        active=np.ones((s, n), bool), expert=np.ones((s, n), bool),
                        episode=np.zeros(s, np.int32), step=np.zeros(s, np.int32), meta={})
    config = TrainConfig(batch_scenes=batch_scenes, eval_every=0)
    scenes = SceneTensors([data])
    model = CommGenModel(config.model)
    fit_normalizer(model, scenes)
    optimizer = adamw(model.parameters(), lr=1e-4)
    generator = torch.Generator().manual_seed(seed)

    def one_step() -> None:
        losses = compute_losses(model, scenes.sample(batch_scenes, generator), config, generator)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()

    for _ in range(3):
        one_step()
    t0 = time.perf_counter()
    for _ in range(steps):
        one_step()
    seconds = time.perf_counter() - t0
    return {"steps_per_s": steps / seconds, "scenes_per_s": steps * batch_scenes / seconds,
            "batch_scenes": batch_scenes, "agents": n, "threads": threads, "steps": steps}


def _one_thread_training(steps: int) -> dict:
    return training_throughput(steps, threads=1)


def training_side_by_side(steps: int = 30, processes: int = 2) -> dict:
    """``processes`` one-thread trainings at once, each in its own spawned process (what
    ``reproduce --train-workers`` runs): their steps/s, and the sum, the machine's training
    throughput that way."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(processes) as pool:
        each = pool.map(_one_thread_training, [steps] * processes)
    rates = [r["steps_per_s"] for r in each]
    return {"processes": processes, "threads_each": 1, "steps_per_s_each": rates, "steps_per_s_total": sum(rates),
            "steps": steps}


def matrix_product_ceiling(policy, num_agents: int, episodes: int, repeats: int = 5) -> dict:
    """What the network's matrix products alone allow: every product one agent-step of the batched
    form computes (the message encoder once per agent, the pair layers once per (receiver, sender)
    pair, the velocity field once per row: two rows per agent with guidance w not 0 or 1), timed on
    the shapes of ``episodes`` x ``num_agents`` agents at once, 1 thread. Returns the multiply-adds
    per agent-step, the products' GFLOP/s, and the agent-steps/s they cap the evaluation at (the
    element-wise work, the simulator and the tail of long episodes come on top)."""
    from commgen_swarm.model.fast import FastNetwork

    net = FastNetwork(policy.model)
    m = episodes * num_agents                      # agents deciding at once
    pairs = m * (num_agents - 1)
    w = float(policy.inference.guidance_weight)
    rows = m * (1 if w in (0.0, 1.0) else 2)
    shapes = [(m, w_.shape[0], w_.shape[1]) for w_, _ in net.message]
    w_first, _, _ = net.pair_first
    d = net.message_dim
    shapes += [(m, d, w_first.shape[1]), (m, d, w_first.shape[1])]          # sender's and receiver's parts
    shapes += [(pairs, w_first.shape[0] - 2 * d, w_first.shape[1])]         # the pair geometry's part
    shapes += [(pairs, w_.shape[0], w_.shape[1]) for w_, _ in net.interaction[1:-1] + net.compatibility[1:]]
    shapes += [(m, net.interaction[-1][0].shape[0], net.interaction[-1][0].shape[1])]
    shapes += [(rows, net.inp[0].shape[0], net.inp[0].shape[1])]
    for _, _, w1, _, w2, _ in net.blocks:
        shapes += [(rows, w1.shape[0], w1.shape[1]), (rows, w2.shape[0], w2.shape[1])]
    shapes += [(rows, net.out[2].shape[0], net.out[2].shape[1])]
    rng = np.random.default_rng(0)
    operands = [(rng.standard_normal((r, k), dtype=np.float32), rng.standard_normal((k, n), dtype=np.float32))
                for r, k, n in shapes]
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a, b in operands:
            a @ b
        best = min(best, time.perf_counter() - t0)
    macs = sum(r * k * n for r, k, n in shapes)
    return {"agents": num_agents, "episodes": episodes, "macs_per_agent_step": macs / m,
            "gflops": 2 * macs / best / 1e9, "ceiling_agent_steps_per_s": m / best}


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
    from commgen_swarm.compute import set_compute_threads

    p = argparse.ArgumentParser(prog="commgen-swarm bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="checkpoints/commgen-default")
    p.add_argument("--agents", type=int, default=4, help="agents in the timed scene (k = agents - 1 messages)")
    p.add_argument("--decisions", type=int, default=2000)
    p.add_argument("--cadrl-decisions", type=int, default=300)
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds the decisions are split into")
    p.add_argument("--episodes", type=int, default=128, help="episodes of each batched-evaluation run")
    p.add_argument("--eval-agents", default="4,8", help="agent counts of the batched-evaluation runs")
    p.add_argument("--train-steps", type=int, default=30, help="optimiser steps timed (0: skip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    args = p.parse_args(argv)

    set_compute_threads(1)
    policy, source = _load_policy(args.checkpoint)
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.shield import ShieldConfig

    bare = SwarmPolicy(policy.model, policy.inference.model_copy(update={"shield": None}), policy.limits)
    shielded = SwarmPolicy(policy.model, policy.inference.model_copy(update={"shield": ShieldConfig()}), policy.limits)
    # the learned decision and SA-CADRL's in alternating rounds: the VM's speed drifts within a minute,
    # so the ratio is taken round by round (the median of the rounds' ratios) as well as overall
    rounds = max(1, args.rounds)
    samples: dict[str, list] = {"bare": [], "shielded": [], "cadrl": []}
    round_ratios = []
    for _ in range(rounds):
        samples["bare"].append(time_commgen_decision(bare, args.agents, max(1, args.decisions // rounds), args.seed))
        samples["shielded"].append(time_commgen_decision(shielded, args.agents, max(1, args.decisions // rounds),
                                                         args.seed))
        expert = time_cadrl_decision(args.agents, max(1, args.cadrl_decisions // rounds), args.seed)
        if expert is not None:
            samples["cadrl"].append(expert)
            round_ratios.append(float(np.median(samples["bare"][-1]) / np.median(expert)))
    unshielded = _stats(np.concatenate(samples["bare"]))
    commgen = _stats(np.concatenate(samples["shielded"]))
    replacement = _stats(time_shield_replacement(max(200, args.decisions // 4)))
    cadrl = _stats(np.concatenate(samples["cadrl"])) if samples["cadrl"] else None
    ref = cadrl["median_ms"] if cadrl else None
    ratio = lambda ms: f" ({ms / ref:.2f} x SA-CADRL's decision)" if ref else ""
    print(f"model: {source}")
    print(f"decision, 1 thread, {args.agents} agents ({args.agents - 1} messages received):")
    print(f"  commgen (network alone)  median {unshielded['median_ms']:.3f} ms   p99 {unshielded['p99_ms']:.3f} ms"
          f"   (n={unshielded['n']}){ratio(unshielded['median_ms'])}")
    if round_ratios:
        print(f"    ratio to SA-CADRL's decision round by round ({rounds} alternating rounds): median "
              f"{np.median(round_ratios):.2f} ({', '.join(f'{r:.2f}' for r in round_ratios)})")
    print(f"  commgen + the safety filter's check  median {commgen['median_ms']:.3f} ms   p99 {commgen['p99_ms']:.3f} ms")
    print(f"  filter replacing a command (full candidate search, added when it intervenes)  median "
          f"{replacement['median_ms']:.3f} ms   p99 {replacement['p99_ms']:.3f} ms")
    cadrl_step = time_cadrl_step(args.agents, 64, args.seed) if cadrl else None
    if cadrl:
        print(f"  SA-CADRL median {cadrl['median_ms']:.3f} ms   p99 {cadrl['p99_ms']:.3f} ms   (n={cadrl['n']}; "
              f"the package's query, one agent: the reference of every ratio here)")
        print(f"  SA-CADRL batched, one step of {cadrl_step['decisions']} agents ({cadrl_step['episodes']} episodes): "
              f"{cadrl_step['ms_per_decision']:.3f} ms per decision (what collection, DAgger and eval run)")
    runs = []
    print(f"batched evaluation ({args.episodes} random episodes each, run to the end; agent-steps/s; in one process"
          f" also the first steps while every episode runs, 'full batch'):")
    for n in _int_list(args.eval_agents):
        for shield in (False, True):
            for threads, workers in ((1, 0), (2, 0), (1, 2)):
                r = batched_throughput(args.checkpoint, n, args.episodes, threads, args.seed, shield, workers)
                runs.append(r)
                how = f"{workers} worker processes" if workers else \
                    ("1 process, 1 thread" if threads == 1 else f"1 process, {threads} threads")
                per_step_ms = 1e3 / r["agent_steps_per_s"]
                full = f"; full batch {r['full_batch_agent_steps_per_s']:.0f}" if "full_batch_agent_steps_per_s" in r else ""
                print(f"  N={n} {'filter on ' if shield else 'filter off'}  {how:<22} {r['agent_steps_per_s']:>8.0f}"
                      f"   ({r['agent_steps']} agent-steps in {r['seconds']:.1f} s{full}; success {r['success']:.3f};"
                      f" {1e3 * per_step_ms:.0f} us per agent-step{ratio(per_step_ms)})")
    ceilings = []
    print("matrix products alone (1 thread; every product of one step of the batched form at full batch):")
    for n in _int_list(args.eval_agents):
        c = matrix_product_ceiling(bare, n, args.episodes)
        ceilings.append(c)
        print(f"  N={n}  {c['macs_per_agent_step'] / 1e6:.2f} M multiply-adds per agent-step at {c['gflops']:.0f} GFLOP/s:"
              f" at most {c['ceiling_agent_steps_per_s']:.0f} agent-steps/s per thread")
    train = None
    if args.train_steps:
        train = training_throughput(args.train_steps)
        print(f"training: {train['steps_per_s']:.1f} steps/s, {train['scenes_per_s']:.0f} scenes/s "
              f"(batch {train['batch_scenes']} scenes x {train['agents']} agents, default model, {train['threads']} threads;"
              f" {1e3 / train['steps_per_s']:.1f} ms a step{ratio(1e3 / train['steps_per_s'])})")
        pair = training_side_by_side(args.train_steps)
        train["side_by_side"] = pair
        print(f"training, {pair['processes']} processes of 1 thread side by side (reproduce --train-workers): "
              + " + ".join(f"{r:.1f}" for r in pair["steps_per_s_each"])
              + f" = {pair['steps_per_s_total']:.1f} steps/s ({pair['steps_per_s_total'] / train['steps_per_s']:.2f} x one"
              f" training on {train['threads']} threads)")
    set_compute_threads(1)
    if args.json:
        import platform
        import datetime

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "model": source, "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "machine": f"{platform.processor() or platform.machine()}, {__import__('os').cpu_count()} CPUs",
            "commgen_decision_unshielded": unshielded, "commgen_decision": commgen,
            "shield_replacement": replacement, "cadrl_decision": cadrl, "cadrl_batched_step": cadrl_step,
            "decision_ratio_by_round": round_ratios,
            "decision_ratio": float(np.median(round_ratios)) if round_ratios else None, "batched_evaluation": runs,
            "matrix_product_ceiling": ceilings,
            "training": train}, indent=2))
    return 0


def _int_list(text: str) -> list[int]:
    return [int(x) for x in str(text).split(",") if x.strip()]
