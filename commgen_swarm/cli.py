"""``commgen-swarm``: one command line for the whole project.

Subcommands share one flag vocabulary: ``--agents``, ``--episodes``, ``--seed``, ``--policy``,
``--noncooperative``, ``--checkpoint``, ``--workers``, ``--out``, ``--json`` (every command that
prints figures also writes them as JSON with ``--json PATH``).

    commgen-swarm collect --episodes 2000 --out data/cadrl_4agents
    commgen-swarm eval scenarios/random_4.yaml
    commgen-swarm eval --policy cadrl --agents 4,6,8 --noncooperative 0,2 --episodes 100
    commgen-swarm train training/configs/default.yaml
    commgen-swarm launch scenarios/random_4.yaml --view
    commgen-swarm join tls/10.0.0.1:7447 --agents 4-7 --credentials host0.json
    commgen-swarm sweep scenarios/random_4.yaml --loss 0,0.5,0.95 --runs 5
    commgen-swarm schema
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from commgen_swarm.policies.registry import HARNESS_POLICIES
from commgen_swarm.resources import checkpoint_folder


def _int_list(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _float_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _write_json(path: str | None, payload) -> None:
    if not path:
        return
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(payload, indent=2, default=_json_default))
    print(f"wrote {p}")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


# ---------------------------------------------------------------------------------- collect
def cmd_collect(args) -> int:
    from commgen_swarm.dataset import CollectSpec, collect

    spec = CollectSpec(
        episodes=args.episodes, num_agents=args.agents, seed=args.seed, horizon=args.horizon,
        noncooperative_fraction=args.noncooperative_fraction,
        max_heading_change=args.max_heading_change, expert_radius_margin=args.expert_radius_margin,
    )
    data = collect(spec, args.out, workers=args.workers, progress=not args.quiet)
    summary = {
        "out": str(args.out), "episodes": args.episodes, "scenes": len(data),
        "agent_steps": int(data.active.sum()), "seconds": data.meta["collection_seconds_this_run"],
    }
    print(f"{summary['scenes']} scenes ({summary['agent_steps']} expert agent-steps) from "
          f"{args.episodes} episodes in {summary['seconds']:.0f} s -> {args.out}")
    _write_json(args.json, summary)
    return 0


# ---------------------------------------------------------------------------------- eval
def _eval_settings(args):
    """[(label, cases, assignment names [N], sim_config, seed, scenario, dropout)] for the
    requested grid (agent counts x non-cooperative counts x dropout levels x seeds)."""
    from commgen_swarm.agent_model import AgentLimits
    from commgen_swarm.generators import generate
    from commgen_swarm.scenario import load_scenario
    from commgen_swarm.simulator import SimConfig

    seeds = args.seeds or [args.seed]
    if any(not 0.0 <= d <= 1.0 for d in args.dropout):
        raise SystemExit(f"--dropout: fractions must lie in [0, 1], got {args.dropout}")
    settings = []
    if args.scenario:
        sc = load_scenario(args.scenario)
        names = sc.policy_names()
        if args.policy:  # --policy replaces the scenario's default policy, keeps overrides
            names = [args.policy if (n == sc.policy and i not in sc.policy_overrides) else n
                     for i, n in enumerate(names)]
        episodes = args.episodes or sc.episodes
        for d in args.dropout:
            for seed in seeds:
                settings.append((sc.name + (f" dropout {d:g}" if len(args.dropout) > 1 or d else ""),
                                 sc.build_cases(seed=seed, episodes=episodes), names, sc.sim_config(), seed, sc, d))
        return settings
    policy = args.policy or "cadrl"
    limits = AgentLimits(max_heading_change=args.max_heading_change)
    cfg = SimConfig(args.dt, 0.2, args.timeout_ratio, limits)
    for n in args.agents:
        for k in args.noncooperative:
            if k >= n:
                raise SystemExit(f"--noncooperative {k} must be smaller than --agents {n}")
            names = [policy] * (n - k) + ["noncooperative"] * k
            for d in args.dropout:
                label = f"{args.generator} N={n}" + (f" ({k} non-coop)" if k else "") + (f" dropout {d:g}" if d else "")
                for seed in seeds:
                    settings.append((label, generate(args.generator, n, args.episodes or 100, seed),
                                     names, cfg, seed, None, d))
    return settings


def _tolerance_or_off(text: str) -> float | str:
    """--ignore-arrived's value: a distance >= 0 (m), or "off"."""
    if text == "off":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a distance in m or 'off', got {text!r}") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"the tolerance must be >= 0, got {value}")
    return value


