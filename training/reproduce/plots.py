"""The figures of the report: training curves, trajectories, rate curves (matplotlib, headless)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from commgen_swarm.training.reproduce.steps import Context


# =========================================================================== figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_curves(ctx: Context) -> list[dict]:
    """The proposed runs' closed-loop evaluation records (metrics.jsonl, "kind": "eval")."""
    out = []
    for seed in ctx.budget.seeds:
        path = ctx.runs / "proposed" / f"seed{seed}" / "metrics.jsonl"
        if not path.exists():
            continue
        by_step = {}
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            if rec.get("kind") == "eval":
                by_step[rec["step"]] = rec  # a resumed run may log a step twice: keep the last
        out += [{"seed": seed, **r} for r in by_step.values()]
    return out


def plot_curves(curves: list[dict], path: Path) -> bool:
    if not curves:
        return False
    plt = _plt()
    counts = sorted({int(k.split("_")[1]) for r in curves for k in r if k.startswith("success_")})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for n in counts:
        steps = sorted({r["step"] for r in curves if f"success_{n}" in r})
        for ax, key in zip(axes, ("success", "collision")):
            vals = [[r[f"{key}_{n}"] for r in curves if r["step"] == s and f"{key}_{n}" in r] for s in steps]
            mean = np.array([np.mean(v) for v in vals])
            std = np.array([np.std(v) for v in vals])
            ax.plot(steps, mean, marker="o", ms=3, label=f"{n} agents")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    for ax, key in zip(axes, ("success", "collision")):
        ax.set(xlabel="training step", ylabel=f"{key} rate", ylim=(-0.02, 1.02), title=f"{key} during training")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Proposed, trained on 4-agent demonstrations (mean ± std over training seeds)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_trajectories(panels: dict[str, dict], path: Path, title: str) -> None:
    plt = _plt()
    keys = list(panels)
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.8), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key in zip(axes[0], keys):
        tr = panels[key]
        pos = np.asarray(tr["positions"])[0]  # first episode [T+1, N, 2]
        t_len, n = pos.shape[:2]
        radius, goal = np.asarray(tr["radius"])[0], np.asarray(tr["goal"])[0]
        frames = np.linspace(0, t_len - 1, 5).astype(int)
        for i in range(n):
            c = colors[i % len(colors)]
            end = tr["end_step"][0][i]
            stop = t_len - 1 if end < 0 else end
            ax.plot(pos[: stop + 1, i, 0], pos[: stop + 1, i, 1], color=c, lw=1.2)
            for j, f in enumerate(frames):
                f = min(f, stop)
                ax.add_patch(plt.Circle(pos[f, i], radius[i], color=c, alpha=0.1 + 0.15 * j, lw=0))
            ax.plot(*goal[i], marker="*", ms=11, color=c, mec="k", mew=0.5)
            if tr["status"][0][i] == "collided":
                ax.plot(*pos[stop, i], marker="x", ms=10, color="k")
        ok = sum(s == "arrived" for s in tr["status"][0])
        ax.set_title(f"{key}\n{ok}/{n} reached the goal", fontsize=9)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_rate_curve(rows: list[dict], x: str, path: Path, xlabel: str, title: str,
                    network: dict | None = None) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    rows = sorted(rows, key=lambda r: r[x])
    xs = [r[x] for r in rows]
    for key, style in (("success", "-o"), ("collision", "--x")):
        mean = np.array([r[key] for r in rows])
        std = np.array([r[f"{key}_seed_std"] if f"{key}_seed_std" in r else r[f"{key}_std"] for r in rows])
        ax.errorbar(xs, mean, yerr=std, fmt=style, capsize=3, label=f"{key} (batched mask model)")
    if network:
        net = network["rows"]
        sub = [r for r in net if r.get("loss", 0) == 0 and r.get("success") is not None]
        nx = "blackout"
        if len({r["blackout"] for r in sub}) < 2:
            sub, nx = [r for r in net if r.get("blackout", 0) == 0 and r.get("success") is not None], "loss"
        sub = sorted(sub, key=lambda r: r[nx])
        label = "timesteps blacked out" if nx == "blackout" else "per-link loss p"
        ax.errorbar([r[nx] for r in sub], [r["success"] for r in sub], yerr=[r.get("success_std") or 0 for r in sub],
                    fmt="-s", capsize=3, label=f"success, real lossy network, the sweep's policy (x = {label})")
    ax.set(xlabel=xlabel, ylabel="fraction of agents", ylim=(-0.02, 1.02), title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
