"""Train the behavioural-cloning baselines on the expert scenes (Table I's BC rows).

    python -m commgen_swarm.training.baselines --kind attention --data data/cadrl_4agents --out runs/bc_attention
        [--steps 20000 --seed 0]

Reads like the method, top to bottom:

1. a batch is B whole scenes (all N agents of one episode at one step), as for the proposed
   method, because the attention and centralized baselines need the peers;
2. the network predicts every agent's next K actions, ``A_hat = f(.)`` (:mod:`commgen_swarm.policies.bc`);
3. ``L_BC = E ||A_hat_i - A_i||^2`` over the standardised actions of the active expert agents
   (:func:`behaviour_cloning_loss`), with the same padding rule and normaliser as the main model;
4. AdamW with the main model's warm-up + cosine schedule.

Outputs in ``output_dir`` (same layout as ``training.train``): ``metrics.jsonl`` (``"kind": "train"``
with ``loss_bc``; ``"kind": "eval"`` with ``success_N`` / ``collision_N`` / ``timeout_N`` when
``eval_every > 0``), ``train_config.json``, ``checkpoints/step_XXXXXXX/`` and ``latest/`` (``config.json`` +
``model.safetensors`` + ``trainer_state.*`` for resuming) and ``final/``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from pydantic import Field
from safetensors.torch import load_file, save_file

from commgen_swarm.policies.bc import BCConfig, BCModel, BCPolicy, check_agent_count, save_bc
from commgen_swarm.training.config import RunConfig
from commgen_swarm.training.train import SceneTensors, adamw, fit_normalizer, learning_rate, publish_latest, start_run


class BaselineTrainConfig(RunConfig):
    """Everything that determines one BC training run (optimiser and run fields: :class:`RunConfig`)."""

    data: str = Field("data/cadrl_4agents", description="dataset folder (scenes.npz + meta.json)")
    output_dir: str = Field("runs/bc", description="checkpoints, metrics.jsonl, config")
    model: BCConfig = Field(default_factory=BCConfig)
    train_on_padding: bool = Field(True, description="padded chunk entries past an agent's end ([0, 0]) are "
                                   "targets too, as for the main model")
    eval_every: int = Field(0, ge=0, description="closed-loop evaluation period in steps (0: off)")


# --------------------------------------------------------------------------- loss
def behaviour_cloning_loss(predicted: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``L_BC = E ||A_hat - A||^2`` over valid entries.

    predicted, actions: [B, N, K, 2] standardised; valid: [B, N, K, 1] bool/float."""
    v = valid.to(predicted.dtype).expand_as(predicted)
    return (((predicted - actions) ** 2) * v).sum() / v.sum().clamp(min=1.0)


def compute_loss(model: BCModel, batch: dict[str, torch.Tensor], config: BaselineTrainConfig) -> torch.Tensor:
    obs, expert, active = batch["obs"], batch["expert"], batch["active"]
    b, n, _ = obs.shape
    learn = active & expert                                            # [B, N] imitated agents
    comm_mask = expert[:, None, :].expand(b, n, n)                     # only policy agents send
    predicted = model(obs, comm_mask)
    actions = model.normalizer.normalize_actions(batch["actions"], obs[..., 2], obs[..., 1])
    valid = learn[..., None] & (batch["action_mask"] | config.train_on_padding)
    return behaviour_cloning_loss(predicted, actions, valid[..., None])


# --------------------------------------------------------------------------- evaluation
def closed_loop_eval(model: BCModel, config: BaselineTrainConfig, step: int) -> dict:
    """Success / collision on the training-curve cases (same cases as ``training.train``)."""
    from commgen_swarm.evaluation import run_episodes, summarize
    from commgen_swarm.generators import generate

    was_training = model.training
    model.to("cpu").eval()
    record: dict = {"kind": "eval", "step": step}
    t0 = time.time()
    for n in config.eval_agent_counts:
        if model.config.kind == "centralized" and n != model.config.num_agents:
            continue
        cases = generate("random", n, config.eval_episodes, config.eval_seed + n)
        summary = summarize(run_episodes(cases, {"bc": BCPolicy(model)}, "bc"))
        for key in ("success", "collision", "timeout"):
            record[f"{key}_{n}"] = summary[key]
    record["eval_seconds"] = round(time.time() - t0, 1)
    model.to(config.device).train(was_training)
    return record


# --------------------------------------------------------------------------- checkpoints
def _save_state(folder: Path, model: BCModel, optimizer, step: int, generator, config) -> None:
    save_bc(model, folder, extra={"training": {"step": step, "data": config.data}})
    state = optimizer.state_dict()
    tensors = {"generator_state": generator.get_state()}
    scalars: dict = {}
    for idx, st in state["state"].items():
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"optimizer.{idx}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(idx), {})[key] = value
    save_file(tensors, str(folder / "trainer_state.safetensors"))
    (folder / "trainer_state.json").write_text(json.dumps(
        {"step": step, "param_groups": state["param_groups"], "scalars": scalars}))