def _shield_options(args) -> bool | dict | None:
    """The eval flags' shield setting: None (not given: the scenario's, else off), False (off), True
    (the defaults) or ShieldConfig fields."""
    fields = {"horizon_s": args.shield_horizon, "margin": args.shield_margin,
              "neighbour_radius": args.shield_radius, "messages": args.shield_messages,
              "goal_tolerance": args.shield_goal_tolerance, "silent_horizon_s": args.shield_silent_horizon,
              "silent_margin": args.shield_silent_margin, "silent_radius": args.shield_silent_radius}
    given = {k: v for k, v in fields.items() if v is not None}
    if given and args.shield is False:
        raise SystemExit("--shield-horizon/--shield-margin/--shield-radius/--shield-messages/"
                         "--shield-goal-tolerance/--shield-silent-* contradict --no-shield")
    if given:
        from pydantic import ValidationError

        from commgen_swarm.shield import ShieldConfig
        try:
            ShieldConfig(**given)
        except ValidationError as exc:  # one line per problem, not a traceback
            raise SystemExit("eval: bad --shield-* options: " + "; ".join(
                f"{'.'.join(map(str, e['loc'])) or 'shield'}: {e['msg']}" for e in exc.errors())) from None
        return given
    return None if args.shield is None else bool(args.shield)


def _batches(settings):
    """The settings grouped into what runs as one batch: consecutive settings with the same number
    of agents, rules and scenario (the grid's cells of one N, every seed) -> [(parts, sim_config,
    scenario)], parts [(label, cases, names, seed, dropout)]."""
    batches = []
    for label, cases, names, cfg, seed, sc, dropout in settings:
        part = (label, cases, names, seed, dropout)
        if batches and _same_rules(batches[-1][1], cfg) and batches[-1][2] is sc and len(batches[-1][0][0][2]) == len(names):
            batches[-1][0].append(part)
        else:
            batches.append(([part], cfg, sc))
    return batches


def _same_rules(a, b) -> bool:
    """Two SimConfigs with the same episode rules."""
    return a is b or (a.dt, a.goal_tolerance, a.timeout_ratio, a.limits) == (b.dt, b.goal_tolerance, b.timeout_ratio,
                                                                           b.limits)


def _eval_options(args, names, sc, seed: int) -> dict:
    """The policies' options of an eval batch (commgen: the checkpoint and the inference flags)."""
    options = {}
    if "bc" in names:
        if not args.checkpoint:
            raise SystemExit("--policy bc needs --checkpoint PATH (a baseline trained by training/baselines.py)")
        options = {"checkpoint": checkpoint_folder(args.checkpoint)}
    if "commgen" in names:
        ckpt = args.checkpoint or (sc.checkpoint if sc else "checkpoints/commgen-default")
        options = {"checkpoint": checkpoint_folder(ckpt), "seed": seed,
                   "guidance_weight": args.guidance if args.guidance is not None else (sc.guidance_weight if sc else None),
                   "link_loss": args.link_loss, "noise_scale": args.noise_scale,
                   "euler_steps": args.euler_steps, "warm_start": args.warm_start,
                   "warm_start_tau": args.warm_start_tau, "message_hold": args.message_hold,
                   "rereference_plans": args.rereference_plans, "held_pose_dt": args.held_pose_dt,
                   "shield": _shield_options(args), "refine_without_messages": args.refine_without_messages,
                   "ignore_arrived": args.ignore_arrived}
        if sc is not None:  # the flags win over the scenario file
            if options["shield"] is None:
                options["shield"] = sc.commgen_options().get("shield")
            if options["ignore_arrived"] is None:
                options["ignore_arrived"] = sc.commgen_options().get("ignore_arrived")
    return options


