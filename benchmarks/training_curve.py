"""Plot a training run's closed-loop curve: success (and collision) vs optimiser step for each
evaluated agent count, from the run's ``metrics.jsonl`` (the ``"kind": "eval"`` records).

    python benchmarks/training_curve.py runs/paper --png results/paper_curve.png [--title "paper config"]

Prints the table it plots (markdown) as well.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path


def eval_records(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    if not path.is_file():
        raise SystemExit(f"{run}: no metrics.jsonl (is it a training output_dir?)")
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    evals = sorted((r for r in records if r.get("kind") == "eval"), key=lambda r: r["step"])
    if not evals:
        raise SystemExit(f"{path}: no evaluation records (eval_every was 0?)")
    return evals


def agent_counts(evals: list[dict]) -> list[int]:
    return sorted({int(m.group(1)) for r in evals for k in r if (m := re.fullmatch(r"success_(\d+)", k))})


def markdown(evals: list[dict]) -> str:
    counts = agent_counts(evals)
    lines = ["| step | " + " | ".join(f"N={n} success" for n in counts) + " |",
             "|---|" + "---|" * len(counts)]
    for r in evals:
        lines.append(f"| {r['step']} | " + " | ".join(f"{r.get(f'success_{n}', float('nan')):.3f}" for n in counts) + " |")
    return "\n".join(lines)


def plot(evals: list[dict], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    steps = [r["step"] for r in evals]
    for n in agent_counts(evals):
        (line,) = ax.plot(steps, [r.get(f"success_{n}") for r in evals], marker="o", label=f"success, N={n}")
        ax.plot(steps, [r.get(f"collision_{n}") for r in evals], linestyle="--", alpha=0.5, color=line.get_color(),
                label=f"collision, N={n}")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("rate (closed loop, random cases)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="training output_dir (holds metrics.jsonl)")
    ap.add_argument("--png", type=Path, help="write the plot here")
    ap.add_argument("--title", default=None)
    args = ap.parse_args(argv)
    evals = eval_records(args.run)
    print(markdown(evals))
    if args.png:
        plot(evals, args.png, args.title or str(args.run))
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
