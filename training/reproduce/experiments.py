"""What ``reproduce`` runs: the budgets (:data:`FULL`, :data:`QUICK`), the methods of Table I
(:data:`METHODS`), the paper's reference figures, and where the shipped inputs are."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from commgen_swarm.executor import NoiseConfig
from commgen_swarm.resources import shipped_checkpoint


DEFAULT_TRAIN_YAML = Path(str(files("commgen_swarm.training") / "configs" / "default.yaml"))
"""The proposed method's training config (package data of commgen_swarm.training)."""

SHIPPED_CHECKPOINT = shipped_checkpoint()
UNTRAINED = ("expert", "shipped")  # method families the pipeline evaluates but never trains

DEFAULT_DATA = Path("data/cadrl_4agents_margin010")
"""The shipped recipe's demonstrations (training/recipe_default.sh), collected when missing."""

NO_COMM_SWITCH = "communication"
"""The TrainConfig field that trains the proposed model without messages."""


# =========================================================================== budgets
class Budget(BaseModel):
    """How much of everything to do. Two presets: :data:`FULL` and :data:`QUICK`."""

    model_config = ConfigDict(extra="forbid")

    name: str
    seeds: list[int] = Field(description="training seeds of every learned method")
    data_episodes: int = Field(gt=0, description="expert episodes to collect when the dataset is missing")
    data_radius_margin: float = Field(0.1, ge=0.0, description="expert clearance margin of a collected dataset "
                                      "(training/recipe_default.sh's)")
    proposed: dict = Field(description="dotted TrainConfig overrides on top of training/configs/default.yaml")
    bc: dict = Field(description="BaselineTrainConfig fields (model sizes under 'model')")
    table_agents: list[int] = Field(description="Table I agent counts (paper: 4 and 8)")
    extra_agents: list[int] = Field(description="more agent counts (6, 16)")
    noncooperative: list[int] = Field(description="non-cooperative agents per episode (0 and 2)")
    eval_seeds: list[int]
    eval_episodes: int = Field(gt=0, description="random cases per (method-seed, setting, eval seed)")
    cadrl_agents: list[int] | None = Field(None, description="agent counts for the (slow) SA-CADRL expert "
                                           "(None: every count)")
    timeout_ratio: float = Field(8.0, gt=0.0, description="episode time limit / straight-line time")
    dropout_levels: list[float]
    dropout_episodes: int = Field(gt=0, description="per level and training seed (paper: 50)")
    dropout_trajectory_levels: list[float]
    guidance_weights: list[float]
    guidance_episodes: int = Field(gt=0)
    executor_methods: list[str]
    executor_swap_episodes: int = Field(gt=0, description="diagonal-swap repetitions (policy + noise seeds)")
    executor_random_episodes: int = Field(gt=0)
    noise_levels: dict[str, NoiseConfig]
    chunk_size: int | None = Field(None, gt=0, description="episodes per worker task (default: the "
                                   "episodes split evenly over the workers; outcomes do not depend on it)")


MODERATE_NOISE = NoiseConfig(position=0.03, heading=0.05, velocity=0.05, speed_noise=0.05, turn_noise=0.03)
HIGH_NOISE = NoiseConfig(position=0.10, heading=0.15, velocity=0.15, speed_noise=0.15, turn_noise=0.10)

FULL = Budget(
    name="full",
    seeds=[0, 1, 2, 3],
    data_episodes=2000,
    proposed={},  # training/configs/default.yaml as is (8000 steps, curves every 2000 on 4/6/8 agents)
    bc={"steps": 20000, "batch_scenes": 256, "warmup_steps": 500},
    table_agents=[4, 8], extra_agents=[6, 16], noncooperative=[0, 2],
    eval_seeds=[10_000, 10_001, 10_002, 10_003], eval_episodes=25,
    dropout_levels=[0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95], dropout_episodes=50,
    dropout_trajectory_levels=[0.5, 0.75, 0.95],
    guidance_weights=[0.0, 0.5, 1.0, 2.0], guidance_episodes=50,
    executor_methods=["proposed", "bc_attention"], executor_swap_episodes=20, executor_random_episodes=50,
    noise_levels={"none": NoiseConfig(), "moderate": MODERATE_NOISE, "high": HIGH_NOISE},
)