def cmd_eval(args) -> int:
    from commgen_swarm.evaluation import EpisodeResult, format_table, run_episodes_parallel, summarize
    from commgen_swarm.policies import policies_factory
    from commgen_swarm.simulator import Cases

    rows, records = [], []
    by_label: dict[str, list[dict]] = {}
    for parts, cfg, sc in _batches(_eval_settings(args)):
        # every cell of one N (each seed, non-cooperative count and blackout level) as one batch, each
        # case keyed on its own seed and run with its own blackout: the outcomes of separate runs, for
        # one tail of long episodes per N instead of one per cell and seed
        names_all = sorted({name for part in parts for name in part[2]})
        factory = policies_factory(names_all, **_eval_options(args, names_all, sc, parts[0][3]))
        cases = Cases.join_seeds([p[1] for p in parts], [p[3] for p in parts], [p[4] for p in parts])
        assignment = np.concatenate([np.broadcast_to(np.array(p[2], dtype=object), (p[1].batch_size, len(p[2])))
                                     for p in parts])
        n = len(parts[0][2])
        result = run_episodes_parallel(
            cases, factory, assignment, cfg, workers=args.workers, chunk_size=args.chunk,
            progress=not args.quiet, description=parts[0][0] if len(parts) == 1 else f"N={n}, {len(parts)} runs",
        )
        lo = 0
        for label, part, names, part_seed, dropout in parts:
            sl = slice(lo, lo + part.batch_size)
            lo = sl.stop
            one = EpisodeResult({k: v[sl] for k, v in result.metrics.items()}, result.assignment[sl], result.steps)
            learners = [name for name in names if name != "noncooperative"] or names
            stats = summarize(one, agents=np.isin(one.assignment, learners))
            stats.update(label=label, seed=part_seed, policy=learners[0], agents_per_episode=len(names),
                         dropout=dropout)
            records.append(stats)
            by_label.setdefault(label, []).append(stats)
    for label, group in by_label.items():
        if len(group) == 1:
            rows.append(group[0])
            continue
        merged = {"label": f"{label} ({len(group)} seeds)", "episodes": sum(g["episodes"] for g in group)}
        for key in ("success", "collision", "timeout", "time_to_goal"):
            vals = np.array([g[key] for g in group], dtype=float)
            merged[key], merged[key + "_std"] = float(np.nanmean(vals)), float(np.nanstd(vals))
        rows.append(merged)
    pol = records[0]["policy"] if records else "?"
    print(f"\npolicy: {pol}  (rates over the agents running it; ± is std over "
          f"{'seeds' if len(args.seeds or []) > 1 else 'episodes'})")
    print(format_table(rows))
    _write_json(args.json, {"rows": rows, "runs": records})
    return 0


# ---------------------------------------------------------------------------------- schema
def cmd_schema(args) -> int:
    from commgen_swarm.scenario import Scenario

    print(json.dumps(Scenario.model_json_schema(), indent=2))
    return 0


# ---------------------------------------------------------------------------------- delegated
# Commands with their own parsers, imported when run (launch does not pay for torch, train for zenoh).
def _train(argv: list[str]) -> int:
    from commgen_swarm.training.train import main

    return main(argv)


def _launch(argv: list[str]) -> int:
    from commgen_swarm.world.launcher import main

    return main(argv)


