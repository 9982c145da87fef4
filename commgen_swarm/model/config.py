"""Configuration of the communication-conditioned flow-matching policy (paper Section III).

Two typed configs: :class:`ModelConfig` fixes the network (it is saved in a checkpoint's
``config.json``), :class:`InferenceConfig` holds the receding-horizon settings of Section III-E
that may change at test time without retraining (S, the guidance weight w, the no-message
fallback).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from commgen_swarm.agent_model import ACTION_DIM
from commgen_swarm.observation import GLOBAL_REF_DIM, OBS_DIM
from commgen_swarm.shield import ShieldConfig


class ModelConfig(BaseModel):
    """Sizes of every part of the network."""

    model_config = ConfigDict(extra="forbid")

    obs_dim: int = Field(OBS_DIM, description="raw local observation o_i (Sec. II-B)")
    global_ref_dim: int = Field(GLOBAL_REF_DIM, description="privileged g_i of the teacher")
    action_dim: int = Field(ACTION_DIM, description="[speed, heading change]")
    horizon: int = Field(8, gt=0, description="K, actions per plan A: [K, 2]")
    action_space: Literal["plan", "raw"] = Field(
        "plan", description="where the flow lives (model.normalization): 'plan' (beyond the paper) "
        "[speed / v_pref, heading from the goal direction after k steps], standardised; 'raw' the paper's "
        "commands [speed m/s, heading change rad] as they are")
    message_dim: int = Field(32, gt=0, description="d_m, the broadcast message m_i")
    comm_dim: int = Field(64, gt=0, description="interaction token z_ij and aggregate m_bar_i")
    comm_hidden: int = Field(128, gt=0, description="hidden width of M, I and alpha")
    pair_geometry: bool = Field(True, description="messages carry the raw observation and I, alpha see "
                                "the pair's frame-invariant geometry (communication.pair_geometry)")
    message_pose: bool = Field(False, description="beyond the paper: a message also carries the sender's pose "
                               "in a frame all agents share (position, heading, velocity), and I, alpha see the "
                               "pair's exact relative geometry from the two poses (needs pair_geometry)")
    relay_neighbours: bool = Field(False, description="beyond the paper: I and alpha also see where the sender's "
                                   "nearest neighbour is relative to the receiver (from the sender's observation "
                                   "and the two poses; communication.relay_geometry; needs message_pose)")
    neighbour_match: bool = Field(False, description="beyond the paper: I and alpha also see how far the sender "
                                  "is from the neighbour the receiver observes (is it the agent I see?), so a "
                                  "silent observed neighbour, e.g. a non-cooperative one, is told apart from a "
                                  "talking one; communication.match_geometry; needs message_pose")
    field_hidden: int = Field(256, gt=0, description="hidden width of the velocity field u")
    field_layers: int = Field(3, ge=1, description="residual blocks of the velocity field")
    tau_embed_dim: int = Field(32, gt=0, description="sinusoidal embedding of tau (even)")
    teacher_dim: int = Field(64, gt=0, description="transformer width of the teacher T")
    teacher_layers: int = Field(2, ge=1)
    teacher_heads: int = Field(4, ge=1)
    decoder_hidden: int = Field(128, gt=0, description="hidden width of the decoder D")

    @model_validator(mode="after")
    def _pose_needs_pair_geometry(self) -> "ModelConfig":
        if self.message_pose and not self.pair_geometry:
            raise ValueError("message_pose needs pair_geometry: the pose travels beside the raw observation")
        if self.relay_neighbours and not self.message_pose:
            raise ValueError("relay_neighbours needs message_pose: the sender's neighbour is placed through the poses")
        if self.neighbour_match and not self.message_pose:
            raise ValueError("neighbour_match needs message_pose: the sender is placed through the poses")
        return self

    @property
    def input_dim(self) -> int:
        """Numbers an agent's policy reads each step: the 8 observed, and its shared-frame pose
        (5) with ``message_pose``."""
        return self.obs_dim + (5 if self.message_pose else 0)


class InferenceConfig(BaseModel):
    """Receding-horizon inference of Section III-E."""

    model_config = ConfigDict(extra="forbid")

    euler_steps: int = Field(10, ge=1, description="S: Euler steps from noise; warm start alpha = 1 - 1/S")
    guidance_weight: float = Field(
        1.0, description="w in u = (1-w) u_uncond + w u_cond (0 independent, 1 conditioned, >1 extrapolated)"
    )
    noise_scale: float = Field(
        1.0, ge=0.0, description="standard deviation of the starting noise (sampling temperature: 1 = the "
        "training distribution, < 1 samples nearer the field's mode, 0 = deterministic)"
    )
    shield: ShieldConfig | None = Field(
        None, description="local safety filter on the executed command (commgen_swarm.shield; beyond the "
        "paper); None: the policy's command as is"
    )
    warm_start: bool = Field(
        True, description="later decisions start from the previous plan (Eqs. 17-18, one field evaluation); "
        "False: every decision integrates S Euler steps from fresh noise (S evaluations; a diagnostic, not "
        "the paper's scheme)"
    )
    warm_start_tau: float | None = Field(
        None, ge=0.0, lt=1.0, description="the tau the warm-started plan is corrupted to and refined from "
        "(None: the paper's alpha = 1 - 1/S; smaller commits less to the previous plan; beyond the paper)"
    )
    rereference_plans: bool = Field(
        False, description="warm start: re-express the shifted plan's headings in the current ego frame, "
        "psi'_k = phi_now + (psi_(k+1) - psi_1) (the plan space measures headings from the goal direction at "
        "planning time; beyond the paper, whose shift has no frame)"
    )
    message_hold: int = Field(
        0, ge=0, description="a peer's last message stands in for it for up to this many steps when no newer "
        "one arrives (0: the paper, only this step's messages; beyond the paper)"
    )
    held_pose_dt: float = Field(
        0.0, ge=0.0, description="message_pose with message_hold: a held message's position is moved on by its "
        "velocity x its age in steps x this many seconds (constant velocity; 0: kept as it was sent; beyond the paper)"
    )
    refine_without_messages: bool = Field(
        True, description="no message received: refine the warm-started plan with the unconditioned field "
        "(False: execute the shifted plan as is)"
    )
    ignore_arrived: float | None = Field(
        None, ge=0.0, description="a receiver leaves out the message of a sender whose own observation in it "
        "puts it within this distance of its goal (the task's arrival radius, 0.2 m: an agent that has arrived; "
        "needs pair_geometry, whose messages carry the sender's observation; None: every message counts, the "
        "paper; beyond the paper)"
    )
