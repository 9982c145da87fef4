"""Training configuration (validated; YAML in, ``model_dump(mode="json")`` out)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from commgen_swarm.model.config import InferenceConfig, ModelConfig
from commgen_swarm.shield import ShieldConfig


class RunConfig(BaseModel):
    """What every training run here shares: optimiser, schedule, logging, checkpoints, device."""

    model_config = ConfigDict(extra="forbid")

    lr: float = Field(1e-3, gt=0.0, description="peak AdamW learning rate")
    min_lr_ratio: float = Field(0.05, ge=0.0, le=1.0, description="cosine decay floor, fraction of lr")
    warmup_steps: int = Field(500, ge=0)
    weight_decay: float = Field(1e-4, ge=0.0)
    grad_clip: float = Field(1.0, gt=0.0)
    batch_scenes: int = Field(256, gt=0, description="scenes per batch (each scene = all N agents)")
    steps: int = Field(20000, gt=0, description="optimizer steps")
    log_every: int = Field(50, gt=0)
    checkpoint_every: int = Field(2000, gt=0)
    eval_agent_counts: list[int] = Field(default_factory=lambda: [4, 6, 8])
    eval_episodes: int = Field(40, gt=0, description="random cases per agent count")
    eval_seed: int = Field(1_000_000, description="seed of the training-curve cases (not a benchmark seed)")
    seed: int = 0
    device: Literal["cpu", "cuda"] = "cpu"
    num_threads: int = Field(2, ge=1, description="torch CPU threads")
    resume: bool = Field(True, description="continue from output_dir/latest when it exists")


class TrainConfig(RunConfig):
    """Everything that determines a training run (paper Section III-D)."""

    data: str | list[str] = Field("data/cadrl_4agents", description="dataset folder(s) (scenes.npz + meta.json); "
                                  "several are concatenated")
    data_weights: list[float] | None = Field(None, description="share of each dataset in a batch (one per "
                                             "folder of data); None: every scene equally likely")
    init_checkpoint: str | None = Field(None, description="start from these weights (and their normalisation) "
                                        "instead of a fresh network, e.g. to fine-tune on DAgger data")
    output_dir: str = Field("runs/commgen-default", description="checkpoints, metrics.jsonl, config")
    model: ModelConfig = Field(default_factory=ModelConfig)
    inference: InferenceConfig = Field(default_factory=InferenceConfig,
                                       description="receding-horizon settings used in the closed-loop evals and saved with the checkpoint")
    lambda_1: float = Field(0.5, ge=0.0, lt=1.0, description="weight of L_UFM in Eq. (15)")
    lambda_2: float = Field(0.5, ge=0.0, lt=1.0, description="weight of L_aux in Eq. (15)")
    train_on_padding: bool = Field(True, description="padded plan entries past an agent's end ([0, 0] = "
                                   "stand still) are flow targets too, so a plan's tail near the goal means stop")
    communication: bool = Field(True, description="false: the ablation without communication -- no messages "
                                "are sent, and the policy is trained on L_UFM alone (the unconditioned field; "
                                "needs inference.guidance_weight 0)")
    link_dropout: float = Field(0.0, ge=0.0, lt=1.0, description="train-time probability that a message "
                                "is lost (per link); the paper trains with 0")
    link_dropout_max_agents: int | None = Field(None, ge=2, description="link_dropout only in scenes of at "
                                                "most this many agents (None: every scene)")
    ignore_arrived: float | None = Field(None, ge=0.0, description="beyond the paper: in training too, a receiver "
        "does not hear a sender whose observation puts it within this distance of its goal (an arrived agent), as "
        "InferenceConfig.ignore_arrived does at run time (None: every sender is heard, the paper)")
    clearance_weight: float = Field(0.0, ge=0.0, description="beyond the paper: weight of the plan-clearance "
                                    "loss (losses.plan_clearance_loss) on the S = 1 decision the network takes "
                                    "from noise: how deep its plan cuts into the other agents' discs when they "
                                    "keep their velocity. 0: off (the paper's losses only)")
    clearance_margin: float = Field(0.05, ge=0.0, description="clearance beyond the two radii that the "
                                    "plan-clearance loss asks for (m)")
    clearance_silent_weight: float = Field(0.0, ge=0.0, description="beyond the paper: weight of the same "
                                           "loss on the decision each agent would take hearing nothing (the "
                                           "unconditioned field's, from the same noise), whatever it heard: "
                                           "keeps the no-message behaviour safe. Needs clearance_weight > 0")
    clearance_noncoop_weight: float = Field(1.0, ge=1.0, description="beyond the paper: the plan-clearance "
                                            "penalty against non-cooperative partners (who do keep their "
                                            "velocity) is multiplied by this (1: as against any agent)")
    clearance_noncoop_margin: float | None = Field(None, ge=0.0, description="clearance beyond the two radii "
                                                   "asked for against non-cooperative partners (m; None: "
                                                   "clearance_margin)")
    clearance_noncoop_hold_steps: int = Field(0, ge=0, le=64, description="beyond the paper: the "
                                              "plan-clearance loss walks the plan's last command on for this "
                                              "many more steps against non-cooperative partners only")
    clearance_hold_steps: int = Field(0, ge=0, le=64, description="the plan-clearance loss walks the plan's "
                                      "last command on for this many more steps (a look-ahead beyond the "
                                      "plan's K; 0: the plan only)")
    distill_guidance: float | None = Field(None, gt=0.0, description="beyond the paper: guidance "
        "distillation. The field learns to give in one evaluation the S = 1 decision that init_checkpoint "
        "(the teacher, frozen) takes with this guidance weight in two (its conditioned and unconditioned "
        "evaluations mixed), from the same noise (inference.noise_scale), the same observations and the "
        "same aggregated messages; only the velocity field trains (the communication module stays the "
        "teacher's) and the result runs at inference.guidance_weight 1, half the field's arithmetic "
        "(losses.guidance_distillation_loss). None: off")
    distill_shield: ShieldConfig | None = Field(None, description="beyond the paper, with distill_guidance: "
        "the teacher's decision is passed through the local safety filter before the student imitates it (a "
        "replaced first command replaces the plan's first step, the later heading changes kept), so the "
        "network alone learns the filter's corrections; the filter reads the agent's own observation only. "
        "None: off")
    distill_shield_weight: float = Field(1.0, gt=0.0, description="weight of the rows whose command the "
                                         "filter replaced in the distillation loss (distill_shield)")
    distill_shield_silent: bool = Field(True, description="with distill_shield: the filter also shapes the "
        "decision of the rows that heard nothing (true), or (false) only the rows that heard a message are "
        "filtered and the student's unconditioned decision learns the teacher's own on every row, so w = 0 "
        "stays the teacher's and the messages keep their worth")
    eval_every: int = Field(2000, ge=0, description="closed-loop evaluation period in steps (0: off)")
    ema_decay: float = Field(0.0, ge=0.0, lt=1.0, description="exponential moving average of the weights "
                             "(beyond the paper; e.g. 0.999): evaluations and checkpoints use the average. "
                             "0: off, the paper's plain weights")

    @model_validator(mode="after")
    def _check(self) -> "TrainConfig":
        if self.data_weights is not None:
            folders = self.data if isinstance(self.data, list) else [self.data]
            if len(self.data_weights) != len(folders) or any(w < 0 for w in self.data_weights) or sum(self.data_weights) <= 0:
                raise ValueError(f"data_weights needs one non-negative weight per dataset, got {self.data_weights=}")
        if not self.communication and self.inference.guidance_weight != 0.0:
            raise ValueError("communication: false trains no conditioned field; set inference.guidance_weight: 0 "
                             f"(got {self.inference.guidance_weight})")
        if self.clearance_weight > 0 and (self.inference.euler_steps != 1 or not self.communication):
            raise ValueError("clearance_weight shapes the S = 1 decision of the communicating policy: it needs "
                             f"inference.euler_steps 1 and communication true (got {self.inference.euler_steps}, "
                             f"{self.communication})")
        if self.clearance_silent_weight > 0 and self.clearance_weight <= 0:
            raise ValueError("clearance_silent_weight adds to the plan-clearance loss: set clearance_weight > 0")
        if self.distill_guidance is not None:
            if self.init_checkpoint is None:
                raise ValueError("distill_guidance learns from init_checkpoint (the teacher): set init_checkpoint")
            if self.inference.euler_steps != 1 or self.inference.guidance_weight != 1.0 or not self.communication:
                raise ValueError("distill_guidance trains the S = 1 decision run without guidance: it needs "
                                 "inference.euler_steps 1, inference.guidance_weight 1 and communication true (got "
                                 f"{self.inference.euler_steps}, {self.inference.guidance_weight}, {self.communication})")
            if self.clearance_weight > 0:
                raise ValueError("distill_guidance imitates the teacher's decision only: set clearance_weight 0")
        if self.distill_shield is not None and self.distill_guidance is None:
            raise ValueError("distill_shield filters the teacher's decision: set distill_guidance (the teacher's w)")
        if any(n < 1 for n in self.eval_agent_counts):
            raise ValueError(f"eval_agent_counts must be positive, got {self.eval_agent_counts=}")
        return self

    @classmethod
    def from_yaml(cls, path: str | Path, overrides: dict | None = None) -> "TrainConfig":
        raw = yaml.safe_load(Path(path).read_text()) or {}
        for dotted, value in (overrides or {}).items():
            node = raw
            *parents, leaf = dotted.split(".")
            for key in parents:
                node = node.setdefault(key, {})
            node[leaf] = value
        return cls(**raw)
