"""Copy a trained checkpoint folder to where it ships, setting its default inference options.

    python -m commgen_swarm.training.ship_checkpoint runs/m1-dagger5/final checkpoints/commgen-default \
        --refine-without-messages --message-hold 20

Only ``config.json`` and ``model.safetensors`` are copied (weights byte for byte); the inference
options given here replace the trained run's, and the result is loaded once to check it. A
checkpoint is the learned network only: the local safety filter is not stored in it (scenarios,
``eval --shield`` and ``SwarmPolicy.from_pretrained(path, shield=True)`` compose it).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from pydantic import ValidationError

from commgen_swarm.model.config import InferenceConfig
from commgen_swarm.model.policy import CONFIG_FILE, WEIGHTS_FILE, SwarmPolicy


def ship(source: Path, target: Path, refine_without_messages: bool | None = None,
         message_hold: int | None = None, noise_scale: float | None = None,
         ignore_arrived: float | None = None) -> dict:
    """Copy source -> target; refine_without_messages sets the no-message fallback, message_hold
    how long a peer's last message stands in for it, noise_scale the starting noise's std (the
    sampling temperature) and ignore_arrived within what distance of its goal a sender is not
    heard (None: as trained). Returns the shipped inference settings."""
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (source / name).is_file():
            raise SystemExit(f"{source} is not a checkpoint folder: no {name}")
    meta = json.loads((source / CONFIG_FILE).read_text())
    inference = InferenceConfig(**{k: v for k, v in meta.get("inference", {}).items() if k != "shield"})
    if refine_without_messages is not None:
        inference = inference.model_copy(update={"refine_without_messages": refine_without_messages})
    for key, value in (("message_hold", message_hold), ("noise_scale", noise_scale),
                       ("ignore_arrived", ignore_arrived)):
        if value is not None:
            try:
                inference = InferenceConfig(**{**inference.model_dump(), key: value})  # validated
            except ValidationError as exc:
                raise SystemExit(f"--{key.replace('_', '-')} {value}: {exc.errors()[0]['msg']}") from None
    meta["inference"] = inference.model_dump(mode="json")
    target.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source / WEIGHTS_FILE, target / WEIGHTS_FILE)
    (target / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    SwarmPolicy.from_pretrained(target)  # it loads
    return meta["inference"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m commgen_swarm.training.ship_checkpoint", description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="trained checkpoint folder (e.g. runs/m1-dagger5/final)")
    ap.add_argument("target", type=Path, help="where it ships (e.g. checkpoints/commgen-default)")
    ap.add_argument("--refine-without-messages", action=argparse.BooleanOptionalAction, default=None,
                    help="no message received: refine the plan with the unconditioned field, or execute it "
                    "as is (default: as trained)")
    ap.add_argument("--message-hold", type=int, default=None,
                    help="steps a peer's last message stands in for it when no newer one arrives (default: as trained)")
    ap.add_argument("--noise-scale", type=float, default=None,
                    help="std of the starting noise, the sampling temperature (default: as trained)")
    ap.add_argument("--ignore-arrived", type=float, default=None, metavar="TOL",
                    help="leave out the messages of senders within TOL m of their goal (arrived; the task's "
                    "arrival radius is 0.2) (default: as trained)")
    args = ap.parse_args(argv)
    if args.source.resolve() == args.target.resolve():
        raise SystemExit("source and target are the same folder")
    print(json.dumps(ship(args.source, args.target, args.refine_without_messages, args.message_hold,
                                args.noise_scale, args.ignore_arrived)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