def _load_state(folder: Path, model: BCModel, optimizer, generator, device: str) -> int:
    model.load_state_dict(load_file(str(folder / "model.safetensors"), device=device))
    tensors = load_file(str(folder / "trainer_state.safetensors"))
    meta = json.loads((folder / "trainer_state.json").read_text())
    state: dict = {"param_groups": meta["param_groups"], "state": {}}
    for key, value in tensors.items():
        if key.startswith("optimizer."):
            _, idx, name = key.split(".", 2)
            state["state"].setdefault(int(idx), {})[name] = value.to(device) if name != "step" else value
    for idx, extra in meta["scalars"].items():
        state["state"].setdefault(int(idx), {}).update(extra)
    optimizer.load_state_dict(state)
    generator.set_state(tensors["generator_state"])
    return int(meta["step"])


# --------------------------------------------------------------------------- loop
def train_baseline(config: BaselineTrainConfig, data=None, progress: bool = True) -> dict:
    """Run (or resume) one BC training. ``data``: an in-memory SceneDataset (default: load
    ``config.data``). Returns the last logged record."""
    from tqdm.auto import tqdm

    out, device = start_run(config)
    if data is None:
        from commgen_swarm.dataset import load_dataset

        data = load_dataset(config.data)
    check_agent_count(config.model, data.obs.shape[1])
    if data.actions.shape[2] != config.model.horizon:
        raise ValueError(f"dataset horizon {data.actions.shape[2]} != model.horizon {config.model.horizon}")
    scenes = SceneTensors(data, device)
    model = BCModel(config.model).to(device)
    fit_normalizer(model, scenes)  # the main model's normaliser, fitted on the same rows
    optimizer = adamw(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator(device=device)
    generator.manual_seed(config.seed)
    start, latest = 0, out / "latest"
    if config.resume and (latest / "trainer_state.json").exists():
        start = _load_state(latest, model, optimizer, generator, device)
    metrics = (out / "metrics.jsonl").open("a")
    model.train()
    last: dict = {}
    running, t0 = 0.0, time.time()
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, desc=f"train {POLICY_LABEL[config.model.kind]}",
               disable=not progress, dynamic_ncols=True, leave=False)
    for step in bar:
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, step)
        index = torch.randint(0, scenes.size, (config.batch_scenes,), generator=generator, device=device)
        loss = compute_loss(model, scenes.batch(index), config)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        running += float(loss.detach())
        done = step + 1
        if done % config.log_every == 0 or done == config.steps:
            count = (done - start) % config.log_every or config.log_every
            last = {"kind": "train", "step": done, "lr": optimizer.param_groups[0]["lr"],
                    "elapsed_s": round(time.time() - t0, 1), "loss_bc": running / count}
            running = 0.0
            metrics.write(json.dumps(last) + "\n")
            metrics.flush()
            bar.set_postfix(loss=f"{last['loss_bc']:.4f}")
        if config.eval_every and (done % config.eval_every == 0 or done == config.steps):
            record = closed_loop_eval(model, config, done)
            metrics.write(json.dumps(record) + "\n")
            metrics.flush()
            last = {**last, **record, "kind": "train+eval"}
        if done % config.checkpoint_every == 0 or done == config.steps:
            folder = out / "checkpoints" / f"step_{done:07d}"
            _save_state(folder, model, optimizer, done, generator, config)
            publish_latest(folder, latest)
    bar.close()
    metrics.close()
    save_bc(model.to("cpu"), out / "final", extra={"training": {"step": config.steps, "data": config.data}})
    return last


POLICY_LABEL = {"decentralized": "BC", "attention": "BC+attention", "centralized": "centralized BC"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m commgen_swarm.training.baselines", description=__doc__.split("\n\n")[0])
    parser.add_argument("--kind", choices=["decentralized", "attention", "centralized"], required=True)
    parser.add_argument("--data", default="data/cadrl_4agents")
    parser.add_argument("--out", required=True, help="output_dir")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-scenes", type=int, default=256)
    parser.add_argument("--num-threads", type=int, default=2)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    config = BaselineTrainConfig(data=args.data, output_dir=args.out, model=BCConfig(kind=args.kind),
                                 steps=args.steps, seed=args.seed, batch_scenes=args.batch_scenes,
                                 num_threads=args.num_threads)
    print(json.dumps(train_baseline(config, progress=not args.no_progress)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
