"""Scenario files: what to simulate, who runs which policy, and how the runtime and radio behave.

A scenario is a YAML file validated by :class:`Scenario` (pydantic v2, unknown keys rejected).
Either list the agents explicitly::

    name: two-agent-swap
    agents:
      - {start: [-3, 0], goal: [3, 0], radius: 0.5, pref_speed: 1.0}
      - {start: [3, 0], goal: [-3, 0], radius: 0.5, pref_speed: 1.0, policy: noncooperative}

or name a generator (see :mod:`commgen_swarm.generators`)::

    name: random-8
    generator: {name: random, num_agents: 8}
    policy: commgen
    policy_overrides: {6: noncooperative, 7: noncooperative}

``commgen-swarm schema`` prints the JSON schema; ``load_scenario`` turns any mistake into a
:class:`ScenarioError` whose message names the field and how to fix it.
"""

from __future__ import annotations

import math
import os
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from commgen_swarm.agent_model import AgentLimits
from commgen_swarm.generators import generate
from commgen_swarm.policies.registry import SCENARIO_POLICIES as POLICY_NAMES
from commgen_swarm.resources import scenario_file
from commgen_swarm.runtime.config import NetworkSection, RuntimeSection
from commgen_swarm.shield import ShieldConfig, shield_setting
from commgen_swarm.simulator import Cases, SimConfig

PolicyName = Literal[POLICY_NAMES]
DEFAULT_CHECKPOINT = "checkpoints/commgen-default"


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message says which field and how to fix it."""


MAX_COORDINATE_M = 1e6  # positions beyond this are a typo or an attack, never a scene (and overflow the horizon)
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Point = tuple[Coordinate, Coordinate]


class AgentSpec(BaseModel):
    """One explicitly placed agent."""

    model_config = ConfigDict(extra="forbid")

    start: Point = Field(description="start position [x, y] in m")
    goal: Point = Field(description="goal position [x, y] in m")
    radius: float = Field(0.5, gt=0.0, le=5.0, description="disc radius in m")
    pref_speed: float = Field(1.0, gt=0.0, le=10.0, description="preferred (= maximum) speed in m/s")
    heading: float | None = Field(None, allow_inf_nan=False,
                                  description="initial heading in rad; default: facing the goal")
    policy: PolicyName | None = Field(None, description="policy of this agent; default: the scenario's `policy`")


class GeneratorSpec(BaseModel):
    """A seeded case generator."""

    model_config = ConfigDict(extra="forbid")

    name: Literal["random", "circle", "pair_swap", "diagonal_swap"] = Field(
        description="random (reference distribution), circle (antipodal swap), pair_swap, diagonal_swap"
    )
    num_agents: int = Field(4, ge=1, le=256, description="number of agents")
    params: dict[str, Any] = Field(default_factory=dict, description="extra generator arguments")

    @model_validator(mode="after")
    def _fixed_sizes(self) -> "GeneratorSpec":
        fixed = {"pair_swap": 2, "diagonal_swap": 4}
        if self.name in fixed and self.num_agents != fixed[self.name]:
            raise ValueError(f"generator {self.name} has exactly {fixed[self.name]} agents; set num_agents: {fixed[self.name]}")
        return self


class Scenario(BaseModel):
    """A scenario file."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("scenario", description="short name, used in run ids and reports")
    description: str = Field("", description="free text")
    seed: int = Field(0, ge=0, description="seed of the generator and of the policies' noise")
    episodes: int = Field(1, ge=1, description="episodes for `eval` (seeds seed, seed+1, ...)")
    dt: float = Field(0.1, gt=0.0, le=1.0, description="control step in s")
    goal_tolerance: float = Field(0.2, ge=0.0, description="arrival distance in m")
    timeout_ratio: float = Field(8.0, gt=0.0, description="time-out = ratio x straight-line time")
    limits: AgentLimits = Field(default_factory=AgentLimits, description="command limits of the agent model")
    agents: list[AgentSpec] | None = Field(None, description="explicit agents (or use `generator`)")
    generator: GeneratorSpec | None = Field(None, description="case generator (or use `agents`)")
    policy: PolicyName = Field("commgen", description=f"default policy: one of {', '.join(POLICY_NAMES)}")
    policy_overrides: dict[int, PolicyName] = Field(
        default_factory=dict, description="agent index -> policy, e.g. {6: noncooperative}"
    )
    checkpoint: str = Field(DEFAULT_CHECKPOINT, description="commgen checkpoint folder (a path, or a shipped one: checkpoints/commgen-default)")
    guidance_weight: float | None = Field(
        None, description="commgen guidance w (0 independent, 1 conditioned, >1 extrapolated); default: the checkpoint's")
    shield: bool | ShieldConfig = Field(
        False, description="commgen: the local safety filter (not learned, beyond the paper) on the network's "
        "commands: true (defaults), its settings, or false (default: the network alone)")
    ignore_arrived: float | None = Field(
        None, ge=0.0, description="commgen: the network leaves out the messages of senders within this distance "
        "of their goal (arrived; the filter's `messages` option still sees them; 0.2: the task's arrival "
        "radius); default: the checkpoint's (beyond the paper)")
    network: NetworkSection = Field(default_factory=NetworkSection, description="radio degradation (runtime)")
    runtime: RuntimeSection = Field(default_factory=RuntimeSection, description="tick protocol (runtime)")

    @model_validator(mode="after")
    def _one_source(self) -> "Scenario":
        if (self.agents is None) == (self.generator is None):
            raise ValueError("give exactly one of `agents` (explicit list) or `generator`")
        if self.agents is not None and len(self.agents) == 0:
            raise ValueError("`agents` is empty: list at least one agent")
        n = self.num_agents
        bad = [i for i in self.policy_overrides if not 0 <= i < n]
        if bad:
            raise ValueError(f"policy_overrides names agents {bad}, but agents are numbered 0..{n - 1}")
        return self

    @field_validator("dt")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    # ------------------------------------------------------------------ derived
    def commgen_options(self) -> dict:
        """SwarmPolicy.from_pretrained overrides this scenario sets (JSON-ready)."""
        options: dict[str, Any] = {}
        if self.guidance_weight is not None:
            options["guidance_weight"] = self.guidance_weight
        shield = shield_setting(self.shield)
        options["shield"] = False if shield is None else shield.model_dump(mode="json")
        if self.ignore_arrived is not None:
            options["ignore_arrived"] = self.ignore_arrived
        return options

    @property
    def num_agents(self) -> int:
        return len(self.agents) if self.agents is not None else self.generator.num_agents

    def policy_names(self) -> list[str]:
        """Policy of every agent, [N]."""
        names = [self.policy] * self.num_agents
        if self.agents is not None:
            names = [a.policy or self.policy for a in self.agents]
        for i, p in self.policy_overrides.items():
            names[i] = p
        return names

    def sim_config(self) -> SimConfig:
        return SimConfig(self.dt, self.goal_tolerance, self.timeout_ratio, self.limits)

    def build_cases(self, seed: int | None = None, episodes: int = 1) -> Cases:
        """Cases [episodes, N, ...]. Explicit agents repeat; generators draw episode e of seed."""
        seed = self.seed if seed is None else seed
        if self.agents is not None:
            one = Cases(
                np.array([a.start for a in self.agents]), np.array([a.goal for a in self.agents]),
                np.array([a.radius for a in self.agents]), np.array([a.pref_speed for a in self.agents]),
                _headings(self.agents),
            )
            return Cases.concatenate([one] * episodes)
        g = self.generator
        try:
            return generate(g.name, g.num_agents, episodes, seed, **g.params)
        except TypeError as exc:
            raise ScenarioError(f"generator.params: {exc}; see commgen_swarm.generators.{g.name}") from None


