"""Fault sweeps over the real network, beside the batched simulator's mask model.

``commgen-swarm sweep SCENARIO.yaml --loss 0,0.25,0.5,0.75,0.9,0.95 --runs K [--blackout 0,0.5]
[--model gilbert_elliott --burst-length 4] [--shield both]``

``--shield off|on|both`` runs the learned agents as the network alone, behind the local safety
filter, or both (one line each on the plot); default: as the scenario says.

For every setting (loss p x blackout d) and run k (seed = scenario seed + k), the scenario is
launched through the runtime (router, relay, world, agent processes; no recorder) and scored:
success (fraction of agents that arrived without collision), collision (fraction collided) and
the delivered fraction of radio messages. The same cases are then rolled out in the batched
simulator with :class:`~commgen_swarm.policies.commgen.CommgenPolicy`'s mask model
(``link_loss=p``, ``dropout=d``) -- the learned policy only; without it (or without commgen
agents) that column is skipped with a message. Writes ``sweep.json``, ``sweep.csv`` and
``sweep.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

from commgen_swarm.runtime.radio_losses import OVERLOAD_WARN_FRACTION
from commgen_swarm.world.launcher import Launcher, add_run_args, new_run_id, overrides_from, spec_from_scenario


def _float_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def mask_model(spec, scenario_path: str, loss: float, blackout: float, seed: int):
    """(success, collision) of the same case in the batched simulator's mask model, or a string
    saying why it was skipped."""
    if "commgen" not in spec.policies:
        return "skipped: the scenario has no commgen agents (the mask model only degrades commgen)"
    try:
        from commgen_swarm.policies.commgen import CommgenPolicy
    except ImportError as e:
        return f"skipped: commgen_swarm.policies.commgen is not available ({e})"
    from commgen_swarm.evaluation import run_episodes

    policies = {"commgen": CommgenPolicy.from_options(spec.checkpoint, dropout=blackout, link_loss=loss,
                                                      seed=seed, **spec.policy_options)}
    names = set(spec.policies) - {"commgen"}
    for name in names:
        if name in ("noncooperative", "echo"):
            from commgen_swarm.policies.noncooperative import NonCooperativePolicy

            policies[name] = NonCooperativePolicy()
        else:  # cadrl, ga3c, orca: the batched harness's own
            from commgen_swarm.policies import make_policy

            policies[name] = make_policy(name)
    assign = ["noncooperative" if p == "echo" else p for p in spec.policies]
    res = run_episodes(spec.cases(), policies, np.array(assign, dtype=object), spec.sim_config())
    return float(res.metrics["success"].mean()), float(res.metrics["collision"].mean())


def sweep(scenario: str, losses, blackouts, runs: int, out: Path, network: dict, runtime: dict,
          seed: int | None = None, quiet: bool = False, mask: bool = True,
          shields: tuple = (None,)) -> list[dict]:
    """shields: the filter settings to run (None: the scenario's; False: the network alone; True:
    behind the filter)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    base_spec = spec_from_scenario(scenario)
    base_seed = base_spec.seed if seed is None else seed
    for shield in shields:
        options = {} if shield is None else {"shield": bool(shield)}
        shield_on = bool(base_spec.policy_options.get("shield")) if shield is None else bool(shield)
        for d in blackouts:
            for p in losses:
                per_run = []
                for k in range(runs):
                    s = base_seed + k
                    run_id = new_run_id(f"sweep-p{int(round(p * 100))}-d{int(round(d * 100))}-f{int(shield_on)}-r{k}")
                    spec = spec_from_scenario(scenario, run_id=run_id, out_dir=str(out / run_id), seed=s,
                                              network={**network, "loss": p, "blackout": d, "seed": s,
                                                       "blackout_seed": s}, runtime=runtime,
                                              policy_options=options)
                    t0 = time.monotonic()
                    res = Launcher(spec, record=False, quiet=True, wall_timeout_s=600).launch()
                    o = res.outcome or {}
                    n = max(len(o.get("success", [])), 1)
                    mm = mask_model(spec, scenario, p, d, s) if mask else "skipped: --no-mask"
                    per_run.append({
                        "success": sum(o.get("success", [])) / n, "collision": sum(o.get("collision", [])) / n,
                        "delivered": o.get("delivered_fraction"), "late": o.get("late_actions", 0),
                        "overload": (o.get("radio_losses") or {}).get("overload_fraction"),
                        "configured": (o.get("radio_losses") or {}).get("configured_fraction"),
                        "reason": o.get("reason", "failed"), "wall_s": time.monotonic() - t0,
                        "mask_success": mm[0] if isinstance(mm, tuple) else None,
                        "mask_collision": mm[1] if isinstance(mm, tuple) else None,
                        "mask_note": mm if isinstance(mm, str) else "",
                    })
                    if not quiet:
                        r = per_run[-1]
                        print(f"filter {'on' if shield_on else 'off'} loss {p:.2f} blackout {d:.2f} run {k}: success {r['success']:.2f} "
                              f"collision {r['collision']:.2f} delivered {r['delivered']} ({r['reason']}, "
                              f"{r['wall_s']:.1f} s)", flush=True)
                row = {"loss": p, "blackout": d, "shield": shield_on, "runs": runs}
                for key in ("success", "collision", "delivered", "mask_success", "mask_collision", "overload"):
                    vals = [r[key] for r in per_run if r[key] is not None]
                    row[key] = float(np.mean(vals)) if vals else None
                    row[f"{key}_std"] = float(np.std(vals)) if vals else None
                row["mask_note"] = per_run[0]["mask_note"]
                row["late_actions"] = int(sum(r["late"] for r in per_run))
                rows.append(row)
                warning = overload_warning(row, [r["configured"] for r in per_run])
                if warning and not quiet:
                    print(warning, flush=True)
    (out / "sweep.json").write_text(json.dumps(rows, indent=1))
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, out / "sweep.png")
    return rows


