"""Train the communication-conditioned flow-matching policy on expert scenes (paper Sec. III-D).

    commgen-swarm train training/configs/default.yaml [--set steps=2000 --set device=cuda]

Reads top to bottom like the method:

1. a batch is B whole scenes (all N agents of one episode at one step), since messages need peers;
2. messages ``m_i = M(o_i)`` of the agents that run the policy, aggregated per receiver (Eqs. 5-8);
3. ``L_CFM`` (Eq. 11) with ``m_bar``, ``L_UFM`` (Eq. 12) with the null embedding, on the expert's
   next K actions of every active expert agent;
4. the privileged teacher ``h = T({(o_i, g_i)})`` and ``L_intent`` (Eq. 13); ``L_aux`` (Eq. 14)
   pulls ``m_bar`` through the frozen decoder towards ``o^(t+1)``;
5. ``L_total`` (Eq. 15), AdamW, cosine schedule; optionally (``ema_decay`` > 0, beyond the paper)
   an exponential moving average of the weights, which is what evaluations and checkpoints use;
6. every ``eval_every`` steps, closed-loop success/collision on random 4/6/8-agent cases.

Outputs in ``output_dir``: ``metrics.jsonl`` (one JSON object per line, ``"kind": "train"`` or
``"eval"``), ``train_config.json``, ``checkpoints/step_XXXXXXX/`` and ``latest/`` (each
``config.json`` + ``model.safetensors`` + ``trainer_state.safetensors`` / ``trainer_state.json``
for resuming), and ``final/``.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from safetensors.torch import load_file, save_file

from commgen_swarm.compute import set_compute_threads
from commgen_swarm.model.losses import (
    conditional_flow_matching_loss,
    distillation_loss,
    guidance_distillation_loss,
    intent_loss,
    one_step_decision,
    silent_decision,
    plan_clearance_loss,
    total_loss,
    unconditional_flow_matching_loss,
)
from commgen_swarm.model.network import CommGenModel
from commgen_swarm.model.policy import SwarmPolicy, save_checkpoint
from commgen_swarm.simulator import SimConfig
from commgen_swarm.training.config import RunConfig, TrainConfig

SCENE_FIELDS = ("obs", "next_obs", "actions", "action_mask", "global_ref", "active", "expert")


# --------------------------------------------------------------------------- data
class SceneTensors:
    """The datasets' arrays as torch tensors on the training device; [S, N, ...] each.

    Datasets may have different agent counts N (demonstrations with 4 agents, DAgger relabelling
    with 8 or 16): scenes are grouped by N and a batch is drawn from one group (a scene's agents
    exchange messages, so a batch is [B, N, ...] with one N). ``tensors`` are the first group's
    (the only one when every dataset has the same N).

    ``full_plan`` [S] is False for scenes whose chunks hold only the first action (DAgger
    relabelling, ``meta["labels"] == "first_action"``): their padding is unknown, not a stop."""

    def __init__(self, data, device: str = "cpu") -> None:
        parts = data if isinstance(data, (list, tuple)) else [data]
        self.part_sizes = [part.obs.shape[0] for part in parts]
        self.part_agents = [part.obs.shape[1] for part in parts]
        self.agent_counts = sorted(set(self.part_agents))
        self.groups = [self._stack([p for p in parts if p.obs.shape[1] == n], device) for n in self.agent_counts]
        self.tensors = self.groups[0]
        self.size = sum(self.part_sizes)

    @staticmethod
    def _stack(parts, device: str) -> dict[str, torch.Tensor]:
        arrays: dict[str, list[np.ndarray]] = {key: [] for key in SCENE_FIELDS}
        full_plan = []
        for part in parts:
            for key in SCENE_FIELDS:
                arr = getattr(part, key, None)
                if arr is None and key == "expert":  # datasets without non-cooperative agents
                    arr = np.ones(part.active.shape, dtype=bool)
                arrays[key].append(np.asarray(arr))
            arrays.setdefault("pose", []).append(np.asarray(part.state[..., :5]))  # shared_pose's layout
            first_only = (getattr(part, "meta", None) or {}).get("labels") == "first_action"
            full_plan.append(np.full(part.obs.shape[0], not first_only))
        tensors = {}
        for key, chunks in arrays.items():
            arr = np.concatenate(chunks)
            dtype = torch.bool if arr.dtype == bool else torch.float32
            tensors[key] = torch.as_tensor(arr, dtype=dtype, device=device)
        tensors["full_plan"] = torch.as_tensor(np.concatenate(full_plan), device=device)
        return tensors

    def sampling_weights(self, shares: list[float] | None) -> list[torch.Tensor] | None:
        """Per-scene sampling weights of each group ([S_g] each) giving dataset k the share
        shares[k] of the batches."""
        if shares is None:
            return None
        if len(shares) != len(self.part_sizes):
            raise ValueError(f"data_weights has {len(shares)} entries for {len(self.part_sizes)} datasets")
        device = self.tensors["obs"].device
        out = []
        for n in self.agent_counts:
            per_scene = [torch.full((size,), w / max(size, 1)) for size, w, k in
                         zip(self.part_sizes, shares, self.part_agents) if k == n]
            out.append(torch.cat(per_scene).to(device))
        return out

    def sample(self, batch_scenes: int, generator: torch.Generator,
               weights: list[torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """A batch of ``batch_scenes`` scenes of one agent count: the group is drawn in proportion
        to its scenes (or its weights' total), then scenes within it."""
        device = self.tensors["obs"].device
        g = 0
        if len(self.groups) > 1:
            mass = torch.tensor([float(w.sum()) for w in weights] if weights is not None
                                else [float(t["obs"].shape[0]) for t in self.groups], device=device)
            g = int(torch.multinomial(mass, 1, generator=generator))
        group = self.groups[g]
        if weights is None:
            index = torch.randint(0, group["obs"].shape[0], (batch_scenes,), generator=generator, device=device)
        else:
            index = torch.multinomial(weights[g], batch_scenes, replacement=True, generator=generator)
        return {k: v[index] for k, v in group.items()}

    def batch(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """Scenes ``index`` of the first group."""
        return {k: v[index] for k, v in self.tensors.items()}

    def learner_rows(self) -> list[tuple[dict[str, torch.Tensor], torch.Tensor]]:
        """[(group tensors, [S_g, N_g] bool)]: agents whose actions are imitated (active expert agents)."""
        return [(t, t["active"] & t["expert"]) for t in self.groups]


def fit_normalizer(model: CommGenModel, scenes: SceneTensors) -> None:
    rows = scenes.learner_rows()
    pick = lambda key: torch.cat([t[key][r] for t, r in rows])
    model.normalizer.fit(pick("obs"), pick("global_ref"), pick("actions"), pick("action_mask"))


# --------------------------------------------------------------------------- losses
def training_comm_mask(batch: dict[str, torch.Tensor], config: TrainConfig,
                       generator: torch.Generator) -> torch.Tensor:
    """Who hears whom in a batch of scenes [B, N, N] (i hears j): the agents that run the policy
    send; arrived senders left out (``ignore_arrived``); optional train-time link loss."""
    obs, expert = batch["obs"], batch["expert"]
    b, n, _ = obs.shape
    comm_mask = expert[:, None, :].expand(b, n, n)
    if config.ignore_arrived is not None:  # the senders' own d_goal, as the run time reads it from a message
        comm_mask = comm_mask & (obs[..., 0] > config.ignore_arrived)[:, None, :]
    if config.link_dropout > 0 and (config.link_dropout_max_agents is None or n <= config.link_dropout_max_agents):
        keep = torch.rand(b, n, n, generator=generator, device=obs.device) >= config.link_dropout
        comm_mask = comm_mask & keep
    return comm_mask


def model_inputs(model: CommGenModel, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """What the network reads per agent: obs [B, N, 8], with the shared-frame pose [B, N, 5] after
    it for a ``message_pose`` model."""
    return torch.cat([batch["obs"], batch["pose"]], dim=-1) if model.config.message_pose else batch["obs"]


def distillation_losses(model: CommGenModel, teacher: CommGenModel, batch: dict[str, torch.Tensor],
                        config: TrainConfig, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """``distill_guidance``: the student field's unguided S = 1 decision against the frozen
    teacher's guided one on the scenes' imitated agents (the communication module is the
    teacher's and gets no gradient)."""
    obs = batch["obs"]
    learn = batch["active"] & batch["expert"]
    with torch.no_grad():
        comm_mask = training_comm_mask(batch, config, generator)
        features, m_bar, has_message = model.encode(model_inputs(model, batch), comm_mask)
    shape = (*obs.shape[:2], model.config.horizon, model.config.action_dim)
    noise = torch.randn(shape, generator=generator, device=obs.device) * config.inference.noise_scale
    if config.distill_shield is None:
        loss = guidance_distillation_loss(model.velocity_field, teacher.velocity_field, noise, features, m_bar,
                                          has_message, config.distill_guidance, learn)
        return {"total": loss, "distill": loss}
    with torch.no_grad():
        plans = one_step_decision(teacher.velocity_field, noise, features, m_bar, has_message, config.distill_guidance)
        target, replaced = shielded_plans(teacher, plans, obs, batch["pose"], config.distill_shield, comm_mask)
        if not config.distill_shield_silent:  # the rows that heard nothing keep the teacher's decision
            replaced = replaced & has_message
            target = torch.where(has_message[..., None, None], target, plans)
    weight = learn.to(plans.dtype) * torch.where(replaced, config.distill_shield_weight, 1.0)
    loss = guidance_distillation_loss(model.velocity_field, teacher.velocity_field, noise, features, m_bar,
                                      has_message, config.distill_guidance, weight, target=target)
    share = (replaced & learn).sum() / learn.sum().clamp(min=1)
    out = {"total": loss, "distill": loss, "shield_replaced": share.to(loss.dtype)}
    if not config.distill_shield_silent:  # and the unconditioned decision of every row stays the teacher's
        silent = torch.zeros_like(has_message)
        null = guidance_distillation_loss(model.velocity_field, teacher.velocity_field, noise, features, m_bar,
                                          silent, config.distill_guidance, learn)
        out["distill_silent"] = null
        out["total"] = loss + null
    return out


def shielded_plans(model: CommGenModel, plans: torch.Tensor, obs: torch.Tensor, pose: torch.Tensor,
                   shield, heard: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Standardised plans [B, N, K, 2] after the local safety filter (``shield``, a ShieldConfig)
    judged their first commands as the run time does (clipped to the agent model's limits; the
    agent's last speed from its pose [B, N, 5]; obs [B, N, 8] raw): where the filter replaced a
    command, the plan's first step becomes the filter's command and every later heading turns by
    as much (the plan's later heading changes kept). -> (plans, replaced [B, N] bool).

    With the filter's ``messages`` option (and its ``silent_*`` settings) ``heard`` [B, N, N] (i
    heard j this step; the diagonal is ignored) says whose messages each agent has: the filter
    keeps clear of them at the poses their messages carry, and gives an observed neighbour that no
    heard sender places (a silent one) its own look-ahead and clearance, as at run time."""
    from commgen_swarm.agent_model import AgentLimits
    from commgen_swarm.shield import message_obstacles, shield_commands

    first = model.normalizer.denormalize_actions(plans[..., :1, :], obs[..., 2], obs[..., 1])[..., 0, :]
    flat_obs = obs.reshape(-1, obs.shape[-1]).double().cpu().numpy()
    last_speed = torch.linalg.norm(pose[..., 3:5], dim=-1).reshape(-1).double().cpu().numpy()
    others = None
    if shield.messages != "off":
        if heard is None:
            raise ValueError("the filter's messages option needs who heard whom (shielded_plans(..., heard=...))")
        b, n = obs.shape[:2]
        inputs = torch.cat([obs, pose], dim=-1).double().cpu().numpy()                 # [B, N, 13]
        received = heard.cpu().numpy() & ~np.eye(n, dtype=bool)                         # [B, N, N]
        senders = np.broadcast_to(inputs[:, None], (b, n, n, inputs.shape[-1])).reshape(b * n, n, -1)
        others = message_obstacles(inputs.reshape(b * n, -1), senders, received.reshape(b * n, n), 0, shield)
    commands, replaced = shield_commands(flat_obs, first.reshape(-1, 2).double().cpu().numpy(), last_speed,
                                         AgentLimits(), shield, others)
    commands = torch.as_tensor(commands, dtype=plans.dtype, device=plans.device).reshape(first.shape)
    replaced = torch.as_tensor(replaced, device=plans.device).reshape(first.shape[:-1]) & (obs[..., 2] > 0)
    out = plans.clone()
    if model.normalizer.raw:  # the plan is the commands themselves
        out[..., 0, :] = torch.where(replaced[..., None], commands, plans[..., 0, :])
        return out, replaced
    mean, std = model.normalizer.action_mean, model.normalizer.action_std
    turn = torch.remainder(commands[..., 1] - first[..., 1] + math.pi, 2 * math.pi) - math.pi  # [B, N] rad
    speed = (commands[..., 0] / obs[..., 2] - mean[0]) / std[0]
    out[..., 0, 0] = torch.where(replaced, speed, plans[..., 0, 0])
    out[..., 1] = plans[..., 1] + torch.where(replaced, turn / std[1], 0.0)[..., None]
    return out, replaced


def compute_losses(model: CommGenModel, batch: dict[str, torch.Tensor], config: TrainConfig,
                   generator: torch.Generator) -> dict[str, torch.Tensor]:
    """All terms of Eq. (15) on one batch of scenes. Returns a dict of scalar tensors."""
    obs, expert, active = batch["obs"], batch["expert"], batch["active"]
    b, n, _ = obs.shape
    device = obs.device
    learn = active & expert                                         # [B, N] imitated agents

    if config.communication:
        comm_mask = training_comm_mask(batch, config, generator)
        features, m_bar, has_message = model.encode(model_inputs(model, batch), comm_mask)  # [B,N,F], [B,N,d_c], [B,N]
    else:  # ablation: nobody hears anybody, so the communication module never runs
        features = model.normalizer.observations(obs)

    actions = model.normalizer.normalize_actions(batch["actions"], obs[..., 2], obs[..., 1])   # [B,N,K,2]
    padding_is_stop = batch["full_plan"][:, None, None] & config.train_on_padding
    plan_valid = learn[..., None] & (batch["action_mask"] | padding_is_stop)
    plan_valid = plan_valid[..., None]                                             # [B,N,K,1]

    def draw():
        noise = torch.randn(actions.shape, generator=generator, device=device)
        tau = torch.rand((b, n), generator=generator, device=device)
        return noise, tau

    if not config.communication:  # without messages the unconditioned field is the whole policy
        l_ufm = unconditional_flow_matching_loss(model.velocity_field, actions, features, plan_valid, *draw())
        zero = l_ufm.new_zeros(())
        return {"total": l_ufm, "cfm": zero, "ufm": l_ufm, "aux": zero, "intent": zero}
    cond_valid = plan_valid & has_message[..., None, None]
    l_cfm = conditional_flow_matching_loss(model.velocity_field, actions, features, m_bar, cond_valid, *draw())
    l_ufm = unconditional_flow_matching_loss(model.velocity_field, actions, features, plan_valid, *draw())

    next_features = model.normalizer.observations(batch["next_obs"])
    global_ref = model.normalizer.global_reference(batch["global_ref"])
    h = model.teacher(features, global_ref)
    l_intent = intent_loss(model.decoder, h, next_features, active[..., None])
    l_aux = distillation_loss(model.decoder, m_bar, next_features, (learn & has_message)[..., None])
    l_total = total_loss(l_cfm, l_ufm, l_aux, l_intent, config.lambda_1, config.lambda_2)
    out = {"total": l_total, "cfm": l_cfm, "ufm": l_ufm, "aux": l_aux, "intent": l_intent}
    if config.clearance_weight > 0:  # beyond the paper: the plan the network would execute, kept clear
        terms = clearance_term(model, batch, features, m_bar, has_message, learn, config, generator)
        out["clearance"] = terms[0]
        out["total"] = l_total + config.clearance_weight * terms[0]
        if config.clearance_silent_weight > 0:
            out["clearance_silent"] = terms[1]
            out["total"] = out["total"] + config.clearance_silent_weight * terms[1]
    return out


def clearance_term(model: CommGenModel, batch: dict[str, torch.Tensor], features: torch.Tensor,
                   m_bar: torch.Tensor, has_message: torch.Tensor, learn: torch.Tensor, config: TrainConfig,
                   generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The plan-clearance loss on the decision the network takes at run time (S = 1, the
    checkpoint's guidance weight and sampling temperature) from fresh noise, for every imitated
    agent, whether or not its expert label covers the whole plan (DAgger rows too); with
    ``clearance_hold_steps`` the plan's last command is walked on beyond its K steps. Returns
    (that loss, the same loss on the decision each of them would take hearing nothing, from the
    same noise, or None when ``clearance_silent_weight`` is 0)."""
    obs = batch["obs"]
    shape = (*obs.shape[:2], model.config.horizon, model.config.action_dim)
    noise = torch.randn(shape, generator=generator, device=obs.device) * config.inference.noise_scale
    plans = one_step_decision(model.velocity_field, noise, features, m_bar, has_message,
                              config.inference.guidance_weight)

    wary = None
    if config.clearance_noncoop_weight != 1.0 or config.clearance_noncoop_margin is not None \
            or config.clearance_noncoop_hold_steps:
        wary = batch["active"] & ~batch["expert"]   # non-cooperative partners still on their way

    def clearance(plans: torch.Tensor) -> torch.Tensor:
        speeds, headings = model.normalizer.speeds_and_headings(plans, obs[..., 2], obs[..., 1])
        speeds = torch.minimum(speeds.clamp(min=0.0), obs[..., 2:3])   # as the agent model executes them
        hold = config.clearance_hold_steps + config.clearance_noncoop_hold_steps
        speeds, headings = hold_last_command(speeds, hold), hold_last_command(headings, hold)
        only_after = model.config.horizon + config.clearance_hold_steps if config.clearance_noncoop_hold_steps else None
        return plan_clearance_loss(speeds, headings, batch["pose"], batch["global_ref"][..., 2:4], obs[..., 3],
                                   learn, SimConfig().dt, config.clearance_margin, wary=wary,
                                   wary_weight=config.clearance_noncoop_weight,
                                   wary_margin=config.clearance_noncoop_margin, wary_only_after=only_after)

    silent = None
    if config.clearance_silent_weight > 0:
        silent = clearance(silent_decision(model.velocity_field, noise, features))
    return clearance(plans), silent


def hold_last_command(x: torch.Tensor, steps: int) -> torch.Tensor:
    """A plan's per-step quantity [..., K] walked on with its last value for ``steps`` more
    steps -> [..., K + steps] (the clearance loss's look-ahead beyond the plan)."""
    if steps == 0:
        return x
    return torch.cat([x, x[..., -1:].expand(*x.shape[:-1], steps)], dim=-1)


# --------------------------------------------------------------------------- evaluation
def closed_loop_eval(model: CommGenModel, config: TrainConfig, step: int) -> dict:
    """Success / collision of the current model on random cases with 4, 6, 8 agents."""
    from commgen_swarm.evaluation import run_episodes, summarize
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.commgen import CommgenPolicy

    was_training = model.training
    eval_model = model.to("cpu")  # rollouts are small; the harness is numpy
    record = {"kind": "eval", "step": step}
    t0 = time.time()
    for n in config.eval_agent_counts:
        cases = generate("random", n, config.eval_episodes, config.eval_seed + n)
        policy = CommgenPolicy(SwarmPolicy(eval_model, config.inference), seed=config.eval_seed)
        summary = summarize(run_episodes(cases, {"commgen": policy}, "commgen"))
        record[f"success_{n}"] = summary["success"]
        record[f"collision_{n}"] = summary["collision"]
        record[f"timeout_{n}"] = summary["timeout"]
    record["eval_seconds"] = round(time.time() - t0, 1)
    model.to(config.device)
    model.train(was_training)
    return record


# --------------------------------------------------------------------------- weight average
class WeightAverage:
    """Exponential moving average of a model's parameters (``TrainConfig.ema_decay``; beyond the
    paper, as diffusion and flow policies commonly train): after every optimiser step
    ``shadow <- d shadow + (1 - d) weights`` with ``d = min(decay, (1 + k) / (10 + k))`` at the
    k-th update (a short warm-up, so early weights do not linger). ``shadow`` is a full model
    (buffers such as the normalisation copied from the start) used for evaluation and saving."""

    def __init__(self, model: CommGenModel, decay: float) -> None:
        self.decay = float(decay)
        self.updates = 0
        self.shadow = copy.deepcopy(model).eval()
        for p in self.shadow.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: CommGenModel) -> None:
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        torch._foreach_lerp_(list(self.shadow.parameters()), [p.detach() for p in model.parameters()], 1.0 - d)
        self.updates += 1


# --------------------------------------------------------------------------- checkpoints
def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict, dict]:
    state = optimizer.state_dict()
    tensors, scalars = {}, {"param_groups": state["param_groups"], "state": {}}
    for idx, st in state["state"].items():
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"optimizer.{idx}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars["state"].setdefault(str(idx), {})[key] = value
    return tensors, scalars


def save_training_state(folder: Path, model: CommGenModel, optimizer, step: int,
                        generator: torch.Generator, config: TrainConfig,
                        average: WeightAverage | None = None) -> None:
    """A resumable checkpoint. ``model.safetensors`` holds the weights to use (the average when
    there is one); the optimised weights then go to the trainer state as ``raw.*``."""
    extra = {"training": {"step": step, "data": config.data, "ema_decay": config.ema_decay}}
    save_checkpoint(average.shadow if average else model, folder, config.inference, extra=extra)
    tensors, scalars = _optimizer_tensors(optimizer)
    tensors["generator_state"] = generator.get_state()
    if average is not None:
        tensors.update({f"raw.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()})
    save_file(tensors, str(folder / "trainer_state.safetensors"))
    meta = {"step": step, "optimizer": scalars, "ema_updates": average.updates if average else None}
    (folder / "trainer_state.json").write_text(json.dumps(meta))


def load_training_state(folder: Path, model: CommGenModel, optimizer, generator: torch.Generator,
                        device: str, average: WeightAverage | None = None) -> int:
    weights = load_file(str(folder / "model.safetensors"), device=device)
    tensors = load_file(str(folder / "trainer_state.safetensors"))
    meta = json.loads((folder / "trainer_state.json").read_text())
    raw = {k[len("raw."):]: v.to(device) for k, v in tensors.items() if k.startswith("raw.")}
    if average is not None:
        if not raw:
            raise ValueError(f"{folder} was saved without a weight average; resume with ema_decay: 0")
        average.shadow.load_state_dict(weights)
        average.updates = int(meta.get("ema_updates") or 0)
    elif raw:
        raise ValueError(f"{folder} was saved with a weight average (ema_decay > 0); resume with the same setting")
    model.load_state_dict(raw or weights)
    state = {"param_groups": meta["optimizer"]["param_groups"], "state": {}}
    for key, value in tensors.items():
        if key.startswith("optimizer."):
            _, idx, name = key.split(".", 2)
            state["state"].setdefault(int(idx), {})[name] = value.to(device) if name != "step" else value
    for idx, extra in meta["optimizer"]["state"].items():
        state["state"].setdefault(int(idx), {}).update(extra)
    optimizer.load_state_dict(state)
    generator.set_state(tensors["generator_state"])
    return int(meta["step"])


# --------------------------------------------------------------------------- loop
def learning_rate(config: TrainConfig, step: int) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(config.steps - config.warmup_steps, 1)
    floor = config.min_lr_ratio
    return config.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def adamw(params, lr: float, weight_decay: float = 0.01) -> torch.optim.AdamW:
    """The optimiser of every training loop here: AdamW in its fused kernel (one pass over all
    parameters; the default loops over them in Python: 4.5-4.9 -> 1.3-1.5 ms of a ~50 ms step on 2
    cores, docs/BENCHMARKS.md). The same update up to float rounding."""
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, fused=True)


def start_run(config: RunConfig) -> tuple[Path, str]:
    """Threads, seeds and device of a run; creates ``output_dir`` with ``train_config.json`` in it.
    Returns (output folder, device)."""
    # torch's threads, and as many for the periodic evaluation's inference graphs (BLAS stays at one)
    set_compute_threads(config.num_threads, blas_threads=1)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    if config.device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device=cuda but torch sees no GPU")
    out = Path(config.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_config.json").write_text(json.dumps(config.model_dump(mode="json"), indent=2))
    return out, config.device


def train(config: TrainConfig, data=None, progress: bool = True) -> dict:
    """Run (or resume) training. ``data``: an in-memory SceneDataset (default: load config.data).
    Returns the last logged losses and evaluation."""
    from tqdm.auto import tqdm

    out, device = start_run(config)

    if data is None:
        from commgen_swarm.dataset import load_dataset

        folders = config.data if isinstance(config.data, list) else [config.data]
        data = [load_dataset(f) for f in folders]
    scenes = SceneTensors(data, device)
    model = CommGenModel(config.model).to(device)
    if scenes.tensors["actions"].shape[2] != config.model.horizon:
        raise ValueError(f"dataset horizon {scenes.tensors['actions'].shape[2]} != model.horizon {config.model.horizon}")
    if config.init_checkpoint:
        model.load_state_dict(load_file(str(Path(config.init_checkpoint) / "model.safetensors"), device=device))
    else:
        fit_normalizer(model, scenes)
    teacher = None
    if config.distill_guidance is not None:  # the teacher: init_checkpoint's weights, frozen
        teacher = copy.deepcopy(model).eval().requires_grad_(False)
    trained = model.velocity_field.parameters() if teacher is not None else model.parameters()
    optimizer = adamw(trained, lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator(device=device)
    generator.manual_seed(config.seed)
    average = WeightAverage(model, config.ema_decay) if config.ema_decay > 0 else None

    start = 0
    latest = out / "latest"
    if config.resume and (latest / "trainer_state.json").exists():
        start = load_training_state(latest, model, optimizer, generator, device, average)
    metrics_file = (out / "metrics.jsonl").open("a")

    def log(record: dict) -> None:
        metrics_file.write(json.dumps(record) + "\n")
        metrics_file.flush()

    weights = scenes.sampling_weights(config.data_weights)
    model.train()
    last: dict = {}
    running: dict[str, float] = {}
    t0 = time.time()
    window_start, window_steps = time.perf_counter(), 0
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, desc="train",
               disable=not progress, dynamic_ncols=True)
    for step in bar:
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, step)
        batch = scenes.sample(config.batch_scenes, generator, weights)
        losses = compute_losses(model, batch, config, generator) if teacher is None else \
            distillation_losses(model, teacher, batch, config, generator)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        if average is not None:
            average.update(model)
        for k, v in losses.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        done = step + 1
        window_steps += 1
        if done % config.log_every == 0 or done == config.steps:
            count = (done - start) % config.log_every or config.log_every
            seconds = time.perf_counter() - window_start  # the optimiser's own time, evaluations excluded
            last = {"kind": "train", "step": done, "lr": optimizer.param_groups[0]["lr"],
                    "elapsed_s": round(time.time() - t0, 1),
                    "steps_per_s": round(window_steps / seconds, 2),
                    "scenes_per_s": round(window_steps * config.batch_scenes / seconds, 1),
                    **{f"loss_{k}": v / count for k, v in running.items()}}
            running = {}
            log(last)
            bar.set_postfix(loss=f"{last['loss_total']:.4f}", steps_s=f"{last['steps_per_s']:.1f}",
                            **({"cfm": f"{last['loss_cfm']:.4f}"} if "loss_cfm" in last else {}))
        if config.eval_every and (done % config.eval_every == 0 or done == config.steps):
            record = closed_loop_eval(average.shadow if average else model, config, done)
            log(record)
            last = {**last, **record, "kind": "train+eval"}
            bar.write(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()))
        if done % config.checkpoint_every == 0 or done == config.steps:
            folder = out / "checkpoints" / f"step_{done:07d}"
            save_training_state(folder, model, optimizer, done, generator, config, average)
            publish_latest(folder, latest)
        if done % config.log_every == 0 or done == config.steps:
            window_start, window_steps = time.perf_counter(), 0
    bar.close()
    final = average.shadow if average else model
    save_checkpoint(final.to("cpu"), out / "final", config.inference,
                    extra={"training": {"step": config.steps, "data": config.data, "ema_decay": config.ema_decay,
                                        **({"distilled_from": config.init_checkpoint,
                                            "distilled_guidance_weight": config.distill_guidance}
                                           if teacher is not None else {})}})
    metrics_file.close()
    return last


def _parse_value(text: str):
    return yaml.safe_load(text)


def publish_latest(folder: Path, latest: Path) -> None:
    """Make ``latest`` a copy of checkpoint ``folder``, swapped in whole (a crash never leaves a
    half-written ``latest``)."""
    tmp = latest.with_name(latest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(folder, tmp)
    shutil.rmtree(latest, ignore_errors=True)
    tmp.rename(latest)


def main(argv: list[str] | None = None) -> int:
    """``commgen-swarm train CONFIG.yaml [--set key=value ...]``."""
    parser = argparse.ArgumentParser(prog="commgen-swarm train", description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="+", help="training config YAML (see training/configs/default.yaml); "
                        "several: they train side by side, one torch thread each (training/side_by_side.py)")
    parser.add_argument("--at-once", type=int, default=2, help="with several configs, how many train at a time")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config field (dotted keys, YAML values), e.g. --set steps=500 "
                             "--set model.field_hidden=128")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set expects KEY=VALUE, got {item!r}")
        overrides[key] = _parse_value(value)
    configs = [TrainConfig.from_yaml(path, overrides) for path in args.config]  # every config checked first
    if len({c.output_dir for c in configs}) < len(configs):
        parser.error("the configs share an output_dir: each run needs its own")
    if len(configs) == 1:
        print(json.dumps(train(configs[0], progress=not args.no_progress)))
        return 0
    from commgen_swarm.training.side_by_side import one_thread, run_side_by_side

    for out, result in run_side_by_side([(c.output_dir, train, (one_thread(c), None, False)) for c in configs],
                                        args.at_once):
        print(f"{out}: {json.dumps(result)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
