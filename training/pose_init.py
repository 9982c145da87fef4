"""Start a ``message_pose`` model from a checkpoint without it (beyond the paper).

The pose adds 9 pair features (:func:`commgen_swarm.model.communication.pose_geometry`) to the
input of the first layers of I and alpha, ``--relay`` 5 more (``relay_geometry``), ``--match`` 2 more
(``match_geometry``). This copies every weight of the source checkpoint and
gives those 9 new input columns zero weights, so the new model computes exactly the source's
function until training moves them; fine-tuning then only has to learn what the pose adds.

    python -m commgen_swarm.training.pose_init runs/m1-dagger7/final runs/pose-init/final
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


def with_pose(source: Path, relay: bool = False, match: bool = False) -> tuple[CommGenModel, InferenceConfig, dict]:
    """The source checkpoint's model as a ``message_pose`` model (and ``relay_neighbours``,
    ``neighbour_match``) whose new columns are zero. The new pair features come last in I's and
    alpha's input (pose, relay, match), so only those the source lacks at the end can be grown."""
    meta = json.loads((source / CONFIG_FILE).read_text())
    config = ModelConfig(**meta["model"])
    new = {"relay_neighbours": relay and not config.relay_neighbours,
           "neighbour_match": match and not config.neighbour_match}
    if config.message_pose and not any(new.values()):
        asked = [k for k, v in (("relay_neighbours", relay), ("neighbour_match", match)) if v]
        raise ValueError(f"{source} already has message_pose{''.join(' and ' + k for k in asked)}")
    if new["relay_neighbours"] and config.neighbour_match:
        raise ValueError(f"{source} has neighbour_match: relay_neighbours' columns would come before its own")
    if not config.pair_geometry:
        raise ValueError(f"{source} has no pair_geometry: the pose travels beside the raw observation")
    model = CommGenModel(ModelConfig(**{**config.model_dump(), "message_pose": True,
                                        "relay_neighbours": config.relay_neighbours or relay,
                                        "neighbour_match": config.neighbour_match or match}))
    weights = load_file(str(source / WEIGHTS_FILE))
    target = model.state_dict()
    for name, value in weights.items():
        if target[name].shape != value.shape:  # the first layers of I and alpha: wider input
            grown = torch.zeros_like(target[name])
            grown[:, :value.shape[1]] = value
            weights[name] = grown
    model.load_state_dict(weights)
    return model, InferenceConfig(**meta.get("inference", {})), {"training": meta.get("training", {}),
                                                                    "pose_init_from": str(source)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="checkpoint folder with pair_geometry, without message_pose")
    parser.add_argument("out", type=Path, help="new checkpoint folder")
    parser.add_argument("--relay", action="store_true", help="also relay_neighbours (5 more zero columns; the "
                        "source may already have message_pose)")
    parser.add_argument("--match", action="store_true", help="also neighbour_match (2 more zero columns; the "
                        "source may already have message_pose)")
    args = parser.parse_args(argv)
    try:
        if not (args.source / CONFIG_FILE).is_file():
            raise ValueError(f"{args.source} is not a checkpoint folder (no {CONFIG_FILE})")
        model, inference, extra = with_pose(args.source, args.relay, args.match)
    except (ValueError, KeyError, OSError) as exc:
        print(f"pose_init: {exc}", file=sys.stderr)
        return 2
    save_checkpoint(model, args.out, inference, extra)
    grown = "".join(f", {k}" for k, v in (("relay_neighbours", args.relay), ("neighbour_match", args.match)) if v)
    print(f"wrote {args.out} (message_pose{grown}, the same function as {args.source})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