def overload_warning(row: dict, configured) -> str | None:
    """A warning when a level's delivered fraction is below what its configured loss explains:
    more than :data:`~commgen_swarm.runtime.radio_losses.OVERLOAD_WARN_FRACTION` of the expected messages
    lost to overload (``configured``: each run's fraction the loss model dropped)."""
    over = row.get("overload")
    if over is None or over <= OVERLOAD_WARN_FRACTION:
        return None
    conf = [c for c in configured if c is not None]
    explained = 1.0 - (float(np.mean(conf)) if conf else 0.0)
    return (f"warning: loss {row['loss']:.2f} blackout {row['blackout']:.2f}: delivered {row['delivered']:.3f}, "
            f"the configured model explains {explained:.3f}; {over:.3f} of the expected messages were lost to "
            f"overload (the CPUs, not the network model): this level measures the machine")


def format_table(rows: list[dict]) -> str:
    def f(x):
        return "-" if x is None else f"{x:.3f}"

    lines = [f"{'filter':>6} {'loss':>5} {'blackout':>8} {'success':>8} {'collision':>9} {'delivered':>9} "
             f"{'mask_succ':>9} {'mask_coll':>9} {'late':>5} {'overload':>8}"]
    for r in rows:
        lines.append(f"{'on' if r.get('shield') else 'off':>6} {r['loss']:>5.2f} {r['blackout']:>8.2f} "
                     f"{f(r['success']):>8} {f(r['collision']):>9} "
                     f"{f(r['delivered']):>9} {f(r['mask_success']):>9} {f(r['mask_collision']):>9} "
                     f"{r['late_actions']:>5} {f(r.get('overload')):>8}")
    notes = {r["mask_note"] for r in rows if r["mask_note"]}
    lines += [f"mask model {n}" for n in notes]
    return "\n".join(lines)


def plot_axes(rows: list[dict]) -> tuple[str, str]:
    """(x axis, one line per level of) for a sweep's rows: per-receiver loss on the x axis and a
    line per blackout fraction, unless only the blackout fraction varies."""
    levels = {k: {r[k] for r in rows} for k in ("loss", "blackout")}
    if len(levels["loss"]) == 1 and len(levels["blackout"]) > 1:
        return "blackout", "loss"
    return "loss", "blackout"


