"""Runtime and network sections of a scenario file (owned by the swarm runtime).

Both are optional in a scenario; the batched simulator ignores them.

What "loss p" means, end to end
-------------------------------
Every radio message that agent ``j`` publishes for tick ``t`` is a separate UDP datagram to each
receiver ``i`` on the router -> receiver leg (batching is off on the radio plane). The relay drops
that datagram with the loss model of the receiver's link, so with the Bernoulli model **each
(message, receiver) pair is lost independently with probability ``loss``**: agent ``i`` hears
agent ``j``'s tick-``t`` message with probability ``1 - loss``. The sender -> router leg is
lossless unless ``uplink_loss`` is set (then a message dropped there is lost for every receiver,
and the per-receiver loss compounds to ``1 - (1 - uplink_loss) (1 - loss)``). A message that
arrives after the receiver's comm window for its tick closed is discarded and counted as late; it
is never mixed into a later tick.

The Gilbert-Elliott model is a two-state chain per receiver link, stepped once per data datagram:
in the *bad* state every datagram is lost, in the *good* state none; ``burst_length`` is the mean
run of bad datagrams, and the switching rates are chosen so that the stationary loss equals
``loss``. Blackouts (the paper's dropout experiment) remove *every* radio message of a fraction
``blackout`` of ticks (drawn once per run from ``blackout_seed``), on top of the loss model.
Datagrams smaller than ``exempt_below_bytes`` (Zenoh's handshake and keep-alive frames) and all
traffic before the world's first tick are never dropped: see ``../shared/DESIGN.md``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class NetworkSection(BaseModel):
    """How agent-to-agent radio messages are degraded by the user-space UDP relay."""

    model_config = ConfigDict(extra="forbid")

    loss: float = Field(
        0.0, ge=0.0, le=1.0,
        description="per-receiver message loss probability (see the module docstring)",
    )
    model: Literal["bernoulli", "gilbert_elliott"] = Field(
        "bernoulli", description="loss model of each receiver link: independent or bursty",
    )
    burst_length: float = Field(
        4.0, ge=1.0,
        description="gilbert_elliott: mean number of consecutive datagrams lost in a burst",
    )
    uplink_loss: float = Field(
        0.0, ge=0.0, le=1.0,
        description="extra loss on the sender -> router leg (lost for every receiver at once)",
    )
    latency_ms: float = Field(
        0.0, ge=0.0, le=5000.0, description="one-way delay added to every radio datagram (ms)",
    )
    jitter_ms: float = Field(
        0.0, ge=0.0, le=5000.0,
        description="std of a Gaussian delay added on top of latency_ms, truncated at 0; "
        "order is preserved on each link",
    )
    blackout: float = Field(
        0.0, ge=0.0, le=1.0,
        description="fraction d of ticks during which no radio message is delivered",
    )
    blackout_seed: int = Field(0, description="seed of the blackout tick schedule")
    exempt_below_bytes: int = Field(
        100, ge=0, le=65535,
        description="datagrams shorter than this (handshake, keep-alive) are never dropped",
    )
    comm_window_ms: float = Field(
        40.0, gt=0.0, le=10000.0,
        description="how long an agent waits for its peers' messages of a tick (ms, wall clock)",
    )
    seed: int | None = Field(
        None, description="seed of the relay's loss draws (default: derived from the scenario seed)",
    )


class RuntimeSection(BaseModel):
    """How the multi-process runtime ticks."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["lockstep", "realtime"] = Field(
        "lockstep",
        description="lockstep: the world waits for every live agent's action (with a deadline); "
        "realtime: sim time tracks wall time times `speed`",
    )
    speed: float = Field(
        1.0, gt=0.0, le=100.0,
        description="realtime: sim seconds per wall second (tick period = dt / speed)",
    )
    action_deadline_s: float = Field(
        5.0, gt=0.0, le=600.0,
        description="lockstep: longest wait for an action before the last command is held",
    )
    max_steps: int | None = Field(
        None, gt=0, description="stop after this many ticks (default: the simulator's time-out)",
    )
    startup_timeout_s: float = Field(
        60.0, gt=0.0, description="how long the world waits for every agent to come up",
    )
    settle_s: float = Field(
        0.3, ge=0.0, le=30.0,
        description="pause after every agent is up, so subscriptions reach the router",
    )


