"""The entry point: run every step in order, rebuild the figures and the report, and the command
line (budgets scaled by ``--episodes`` / ``--seeds``)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from commgen_swarm.training.reproduce.experiments import (
    Budget, DEFAULT_DATA, FULL, METHOD, method_unavailable, METHODS, QUICK
)
from commgen_swarm.training.reproduce.plots import (
    plot_curves, plot_rate_curve, plot_trajectories, read_curves
)
from commgen_swarm.training.reproduce.report import aggregate, build_report, hms, write_csv
from commgen_swarm.training.reproduce.steps import (
    Context, step_data, step_dropout, step_executor, step_guidance, step_table, step_train
)
from commgen_swarm.training.reproduce.units import Units, write_json


# =========================================================================== main
def run_pipeline(ctx: Context) -> dict:
    t0 = time.time()
    from tqdm.auto import tqdm

    stages = [("data", step_data), ("train", step_train), ("table", step_table), ("dropout", step_dropout),
              ("guidance", step_guidance), ("executor", step_executor)]
    results, stage_wall = {}, {}
    bar = tqdm(stages, desc="reproduce", unit="stage", disable=not ctx.progress, dynamic_ncols=True)
    for name, fn in bar:
        bar.set_postfix(stage=name)
        t_stage = time.time()
        results[name] = fn(ctx)
        stage_wall[name] = time.time() - t_stage
    bar.close()
    out = ctx.out
    table_rows = aggregate(results["table"], ("method", "n", "noncooperative"))
    for r in table_rows:
        r["label"] = METHOD[r["method"]].label
    write_json(out / "table.json", {"rows": table_rows, "runs": results["table"],
                                     "unavailable": {m.key: method_unavailable(m) for m in METHODS if method_unavailable(m)}})
    write_csv(out / "table.csv", table_rows)
    write_csv(out / "table_runs.csv", results["table"])
    curves = read_curves(ctx)
    write_json(out / "training_curves.json", curves)
    plot_curves(curves, out / "training_curves.png")
    dropout = results["dropout"]
    drows = aggregate(dropout["records"], ("dropout",))
    write_json(out / "dropout.json", {"rows": drows, "runs": dropout["records"], "network": dropout["network"]})
    write_csv(out / "dropout.csv", drows)
    plot_rate_curve(drows, "dropout", out / "dropout.png", "fraction of timesteps without messages d",
                    "Proposed, 4 agents: communication dropout", dropout["network"])
    plot_trajectories({f"dropout {d:.0%}": t for d, t in dropout["trajectories"].items()},
                      out / "dropout_trajectories.png", "Trajectories under communication dropout")
    guidance = results["guidance"]
    grows = aggregate(guidance["records"], ("guidance_weight",))
    write_json(out / "guidance.json", {"rows": grows, "runs": guidance["records"]})
    write_csv(out / "guidance.csv", grows)
    plot_rate_curve(grows, "guidance_weight", out / "guidance_success.png", "guidance weight w",
                    "Proposed, 4 agents: success vs guidance weight")
    plot_trajectories({f"w = {w:g}": t for w, t in guidance["trajectories"].items()},
                      out / "guidance_trajectories.png", "2-agent swap, policy trained on 4 agents")
    executor = results["executor"]
    erows = aggregate(executor["records"], ("method", "scene", "noise", "mode"))
    write_json(out / "executor.json", {"rows": erows, "runs": executor["records"],
                                        "noise_levels": executor["noise_levels"]})
    write_csv(out / "executor.csv", erows)
    plot_trajectories(executor["trajectories"], out / "executor_trajectories.png",
                      f"Diagonal swap, {METHOD[ctx.budget.executor_methods[0]].label}")
    timing = {"wall": time.time() - t0, "units": ctx.units.seconds(), "ran": len(ctx.units.ran),
              "skipped": len(ctx.units.skipped), "cpus": os.cpu_count(), "stage_wall": stage_wall,
              "train_workers": ctx.train_workers}
    write_json(out / "timing.json", timing)
    return {"table": table_rows, "curves": curves, "dropout": dropout, "guidance": guidance,
            "executor": executor, "timing": timing}


def scaled_budget(budget: Budget, parser: argparse.ArgumentParser, seeds: int | None = None,
                  steps: int | None = None, eval_seeds: int | None = None, eval_episodes: int | None = None,
                  sweep_episodes: int | None = None) -> Budget:
    """The budget with the command line's smaller (or larger) counts; a changed full budget is
    named "reduced", and the report says so."""
    given = {"--seeds": seeds, "--steps": steps, "--eval-seeds": eval_seeds, "--eval-episodes": eval_episodes,
             "--sweep-episodes": sweep_episodes}
    for flag, value in given.items():
        if value is not None and value < 1:
            parser.error(f"{flag} must be >= 1, got {value}")
    update: dict = {}
    if seeds is not None:
        update["seeds"] = list(range(seeds))
    if steps is not None:
        update["proposed"] = {**budget.proposed, "steps": steps}
        update["bc"] = {**budget.bc, "steps": steps}
    if eval_seeds is not None:
        update["eval_seeds"] = [budget.eval_seeds[0] + i for i in range(eval_seeds)]
    if eval_episodes is not None:
        update["eval_episodes"] = eval_episodes
    if sweep_episodes is not None:
        update.update(dropout_episodes=sweep_episodes, guidance_episodes=sweep_episodes,
                      executor_random_episodes=sweep_episodes,
                      executor_swap_episodes=min(sweep_episodes, budget.executor_swap_episodes))
    if update and budget.name == "full":
        flags = " ".join(f"{f} {v}" for f, v in given.items() if v is not None)
        update["name"] = f"reduced ({flags})"
    return budget.model_copy(update=update)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="commgen-swarm reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny budgets, end to end in minutes (for CI)")
    parser.add_argument("--out", default=None, help="results folder (default results, or results/quick)")
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes (default 2)")
    parser.add_argument("--data", default=None, help="4-agent demonstration dataset (default data/cadrl_4agents_margin010, "
                        "the shipped recipe's; "
                        "--quick: a tiny one collected under the runs folder)")
    parser.add_argument("--runs", default=None, help="checkpoints folder (default runs/reproduce[-quick])")
    parser.add_argument("--results-md", default=None, help="report path (default RESULTS.md / RESULTS.quick.md "
                        "for the default --out, else OUT/RESULTS.md)")
    parser.add_argument("--seeds", type=int, default=None, help="number of training seeds (default: the budget's)")
    parser.add_argument("--steps", type=int, default=None, help="training steps of every learned method "
                        "(default: the budget's; full: training/configs/default.yaml's)")
    parser.add_argument("--eval-episodes", type=int, default=None,
                        help="Table I episodes per (method-seed, setting, evaluation seed)")
    parser.add_argument("--eval-seeds", type=int, default=None,
                        help="number of Table I evaluation seeds (default: the budget's)")
    parser.add_argument("--sweep-episodes", type=int, default=None,
                        help="episodes per level of the dropout and guidance sweeps and per executor setting")
    parser.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="training device (default cpu)")
    parser.add_argument("--train-workers", type=int, default=None,
                        help="training units run this many at a time, one torch thread each (default: 2 on "
                             "the CPU, 1 with --device cuda)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    train_workers = args.train_workers if args.train_workers is not None else (1 if args.device == "cuda" else 2)
    if train_workers < 1:
        parser.error("--train-workers must be >= 1")
    budget = scaled_budget(QUICK if args.quick else FULL, parser, seeds=args.seeds, steps=args.steps,
                           eval_seeds=args.eval_seeds, eval_episodes=args.eval_episodes,
                           sweep_episodes=args.sweep_episodes)
    default_out = Path("results/quick" if args.quick else "results")
    out = Path(args.out) if args.out else default_out
    runs = Path(args.runs) if args.runs else Path("runs/reproduce-quick" if args.quick else "runs/reproduce")
    data = Path(args.data) if args.data else (runs / "data" if args.quick else DEFAULT_DATA)
    if args.results_md:
        md = Path(args.results_md)
    elif args.out is None or out.resolve() == default_out.resolve():
        md = Path("RESULTS.quick.md" if args.quick else "RESULTS.md")
    else:
        md = out / ("RESULTS.quick.md" if args.quick else "RESULTS.md")
    out.mkdir(parents=True, exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    ctx = Context(budget=budget, out=out, runs=runs, data_path=data, workers=args.workers,
                  progress=not args.no_progress, units=Units(out, not args.no_progress), device=args.device,
                  train_workers=train_workers)
    res = run_pipeline(ctx)
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(build_report(ctx, res["table"], res["curves"], res["dropout"], res["guidance"], res["executor"],
                               res["timing"]))
    print(f"wrote {md} and {out}/ ({len(ctx.units.ran)} units run, {len(ctx.units.skipped)} reused, "
          f"{hms(res['timing']['wall'])})")
    return 0