QUICK = Budget(
    name="quick",
    seeds=[0, 1],
    data_episodes=4,
    proposed={
        "steps": 8, "batch_scenes": 16, "warmup_steps": 2, "log_every": 2, "eval_every": 4,
        "checkpoint_every": 4, "eval_episodes": 1, "eval_agent_counts": [4, 6, 8], "num_threads": 1,
        "model.message_dim": 8, "model.comm_dim": 16, "model.comm_hidden": 32, "model.field_hidden": 32,
        "model.field_layers": 1, "model.tau_embed_dim": 8, "model.teacher_dim": 16, "model.teacher_layers": 1,
        "model.teacher_heads": 2, "model.decoder_hidden": 16, "inference.euler_steps": 4,
    },
    bc={"steps": 8, "batch_scenes": 16, "warmup_steps": 2, "log_every": 2, "checkpoint_every": 4,
        "num_threads": 1, "model": {"hidden": 32, "layers": 1, "message_dim": 8, "attention_dim": 8,
                                    "attention_heads": 1, "comm_hidden": 16}},
    table_agents=[4, 8], extra_agents=[6, 16], noncooperative=[0, 2],
    eval_seeds=[10_000, 10_001], eval_episodes=1, cadrl_agents=[4], timeout_ratio=1.5,
    dropout_levels=[0.0, 0.5, 0.95], dropout_episodes=1, dropout_trajectory_levels=[0.5, 0.75, 0.95],
    guidance_weights=[0.0, 0.5, 1.0, 2.0], guidance_episodes=1,
    executor_methods=["proposed", "bc"], executor_swap_episodes=1, executor_random_episodes=1,
    noise_levels={"none": NoiseConfig(), "high": HIGH_NOISE},
)


# =========================================================================== methods
@dataclass(frozen=True)
class Method:
    key: str
    label: str
    family: str                      # "proposed" (TrainConfig), "bc" (BaselineTrainConfig), "expert",
    #                                  "shipped" (a checkpoint of the repository, not retrained)
    train: dict = field(default_factory=dict)   # TrainConfig overrides / BC kind
    eval_options: dict = field(default_factory=dict)
    trained_as: str | None = None    # evaluate another method's checkpoints (inference-only variants)
    agent_counts: tuple[int, ...] | None = None  # None: every count
    paper: str | None = None         # the paper's row name
    checkpoint: str = "commgen-default"  # shipped family: which shipped checkpoint


METHODS = [
    Method("proposed", "Proposed", "proposed", paper="Proposed"),
    Method("no_comm", "Proposed w/o communication", "proposed", train={NO_COMM_SWITCH: False, "inference.guidance_weight": 0.0},
           eval_options={"guidance_weight": 0.0}, paper="Proposed w/o Communication"),
    Method("no_aux", "Proposed w/o auxiliary loss (λ2 = 0)", "proposed", train={"lambda_2": 0.0},
           paper="Proposed w/o Auxiliary Loss"),
    Method("no_uncond", "Proposed w/o unconditioned loss (λ1 = 0)", "proposed", train={"lambda_1": 0.0},
           paper="Proposed w/o Unconditioned Loss"),
    Method("proposed_w0", "Proposed, messages ignored at test (w = 0, not retrained)", "proposed",
           eval_options={"guidance_weight": 0.0}, trained_as="proposed"),
    Method("paper", "Proposed, the paper's configuration to the letter (checkpoints/commgen-paper, 1 training "
           "seed, not retrained here)", "shipped", checkpoint="commgen-paper", paper="Proposed"),
    Method("paper_plan", "Proposed, the paper's configuration in this project's plan space (checkpoints/"
           "commgen-paper-plan, 1 training seed, not retrained here)", "shipped", checkpoint="commgen-paper-plan"),
    Method("shipped", "Proposed, shipped checkpoint (+ DAgger beyond 4 agents, the pose in its messages; not "
           "retrained here)", "shipped", eval_options={"shield": False}),
    Method("shipped_local", "Proposed, commgen-local (the shipped recipe without the pose; not retrained here)",
           "shipped", checkpoint="commgen-local", eval_options={"shield": False}),
    Method("shipped_shield", "Proposed, shipped checkpoint + local safety filter (beyond the paper)", "shipped",
           eval_options={"shield": True}),
    Method("bc", "Decentralized BC", "bc", train={"kind": "decentralized"}, paper="Decentralized BC"),
    Method("bc_attention", "Decentralized BC w/ attention communication", "bc", train={"kind": "attention"},
           paper="Decentralized BC w/ Attention-Based Communication"),
    Method("bc_attention_pair", "Decentralized BC w/ attention communication + the pair features (beyond the "
           "paper)", "bc", train={"kind": "attention", "pair_geometry": True}),
    Method("bc_centralized", "Centralized BC", "bc", train={"kind": "centralized"}, agent_counts=(4,),
           paper="Centralized BC"),
    Method("cadrl", "Privileged SA-CADRL (expert)", "expert", paper="Privileged CADRL"),
    Method("ga3c", "Privileged GA3C-CADRL", "expert"),
    Method("orca", "ORCA", "expert"),
    Method("noncooperative", "Go-to-goal (floor)", "expert"),
    Method("noncooperative_shield", "Go-to-goal + local safety filter (the filter alone)", "expert",
           eval_options={"shield": True}),
]
METHOD = {m.key: m for m in METHODS}

