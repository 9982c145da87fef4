"""Runtime and network sections of a scenario file (owned by the swarm runtime).

Both are optional in a scenario; the batched simulator ignores them.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class NetworkSection(BaseModel):
    """How agent-to-agent radio messages are degraded (see docs in the runtime)."""

    model_config = ConfigDict(extra="forbid")

    loss: float = Field(0.0, ge=0.0, le=1.0, description="per-receiver message loss probability")


class RuntimeSection(BaseModel):
    """How the multi-process runtime ticks."""

    model_config = ConfigDict(extra="forbid")

    mode: str = Field("lockstep", pattern="^(lockstep|realtime)$")