POLICY_NAMES = ("cadrl", "noncooperative", "orca", "commgen", "echo")
"""Agent policies the runtime can run (``echo`` is a test policy: non-cooperative motion plus a
radio message that names its sender and tick)."""


class RunSpec(BaseModel):
    """Everything one run's processes need, resolved from a scenario (JSON-serialisable, so a
    process started on another host can read it from a file: ``--spec run.json``)."""

    model_config = ConfigDict(extra="forbid")

    run_id: str = Field(description="key namespace of the run: commgen/<run_id>/...")
    start: list[list[float]] = Field(description="[N, 2] start positions (m)")
    goal: list[list[float]] = Field(description="[N, 2] goal positions (m)")
    radius: list[float] = Field(description="[N] radii (m)")
    pref_speed: list[float] = Field(description="[N] preferred speeds (m/s)")
    heading: list[float] = Field(description="[N] initial headings (rad)")
    dt: float = Field(0.1, gt=0, description="simulator time step (s)")
    goal_tolerance: float = Field(0.2, ge=0, description="arrival distance (m)")
    timeout_ratio: float = Field(8.0, gt=0, description="time-out as a multiple of the straight-line time")
    limits: dict = Field(default_factory=dict, description="AgentLimits fields")
    policies: list[str] = Field(description="[N] policy name of each agent")
    checkpoint: str | None = Field(None, description="commgen checkpoint folder")
    policy_options: dict = Field(default_factory=dict, description="SwarmPolicy.from_pretrained overrides, e.g. guidance_weight")
    seed: int = Field(0, description="run seed (message noise, loss draws)")
    network: NetworkSection = Field(default_factory=NetworkSection, description="radio degradation")
    runtime: RuntimeSection = Field(default_factory=RuntimeSection, description="tick protocol")
    sensing_connect: list[str] = Field(default_factory=list, description="router endpoints of the sensing plane")
    radio_connect: list[list[str]] = Field(default_factory=list, description="[N] radio endpoints (relay ports) per agent")
    out_dir: str = Field(".", description="folder for outcome.json, trajectory.npz and logs")
    expect_recorder: bool = Field(False, description="the world waits for a recorder before tick 0")

    @property
    def n(self) -> int:
        return len(self.policies)

    @model_validator(mode="after")
    def _consistent(self) -> "RunSpec":
        n = len(self.policies)
        for name in ("start", "goal", "radius", "pref_speed", "heading"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries, policies {n}")
        bad = sorted(set(self.policies) - set(POLICY_NAMES))
        if bad:
            raise ValueError(f"unknown policies {bad}; choose from {POLICY_NAMES}")
        if "commgen" in self.policies and not self.checkpoint:
            raise ValueError("commgen agents need a checkpoint")
        if self.radio_connect and len(self.radio_connect) != n:
            raise ValueError(f"radio_connect must list {n} agents, got {len(self.radio_connect)}")
        return self

    def cases(self):
        """B=1 :class:`~commgen_swarm.simulator.Cases`."""
        from commgen_swarm.simulator import Cases

        return Cases(self.start, self.goal, self.radius, self.pref_speed, self.heading)

    def sim_config(self):
        from commgen_swarm.agent_model import AgentLimits
        from commgen_swarm.simulator import SimConfig

        return SimConfig(self.dt, self.goal_tolerance, self.timeout_ratio, AgentLimits(**self.limits))

    @classmethod
    def from_parts(cls, cases, sim_config, policies, **kw) -> "RunSpec":
        """From a B=1 Cases and a SimConfig (e.g. a scenario's ``build_cases()`` and
        ``sim_config()``)."""
        c = cases.select(0) if cases.batch_size == 1 else None
        if c is None:
            raise ValueError(f"a run needs one episode, got a batch of {cases.batch_size}")
        return cls(
            start=cases.start[0].tolist(), goal=cases.goal[0].tolist(),
            radius=cases.radius[0].tolist(), pref_speed=cases.pref_speed[0].tolist(),
            heading=cases.heading[0].tolist(), dt=sim_config.dt,
            goal_tolerance=sim_config.goal_tolerance, timeout_ratio=sim_config.timeout_ratio,
            limits=sim_config.limits.model_dump(), policies=list(policies), **kw,
        )