PAPER_TABLE_I = {
    # the paper's Table I (success, collision) per setting, for comparison only
    "Proposed": {"N4_nc0": (0.97, 0.03), "N4_nc2": (0.80, 0.19), "N8_nc0": (0.92, 0.06), "N8_nc2": (0.79, 0.19)},
    "Proposed w/o Communication": {"N4_nc0": (0.31, 0.69), "N4_nc2": (0.36, 0.64), "N8_nc0": (0.52, 0.47), "N8_nc2": (0.48, 0.50)},
    "Proposed w/o Auxiliary Loss": {"N4_nc0": (0.86, 0.14), "N4_nc2": (0.75, 0.25), "N8_nc0": (0.93, 0.07), "N8_nc2": (0.77, 0.23)},
    "Proposed w/o Unconditioned Loss": {"N4_nc0": (0.87, 0.13), "N4_nc2": (0.81, 0.19), "N8_nc0": (0.88, 0.11), "N8_nc2": (0.81, 0.17)},
    "Decentralized BC": {"N4_nc0": (0.62, 0.38), "N4_nc2": (0.56, 0.44), "N8_nc0": (0.48, 0.52), "N8_nc2": (0.67, 0.33)},
    "Decentralized BC w/ Attention-Based Communication": {"N4_nc0": (0.79, 0.21), "N4_nc2": (0.70, 0.30), "N8_nc0": (0.83, 0.17), "N8_nc2": (0.71, 0.29)},
    "Centralized BC": {"N4_nc0": (0.63, 0.37), "N4_nc2": (0.56, 0.44)},
    "Privileged CADRL": {"N4_nc0": (1.0, 0.0), "N4_nc2": (0.90, 0.05), "N8_nc0": (0.98, 0.00), "N8_nc2": (0.95, 0.00)},
}


def method_unavailable(method: Method) -> str | None:
    """Why a method cannot run here (None: it can)."""
    if method.key == "no_comm":
        from commgen_swarm.training.config import TrainConfig

        if NO_COMM_SWITCH not in TrainConfig.model_fields:
            return (f"not available: TrainConfig has no switch to train without messages (needs a "
                    f"`{NO_COMM_SWITCH}: bool` field; see training/reproduce.py)")
    if method.key == "cadrl" and importlib.util.find_spec("gym_collision_avoidance") is None:
        return "not available: gym-collision-avoidance is not installed (scripts/install.sh)"
    if method.key == "ga3c":
        from commgen_swarm.policies.ga3c import checkpoint_prefix

        try:
            checkpoint_prefix()  # the package and its pretrained checkpoint (no TensorFlow needed)
        except (ImportError, FileNotFoundError) as exc:
            return f"not available: {exc}"
    return None