def _join(argv: list[str]) -> int:
    from commgen_swarm.world.join import main

    return main(argv)


def _sweep(argv: list[str]) -> int:
    from commgen_swarm.world.sweep import main

    return main(argv)


def _bench(argv: list[str]) -> int:
    from commgen_swarm.bench import main

    return main(argv)


def _reproduce(argv: list[str]) -> int:
    from commgen_swarm.training.reproduce import main

    return main(argv)


DELEGATED = {
    "train": (_train, "train a commgen policy from a config YAML"),
    "launch": (_launch, "run a scenario as a Zenoh-networked multi-process swarm"),
    "join": (_join, "run some agents of a run launched on another host (launch --remote-agents)"),
    "sweep": (_sweep, "network-fault sweep over the real lossy radio"),
    "bench": (_bench, "speed benchmarks (decision time, throughput)"),
    "reproduce": (_reproduce, "reproduce the paper's experiments into RESULTS.md"),
}


def _delegate(name: str, argv: list[str]) -> int:
    return int(DELEGATED[name][0](argv) or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="commgen-swarm", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("collect", help="roll the SA-CADRL expert and write a demonstration dataset")
    p.add_argument("--episodes", type=int, default=2000, help="episodes to roll (default 2000)")
    p.add_argument("--agents", type=int, default=4, help="agents per episode (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=8, help="K, expert actions per sample (default 8)")
    p.add_argument("--noncooperative-fraction", type=float, default=0.25,
                   help="fraction of episodes with 1-2 non-cooperative agents (default 0.25)")
    p.add_argument("--max-heading-change", type=float, default=math.pi, help="agent model turn limit (rad/step)")
    p.add_argument("--expert-radius-margin", type=float, default=0.0,
                   help="m; the expert plans with radii grown by this (more clearance), default 0")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--out", default="data/cadrl_4agents", help="dataset folder")
    p.add_argument("--json", help="also write the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("eval", help="closed-loop evaluation in the batched simulator")
    p.add_argument("scenario", nargs="?", help="scenario YAML (else use the generator flags)")
    p.add_argument("--policy", choices=HARNESS_POLICIES,
                   help="policy of the cooperative agents (default: the scenario's, or cadrl)")
    p.add_argument("--agents", type=_int_list, default=[4], help="agent counts, e.g. 4,6,8")
    p.add_argument("--noncooperative", type=_int_list, default=[0],
                   help="non-cooperative agents per episode, e.g. 0,2")
    p.add_argument("--generator", default="random", choices=["random", "circle"], help="case generator")
    p.add_argument("--episodes", type=int, default=None, help="episodes per setting (default 100, or the scenario's)")
    p.add_argument("--seed", type=int, default=1000,
                   help="case seed (default 1000; seed 0 of the random generator is the demonstration set)")
    p.add_argument("--seeds", type=_int_list, default=None, help="several seeds: mean ± std over seeds")
    p.add_argument("--checkpoint", help="commgen checkpoint folder (default checkpoints/commgen-default)")
    p.add_argument("--guidance", type=float, default=None, help="commgen guidance weight w (default: the checkpoint's)")
    p.add_argument("--warm-start", action=argparse.BooleanOptionalAction, default=None,
                   help="commgen: later decisions start from the previous plan (the paper's scheme) or from "
                   "fresh noise with S Euler steps (default: the checkpoint's)")
    p.add_argument("--message-hold", type=int, default=None,
                   help="commgen: steps a peer's last message stands in for it when no newer one arrives "
                   "(0: only this step's, the paper; default: the checkpoint's)")
    p.add_argument("--held-pose-dt", type=float, default=None,
                   help="commgen, message_pose: a held message's position moves on by its velocity x age x this "
                   "many seconds (0: kept as sent; default: the checkpoint's)")
    p.add_argument("--warm-start-tau", type=float, default=None,
                   help="commgen: tau the warm start refines from (default: the checkpoint's, else alpha = 1 - 1/S)")
    p.add_argument("--rereference-plans", action=argparse.BooleanOptionalAction, default=None,
                   help="commgen: the warm start re-expresses the shifted plan's headings in the current ego "
                   "frame (beyond the paper; default: the checkpoint's)")
    p.add_argument("--euler-steps", type=int, default=None,
                   help="commgen S: Euler steps from noise, warm start alpha = 1 - 1/S (default: the checkpoint's)")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="commgen starting-noise std, the sampling temperature (default: the checkpoint's)")
    p.add_argument("--shield", action=argparse.BooleanOptionalAction, default=None,
                   help="commgen: the local safety filter (commgen_swarm/shield.py, not learned) on (defaults, or "
                   "the --shield-* values) or off (default: the scenario's setting, else off: the network alone)")
    p.add_argument("--shield-horizon", type=float, default=None, help="shield look-ahead time (s)")
    p.add_argument("--shield-margin", type=float, default=None, help="shield clearance beyond the radii (m)")
    p.add_argument("--shield-radius", type=float, default=None,
                   help="neighbour radius the shield assumes (m; default: the agent's own)")
    p.add_argument("--shield-messages", choices=("off", "senders", "seen"), default=None,
                   help="shield: also keep clear of the agents heard this step (senders) and of the neighbours "
                   "they observe (seen), placed by the poses their messages carry (default off: the observed "
                   "neighbour only)")
    p.add_argument("--shield-silent-horizon", type=float, default=None,
                   help="shield with messages: look-ahead against an observed neighbour no sender heard this step "
                   "places (s; default: --shield-horizon)")
    p.add_argument("--shield-silent-margin", type=float, default=None,
                   help="shield with messages: clearance from such a silent neighbour (m; default: --shield-margin)")
    p.add_argument("--shield-silent-radius", type=float, default=None,
                   help="shield with messages: the radius assumed for such a silent neighbour, moving or standing "
                   "(m; default: as --shield-radius)")
    p.add_argument("--shield-goal-tolerance", type=float, default=None,
                   help="shield: end each candidate's look-ahead where it reaches the agent's goal within this "
                   "distance (m; the task's is 0.2: an arrived agent stops; default: the whole look-ahead)")
    p.add_argument("--ignore-arrived", type=_tolerance_or_off, default=None, metavar="TOL|off",
                   help="commgen: leave out the messages of senders within TOL m of their goal (arrived; the "
                   "task's arrival radius is 0.2), or 'off' (default: the checkpoint's setting)")
    p.add_argument("--refine-without-messages", action=argparse.BooleanOptionalAction, default=None,
                   help="commgen, no message received: refine the warm-started plan with the unconditioned "
                   "field, or execute it as is (default: the checkpoint's setting)")
    p.add_argument("--dropout", type=_float_list, default=[0.0],
                   help="fractions of timesteps without messages, e.g. 0,0.75,0.95 (commgen)")
    p.add_argument("--link-loss", type=float, default=0.0, help="per-link message loss probability")
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--timeout-ratio", type=float, default=8.0)
    p.add_argument("--max-heading-change", type=float, default=math.pi, help="agent model turn limit (rad/step)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--chunk", type=int, default=None,
                   help="episodes stepped together per worker task (default: the episodes split evenly over the workers)")
    p.add_argument("--json", help="write the figures as JSON")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("schema", help="print the scenario file JSON schema")
    p.set_defaults(func=cmd_schema)

    for name, (_, help_text) in DELEGATED.items():
        q = sub.add_parser(name, help=help_text, add_help=False)
        q.add_argument("rest", nargs=argparse.REMAINDER)
        q.set_defaults(func=None, delegate=name)
    return parser


def main(argv: list[str] | None = None) -> int:
    from commgen_swarm.scenario import ScenarioError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] in DELEGATED:
        return _delegate(argv[0], argv[1:])
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
