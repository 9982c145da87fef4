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

from pydantic import BaseModel, ConfigDict, Field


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