def _headings(agents: list[AgentSpec]) -> np.ndarray:
    out = []
    for a in agents:
        if a.heading is None:
            out.append(math.atan2(a.goal[1] - a.start[1], a.goal[0] - a.start[0]))
        else:
            out.append(a.heading)
    return np.array(out)


def _describe(error: dict, model: type[BaseModel]) -> str:
    loc = ".".join(str(p) for p in error["loc"])
    msg = error["msg"]
    got = error.get("input")
    hint = ""
    if error["type"] == "extra_forbidden":
        hint = " (unknown key: remove it or check its spelling; `commgen-swarm schema` lists the keys)"
    elif error["type"] == "literal_error":
        hint = ""
    else:
        field = _field_description(model, error["loc"])
        if field:
            hint = f" ({field})"
    shown = "" if error["type"] in ("missing", "extra_forbidden") or isinstance(got, dict) else f"; got {got!r}"
    where = f"field `{loc}`" if loc else "the file"
    return f"{where}: {msg}{shown}{hint}"


def _field_description(model: type[BaseModel], loc) -> str:
    current: Any = model
    desc = ""
    for part in loc:
        if isinstance(part, int) or current is None or not hasattr(current, "model_fields"):
            continue
        info = current.model_fields.get(str(part))
        if info is None:
            return desc
        desc = info.description or ""
        ann = info.annotation
        current = next((a for a in getattr(ann, "__args__", (ann,)) if hasattr(a, "model_fields")), None)
        if current is None:
            for a in getattr(ann, "__args__", ()):
                for b in getattr(a, "__args__", ()):
                    if hasattr(b, "model_fields"):
                        current = b
    return desc


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a decoded YAML document; raise ScenarioError naming each bad field."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario is a YAML mapping (key: value lines), got {type(data).__name__}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        lines = [f"{source}: invalid scenario ({exc.error_count()} problem(s))"]
        lines += [f"  - {_describe(e, Scenario)}" for e in exc.errors()]
        raise ScenarioError("\n".join(lines)) from None


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario YAML file (a path that does not exist may name a shipped one:
    :func:`commgen_swarm.resources.scenario_file`)."""
    path = scenario_file(path)
    if not path.exists():
        raise ScenarioError(f"{path}: no such scenario file (the shipped ones are in scenarios/)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ScenarioError(f"{path}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    return parse_scenario(data, str(path))
