"""Grow a checkpoint's network without changing its function (beyond the paper).

Two ways to give a trained network more capacity and keep what it has learned:

* ``--field-layers L``: residual blocks are appended to the velocity field; a new block's last
  layer starts at zero, so it adds nothing (``x + 0``) until training moves it;
* ``--comm-hidden H``: the hidden layers of M, I and alpha get ``H - h`` more units; a new unit's
  incoming weights are drawn as a fresh layer's, its outgoing weights are zero, so the old units
  and the outputs compute what they did.

The grown network's outputs equal the source's (tests/test_grow.py), and fine-tuning then decides
what the new capacity is for.

    python -m commgen_swarm.training.grow checkpoints/commgen-default runs/grown/final --field-layers 3
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

from commgen_swarm.model.config import InferenceConfig, ModelConfig
from commgen_swarm.model.network import CommGenModel
from commgen_swarm.model.policy import CONFIG_FILE, WEIGHTS_FILE, save_checkpoint


def _grown_tensor(name: str, old: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
    """One weight of the grown model: the source's block where it fits; in a wider hidden layer
    the new units' incoming rows as ``fresh`` (a newly initialised layer's) and every column that
    reads a new unit zero (old [r, c] -> [R, C])."""
    if old.shape == fresh.shape:
        return old.clone()
    out = torch.zeros_like(fresh)
    if old.dim() == 1:  # a bias: new units start at the fresh layer's bias
        out[:old.shape[0]] = old
        out[old.shape[0]:] = fresh[old.shape[0]:]
        return out
    rows, cols = old.shape
    out[:rows, :cols] = old
    out[rows:, :] = fresh[rows:, :]  # new units read everything, as a fresh layer's
    return out  # out[:rows, cols:], old units reading new ones, stays zero


def grow(source: Path, field_layers: int | None = None, comm_hidden: int | None = None,
         seed: int = 0) -> tuple[CommGenModel, InferenceConfig, dict]:
    """The source checkpoint's model with ``field_layers`` residual blocks and ``comm_hidden``
    hidden units in M, I and alpha (None: as the source), computing the source's function."""
    meta = json.loads((source / CONFIG_FILE).read_text())
    config = ModelConfig(**meta["model"])
    layers = config.field_layers if field_layers is None else int(field_layers)
    hidden = config.comm_hidden if comm_hidden is None else int(comm_hidden)
    if layers < config.field_layers or hidden < config.comm_hidden:
        raise ValueError(f"can only grow: {source} has field_layers {config.field_layers} and comm_hidden "
                         f"{config.comm_hidden}, asked {layers} and {hidden}")
    if (layers, hidden) == (config.field_layers, config.comm_hidden):
        raise ValueError(f"nothing to grow: {source} already has field_layers {layers} and comm_hidden {hidden}")
    torch.manual_seed(seed)
    model = CommGenModel(ModelConfig(**{**config.model_dump(), "field_layers": layers, "comm_hidden": hidden}))
    weights = load_file(str(source / WEIGHTS_FILE))
    target = model.state_dict()
    grown = {}
    for name, fresh in target.items():
        if name in weights:
            grown[name] = _grown_tensor(name, weights[name], fresh)
        elif ".fc2." in name:  # a new residual block's last layer: zero, so the block is the identity
            grown[name] = torch.zeros_like(fresh)
        else:  # a new block's norm and first layer, as initialised
            grown[name] = fresh.clone()
    missing = set(weights) - set(target)
    if missing:
        raise ValueError(f"{source} has weights the grown model lacks: {sorted(missing)[:3]}")
    model.load_state_dict(grown)
    return model, InferenceConfig(**meta.get("inference", {})), {
        "training": meta.get("training", {}), "grown_from": str(source),
        "grown": {"field_layers": [config.field_layers, layers], "comm_hidden": [config.comm_hidden, hidden]}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="checkpoint folder")
    parser.add_argument("out", type=Path, help="new checkpoint folder")
    parser.add_argument("--field-layers", type=int, help="residual blocks of the velocity field (more than the source's)")
    parser.add_argument("--comm-hidden", type=int, help="hidden width of M, I and alpha (more than the source's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the new units' incoming weights")
    args = parser.parse_args(argv)
    try:
        if not (args.source / CONFIG_FILE).is_file():
            raise ValueError(f"{args.source} is not a checkpoint folder (no {CONFIG_FILE})")
        model, inference, extra = grow(args.source, args.field_layers, args.comm_hidden, args.seed)
    except (ValueError, KeyError, OSError) as exc:
        print(f"grow: {exc}", file=sys.stderr)
        return 2
    save_checkpoint(model, args.out, inference, extra)
    g = extra["grown"]
    print(f"wrote {args.out} (field_layers {g['field_layers'][0]} -> {g['field_layers'][1]}, comm_hidden "
          f"{g['comm_hidden'][0]} -> {g['comm_hidden'][1]}; the same function as {args.source})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
