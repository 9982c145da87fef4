"""The one table of policies: each name, what the policy is, and where its builders live.

Every other place that names policies reads this table: the harness's
:func:`~commgen_swarm.policies.make_policy` and ``eval --policy``, the scenario schema, the
runtime's run spec, the launcher's preloading, the agent process's adapters and the world
process's privileged / communicating sets. Builders are named as ``"module:attribute"`` strings
and imported only when used, so the runtime's processes read this table without loading any
policy (no imports beyond the standard library here). docs/ADDING_A_POLICY.md says how to add a row.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

_ADAPTERS = "commgen_swarm.agents.adapters"


@dataclass(frozen=True)
class PolicyInfo:
    """One policy. ``harness``: ``"module:callable"`` building the batched harness policy
    (:class:`~commgen_swarm.policies.base.Policy`), called with the learned policies' options
    (checkpoint, seed, guidance_weight, ...) when ``options`` is true, else with none; None: not
    in the harness. ``adapter``: ``"module:callable"`` ``(name, index, spec) -> adapter`` of an
    agent process (:mod:`commgen_swarm.agents.adapters`); None: not in the runtime. ``preload``:
    ``"module:callable"`` ``(spec) -> None`` the launcher runs once before it forks the agents
    (weights, heavy imports), or None."""

    name: str
    description: str
    harness: str | None
    adapter: str | None
    scenario: bool       # a scenario file may name it
    privileged: bool     # it needs the world's privileged state (the experts, ORCA)
    communicates: bool   # it publishes a radio message every tick
    options: bool = False
    preload: str | None = None

    @property
    def runtime(self) -> bool:
        """An agent process of the runtime can run it."""
        return self.adapter is not None


POLICIES = (
    PolicyInfo("commgen", "the learned communication-conditioned flow-matching policy",
               harness="commgen_swarm.policies.commgen:CommgenPolicy.from_options",
               adapter=f"{_ADAPTERS}:commgen_adapter", scenario=True, privileged=False, communicates=True,
               options=True, preload=f"{_ADAPTERS}:preload_commgen"),
    PolicyInfo("cadrl", "SA-CADRL, the privileged expert",
               harness="commgen_swarm.policies.cadrl:CADRLPolicy", adapter=f"{_ADAPTERS}:batched_adapter",
               scenario=True, privileged=True, communicates=False, preload=f"{_ADAPTERS}:preload_cadrl"),
    PolicyInfo("ga3c", "GA3C-CADRL, a privileged expert run in NumPy",
               harness="commgen_swarm.policies.ga3c:GA3CPolicy", adapter=f"{_ADAPTERS}:batched_adapter",
               scenario=True, privileged=True, communicates=False, preload=f"{_ADAPTERS}:preload_ga3c"),
    PolicyInfo("orca", "ORCA, the classical baseline (sees the world state)",
               harness="commgen_swarm.policies.orca:ORCAPolicy", adapter=f"{_ADAPTERS}:batched_adapter",
               scenario=True, privileged=True, communicates=False),
    PolicyInfo("noncooperative", "straight to the goal at preferred speed",
               harness="commgen_swarm.policies.noncooperative:NonCooperativePolicy",
               adapter=f"{_ADAPTERS}:noncooperative_adapter", scenario=True, privileged=False, communicates=False),
    PolicyInfo("bc", "a behavioural-cloning baseline of training/baselines.py (needs a checkpoint)",
               harness="commgen_swarm.policies.bc:BCPolicy.from_options", adapter=None,
               scenario=False, privileged=False, communicates=False, options=True),
    PolicyInfo("echo", "test policy: non-cooperative motion plus a radio message naming its sender and tick",
               harness=None, adapter=f"{_ADAPTERS}:echo_adapter", scenario=False, privileged=False,
               communicates=True),
)

BY_NAME = {p.name: p for p in POLICIES}
HARNESS_POLICIES = tuple(p.name for p in POLICIES if p.harness)
RUNTIME_POLICIES = tuple(p.name for p in POLICIES if p.runtime)
SCENARIO_POLICIES = tuple(p.name for p in POLICIES if p.scenario)
PRIVILEGED_POLICIES = tuple(p.name for p in POLICIES if p.privileged)
COMMUNICATING_POLICIES = tuple(p.name for p in POLICIES if p.communicates)


def policy_info(name: str, among: tuple[str, ...] | None = None) -> PolicyInfo:
    """The row of ``name``; a one-line ValueError naming the choices (``among``, default every
    name) for any other."""
    choices = among if among is not None else tuple(BY_NAME)
    if name not in choices:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(choices)}")
    return BY_NAME[name]


def resolve(target: str):
    """``"package.module:Attr.attr"`` -> the object (imported now)."""
    module, _, attribute = target.partition(":")
    obj = importlib.import_module(module)
    for part in attribute.split("."):
        obj = getattr(obj, part)
    return obj
