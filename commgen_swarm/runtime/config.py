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
is never mixed into a later tick. The relay itself drops a message it would forward after the
message's lifetime (``lifetime_ms``; by default the comm window plus 25 ms, counted from its tick's
start as the relay saw it): only a receiver whose observation came over 25 ms late could still use
it (its window opens when its observation arrives). Such a message is counted
``expired``, apart from the loss model's drops; with CPU to spare it does not happen, and on an
oversubscribed machine it sheds load that would only have been read and thrown away.

The Gilbert-Elliott model is a two-state chain per receiver link, stepped once per data datagram:
in the *bad* state every datagram is lost, in the *good* state none; ``burst_length`` is the mean
run of bad datagrams, and the switching rates are chosen so that the stationary loss equals
``loss``.

Blackouts (the paper's dropout experiment) remove *every* radio message of exactly
``round(blackout * T)`` ticks, on top of the loss model, where ``T`` is the episode's time-limit
horizon (:func:`episode_horizon`); which ticks is drawn once per run from ``blackout_seed``
(:func:`blackout_schedule`) -- the same definition and the same draws as the batched simulator's
mask model (``CommgenPolicy(dropout=d, seed=blackout_seed)``, first episode). The relay decides by
the tick carried in each message (its trailer, see :mod:`commgen_swarm.runtime.wire`), never by the last
tick it saw, so a message is blacked out exactly when its own tick is.

Radio range (``radio_range_m``, off by default): a message is delivered only to receivers whose
centre is within that distance of the sender's at the message's tick (the world's state of that
tick; the relay and the world use the same :func:`in_radio_range`). Out-of-range messages are not
losses: they are counted apart (``out_of_range``) and not expected, so the delivered fraction over
in-range messages still reads ``1 - loss``. For scale, each receiver subscribes only to the peers
within :func:`radio_listen_range` (the world lists them in each observation), so the radio router
fans a message out to nearby agents only, not to all N - 1; the relay then applies the exact range.

Radio datagrams are recognised by their trailer; other datagrams smaller than
``exempt_below_bytes`` (Zenoh's handshake and keep-alive frames) and all traffic before the
world's first tick are never dropped: see docs/RUNTIME.md.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from commgen_swarm.episode import blackout_steps, episode_horizon
from commgen_swarm.policies.registry import RUNTIME_POLICIES as POLICY_NAMES


MAX_POSITION_M = 1e6  # a run's start and goal positions stay within this (finite, and the horizon finite)
STARTED_FILE = "started"  # the world writes it in the run folder once every process is up
LIFETIME_GRACE_MS = 25.0  # default radio message lifetime: the comm window plus this (50 was measured worse)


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
    coalesce_ms: float = Field(
        0.0, ge=0.0, le=1000.0,
        description="the relay delivers each receiver's datagrams in bursts: 0 sends a receiver's "
        "datagrams of one receive round back to back (no added delay); > 0 also holds the first of "
        "a burst up to this long (fewer wake-ups per datagram, up to this much added latency: a "
        "lone datagram waits it out)",
    )
    blackout: float = Field(
        0.0, ge=0.0, le=1.0,
        description="fraction d of ticks during which no radio message is delivered",
    )
    blackout_seed: int = Field(0, description="seed of the blackout tick schedule")
    radio_range_m: float | None = Field(
        None, gt=0.0,
        description="deliver a message only to receivers within this distance of its sender "
        "(centre to centre, at the message's tick); None: unlimited range",
    )
    radio_dtype: Literal["f4", "f2"] = Field(
        "f4", description="number format of radio messages on the wire: float32 or float16",
    )
    exempt_below_bytes: int = Field(
        100, ge=0, le=65535,
        description="datagrams shorter than this (handshake, keep-alive) are never dropped",
    )
    comm_window_ms: float = Field(
        60.0, gt=0.0, le=10000.0,
        description="realtime: how long an agent waits for its peers' messages of a tick (ms, wall "
        "clock, from its observation's arrival; never so long that the host's agents could not "
        "all decide before the tick's deadline); lockstep counts the window in messages (every "
        "peer's message or the relay's tombstone of it) and ignores this. 60 ms since 2026-12-22 "
        "(40 before): observations reach 64 agents on 2 cores over ~22 ms, so a 40 ms window "
        "closed before the last senders' messages came (docs/RUNTIME_COST.md)",
    )
    lifetime_ms: float | None = Field(
        None, gt=0.0, le=600000.0,
        description="realtime: the relay drops a radio message (counted `expired`) once this long has passed "
        "since its tick began, as the relay saw the world's state of that tick; None: "
        "comm_window_ms + 25 ms. Only a receiver whose observation came over 25 ms after that "
        "could still take such a message; dropping it at the relay spares every receiver reading it",
    )
    seed: int | None = Field(
        None, description="seed of the relay's loss draws (default: derived from the scenario seed)",
    )

    def lifetime_s(self) -> float:
        """How long a radio message lives at the relay (seconds, from its tick's start)."""
        return (self.lifetime_ms if self.lifetime_ms is not None else self.comm_window_ms + LIFETIME_GRACE_MS) * 1e-3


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
    agent_nice: int = Field(
        10, ge=0, le=19,
        description="agent processes run this many nice steps below the launcher (the world, the "
        "sensing router and the recorder, which serve them all, run at its priority)",
    )
    agent_io_nice: int = Field(
        3, ge=0, le=19,
        description="an agent's network threads (Zenoh's, its callback thread) run this many nice "
        "steps below its main thread, which decides and acts",
    )
    radio_nice: int = Field(
        11, ge=0, le=19,
        description="realtime: once every process is up, the radio plane (relay and radio router) runs "
        "this many nice steps below the launcher, below the agents' deciding threads (lockstep, which "
        "waits for every message, keeps it at the launcher's priority): when the CPUs are "
        "oversubscribed the emulated radio loses capacity (messages come late or not at all) before "
        "the agents lose the time to act",
    )
    stall_grace: bool = Field(
        True,
        description="realtime: a host stall the world sees while collecting a tick's actions (its "
        "timed wait returned over 3 ms late: a VM pause) moves that tick's deadline by as much, up "
        "to 0.3 of the period, instead of counting the agents, frozen as well, late; the outcome "
        "reports stall_ticks, stall_grace_s and late_without_grace (what the unmoved deadlines "
        "would have added to late_actions)",
    )
    radio_idle: bool = Field(
        True,
        description="realtime: once every process is up, the radio plane also moves to Linux's SCHED_IDLE "
        "class (where it exists): it runs only on CPU time the world and the agents leave, instead "
        "of a share weighted by radio_nice. Measured at 64 agents all-to-all on 2 cores: fewer late "
        "actions and a higher delivered fraction (benchmarks/runtime_scale.py, README)",
    )
    settle_s: float = Field(
        0.3, ge=0.0, le=30.0,
        description="pause after every agent is up, so subscriptions reach the router",
    )
    low_latency: bool = Field(
        True,
        description="the sensing plane (observations, actions, state) uses Zenoh's low-latency "
        "transport when every message of the run fits it (up to ~240 agents; larger runs use the "
        "usual transport): a put is written by its own thread, not handed to a tx thread",
    )
    radio_poll_ms: float | None = Field(
        None, gt=0.0, le=50.0,
        description="how an agent receives radio messages: None, a Python callback per message on "
        "Zenoh's receive thread; a number, Zenoh keeps them in a bounded ring (no Python per "
        "message on its threads) that the agent's deciding thread reads every radio_poll_ms while "
        "its comm window is open (docs/RUNTIME_COST.md)",
    )
    radio_bundle_ms: float | None = Field(
        None, gt=0.0, le=50.0,
        description="None: every radio message reaches each receiver as its own Zenoh sample, and the "
        "relay's loss model drops datagrams. A number: a hub in the relay process hears every message, "
        "decides each (message, receiver) pair with the same loss model, and sends each receiver the "
        "messages it kept as one sample (radio_in/<i>) every radio_bundle_ms, so an agent pays "
        "Zenoh's per-sample cost a few times a tick instead of once per peer (one host only; "
        "docs/RUNTIME_COST.md)",
    )


def blackout_schedule(seed: int, fraction: float, horizon: int) -> frozenset[int]:
    """The runtime's blackout ticks: :func:`blackout_steps` with the generator
    ``CommgenPolicy(dropout=fraction, seed=seed)`` uses for its first episode (B=1), so the
    runtime and the batched mask model black out the very same ticks."""
    if fraction <= 0.0 or horizon <= 0:
        return frozenset()
    rng = np.random.default_rng([int(seed), 0])
    return frozenset(int(t) for t in blackout_steps(rng, fraction, horizon))


def in_radio_range(positions, range_m: float | None) -> np.ndarray:
    """[N, N] bool: i hears j (``[i, j]``) when their centres are within ``range_m`` (all True
    when ``range_m`` is None). The world and the relay both call this on the same state."""
    p = np.asarray(positions, dtype=np.float64)
    n = p.shape[0]
    if range_m is None:
        return np.ones((n, n), dtype=bool)
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1)
    return d2 <= float(range_m) ** 2


def radio_listen_range(range_m: float, max_speed: float, dt: float) -> float:
    """How far a receiver *subscribes*, when a radio range is set: the range plus ten ticks of the
    fastest closing speed (2 x 5 ticks x v_max x dt), so a peer's subscription is in place
    before it comes into range (subscriptions are Zenoh declarations and take a moment)."""
    return float(range_m) + 10.0 * float(max_speed) * float(dt)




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
    telemetry_plans: bool = Field(
        True, description="agents send each tick's telemetry (their action plan, which the recorder draws, and "
        "what they heard) on its own key; off (the launcher's choice for a run that records nothing, "
        "where only the world reads it) an acting agent sends the plan-less report inside its action "
        "instead: one message per agent-tick, not two")
    security: bool = Field(
        True, description="per-run credentials and role-based access control on both routers "
        "(docs/SECURITY.md); False only for a debugging session (launch --insecure)")
    credentials_dir: str | None = Field(
        None, description="the run's credentials folder (written by the launcher when security is on)")
    zenoh_config: str | None = Field(
        None, description="a Zenoh JSON5 config file every router and session of the run starts from "
        "(the runtime's own settings override it: see docs/SECURITY.md)")
    tls: dict[str, str] | None = Field(
        None, description="this host's TLS files for a run across hosts: {ca, cert, key} paths "
        "(commgen_swarm.runtime.tls); None on one host")
    agent_hosts: list[int] = Field(
        default_factory=list, description="[N] where each agent runs: -1 the launching host, k "
        "remote host k (a `join`); empty: every agent on the launching host")
    host_names: list[str] = Field(
        default_factory=list, description="names of the remote hosts, by index (their join files "
        "are host<k>.json)")

    @property
    def n(self) -> int:
        return len(self.policies)

    def horizon(self) -> int:
        """T of :func:`episode_horizon` for this run's case (what the blackout schedule spans)."""
        return episode_horizon(self.start, self.goal, self.pref_speed, self.goal_tolerance,
                               self.timeout_ratio, self.dt)

    def session_kwargs(self, name: str, radio_agent: int | None = None) -> dict:
        """The :func:`~commgen_swarm.runtime.zenoh_config.session_config` keywords of process ``name``
        (world, agent<i>, recorder, relay, operator): the sensing router, or with ``radio_agent``
        agent i's radio endpoint (its relay port); the run's Zenoh config file; the process's
        credential (security on)."""
        connect = self.radio_connect[radio_agent] if (radio_agent is not None and self.radio_connect) \
            else self.sensing_connect
        return {"connect": list(connect), "config_file": self.zenoh_config, "credential": self.credential(name),
                "tls": self.tls}

    def host_of(self, i: int) -> int:
        """Where agent ``i`` runs: -1 the launching host, k remote host k."""
        return self.agent_hosts[i] if self.agent_hosts else -1

    def agents_on(self, host: int) -> list[int]:
        """The agents that run on ``host`` (-1: the launching host)."""
        return [i for i in range(self.n) if self.host_of(i) == host]

    def remote_hosts(self) -> int:
        """How many remote hosts join this run."""
        return max(self.agent_hosts, default=-1) + 1

    def credential(self, name: str) -> tuple[str, str] | None:
        """(user, password) of process ``name`` from the run's credentials folder (None when the
        run's security is off)."""
        if not self.security or self.credentials_dir is None:
            return None
        from commgen_swarm.runtime.security import load_credential

        return load_credential(self.credentials_dir, name)

    def max_tick(self) -> int:
        """The last tick a state of this run can carry: the world stops after ``runtime.max_steps``
        or the simulator's time-out horizon (+1: the final state's tick)."""
        from commgen_swarm.simulator import Simulator

        steps = self.runtime.max_steps or Simulator(self.cases(), self.sim_config()).max_steps()
        return int(steps) + 1

    def sensing_low_latency(self) -> bool:
        """Whether this run's sensing sessions ask for Zenoh's low-latency transport: asked for
        (``runtime.low_latency``) and every message fits (the largest for N agents,
        :func:`commgen_swarm.runtime.wire.sensing_payload_bound`, below
        :data:`~commgen_swarm.runtime.zenoh_config.LOW_LATENCY_MAX_BYTES`, the transport does not fragment)."""
        from commgen_swarm.runtime.wire import sensing_payload_bound
        from commgen_swarm.runtime.zenoh_config import LOW_LATENCY_MAX_BYTES

        return self.runtime.low_latency and sensing_payload_bound(self.n) <= LOW_LATENCY_MAX_BYTES

    def blackout_ticks(self, network: "NetworkSection | None" = None) -> frozenset[int]:
        """This run's blackout ticks under ``network`` (default: the run's own settings)."""
        net = network or self.network
        return blackout_schedule(net.blackout_seed, net.blackout, self.horizon())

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
        if self.agent_hosts and (len(self.agent_hosts) != n or min(self.agent_hosts) < -1):
            raise ValueError(f"agent_hosts must list {n} host indices >= -1, got {self.agent_hosts}")
        if self.runtime.radio_bundle_ms is not None and self.remote_hosts():
            raise ValueError("runtime.radio_bundle_ms runs on one host: its hub hears every agent's "
                             "messages on the launching host's radio router (drop it, or the other hosts)")
        if self.radio_connect and len(self.radio_connect) != n:
            raise ValueError(f"radio_connect must list {n} agents, got {len(self.radio_connect)}")
        for name in ("start", "goal"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (n, 2) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > MAX_POSITION_M):
                raise ValueError(f"{name} must be [N, 2] finite positions within {MAX_POSITION_M:g} m")
        for name in ("radius", "pref_speed"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise ValueError(f"{name} must be finite and positive")
        if not np.all(np.isfinite(np.asarray(self.heading, dtype=np.float64))):
            raise ValueError("heading must be finite")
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