def plot(rows: list[dict], path: Path) -> None:
    """Outcome and delivered fraction against the swept setting (see :func:`plot_axes`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = {k: sorted({r[k] for r in rows}) for k in ("loss", "blackout")}
    x_key, line_key = plot_axes(rows)
    x_label = {"loss": "per-receiver loss p", "blackout": "fraction d of ticks blacked out"}[x_key]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    shields = sorted({bool(r.get("shield")) for r in rows})
    groups = [(lv, sh) for lv in levels[line_key] for sh in shields]
    many = len(groups) > 3  # then success only: runtime solid, mask model dashed, one colour a group
    for level, shield in groups:
        sub = sorted((r for r in rows if r[line_key] == level and bool(r.get("shield")) == shield),
                     key=lambda r: r[x_key])
        x = [r[x_key] for r in sub]
        tag = f" ({line_key} {level:g})" if len(levels[line_key]) > 1 else ""
        if len(shields) > 1:
            tag += " filter on" if shield else " network alone"
        line = axes[0].errorbar(x, [r["success"] for r in sub], yerr=[r["success_std"] or 0 for r in sub],
                                marker="o" if not shield else "s", capsize=3, label=f"runtime success{tag}")
        colour = line[0].get_color()
        if not many:
            axes[0].plot(x, [r["collision"] for r in sub], "--", marker="x", color=colour,
                         label=f"runtime collision{tag}")
        if any(r["mask_success"] is not None for r in sub):
            axes[0].plot(x, [r["mask_success"] for r in sub], "--" if many else ":", marker="+", color=colour,
                         alpha=0.7, label=f"mask model success{tag}")
            if not many:
                axes[0].plot(x, [r["mask_collision"] for r in sub], ":", marker="+", color=colour, alpha=0.5,
                             label=f"mask model collision{tag}")
        axes[1].plot(x, [r["delivered"] if r["delivered"] is not None else np.nan for r in sub], marker="o",
                     color=colour, label=f"measured{tag}")
        if not shield or len(shields) == 1:
            axes[1].plot(x, [(1 - r["loss"]) * (1 - r["blackout"]) for r in sub], "k:", label=f"(1-p)(1-d){tag}")
    axes[0].set(xlabel=x_label, ylabel="fraction of agents", ylim=(-0.02, 1.02), title=f"outcome vs {x_key}")
    axes[1].set(xlabel=x_label, ylabel="delivered fraction", ylim=(-0.02, 1.02), title="radio messages delivered")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6 if many else 7, ncol=2 if many else 1)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="commgen-swarm sweep", description=__doc__.split("\n")[0])
    ap.add_argument("scenario", help="scenario YAML file")
    ap.add_argument("--loss", type=_float_list, default=[0.0, 0.25, 0.5, 0.75, 0.9, 0.95],
                    help="comma-separated per-receiver loss probabilities")
    ap.add_argument("--blackout", type=_float_list, default=[0.0], help="comma-separated blackout fractions")
    ap.add_argument("--runs", type=int, default=3, help="runs per setting (seeds seed..seed+K-1)")
    ap.add_argument("--no-mask", action="store_true", help="skip the batched mask-model comparison")
    ap.add_argument("--shield", choices=["scenario", "off", "on", "both"], default="scenario",
                    help="learned agents: the network alone (off), behind the local safety filter (on), both, "
                    "or as the scenario says (default)")
    add_run_args(ap)
    ns = ap.parse_args(argv)
    if any(not 0 <= x <= 1 for x in ns.loss + ns.blackout):
        ap.error("--loss and --blackout values must be in [0, 1]")
    if ns.runs < 1:
        ap.error("--runs must be >= 1")
    net, rt = overrides_from(ns)
    out = Path(ns.out or Path("runs") / new_run_id("sweep"))
    try:
        rows = sweep(ns.scenario, ns.loss, ns.blackout, ns.runs, out, net, rt, seed=ns.seed,
                     quiet=ns.quiet, mask=not ns.no_mask,
                     shields={"scenario": (None,), "off": (False,), "on": (True,), "both": (False, True)}[ns.shield])
    except (FileNotFoundError, ValueError) as e:
        print(f"sweep: {e}", file=sys.stderr)
        return 2
    print(format_table(rows))
    print(f"wrote {out / 'sweep.json'}, {out / 'sweep.csv'}, {out / 'sweep.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
