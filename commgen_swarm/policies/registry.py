"""The one list of policy names, and what each policy is: where it runs and what it needs.

Every other list of names reads this one: the harness's :func:`~commgen_swarm.policies.make_policy`
and ``eval --policy``, the scenario schema, the runtime's run spec, and the world process's
privileged / communicating sets. Light on purpose (no imports beyond the standard library), so
the runtime's processes read it without loading any policy.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyInfo:
    name: str
    description: str
    harness: bool        # the batched harness builds it (make_policy, eval --policy)
    runtime: bool        # an agent process of the runtime can run it
    scenario: bool       # a scenario file may name it
    privileged: bool     # it needs the world's privileged state (the experts, ORCA)
    communicates: bool   # it publishes a radio message every tick


POLICIES = (
    PolicyInfo("commgen", "the learned communication-conditioned flow-matching policy",
               harness=True, runtime=True, scenario=True, privileged=False, communicates=True),
    PolicyInfo("cadrl", "SA-CADRL, the privileged expert", True, True, True, privileged=True, communicates=False),
    PolicyInfo("ga3c", "GA3C-CADRL, a privileged expert run in NumPy", True, True, True,
               privileged=True, communicates=False),
    PolicyInfo("orca", "ORCA, the classical baseline (sees the world state)", True, True, True,
               privileged=True, communicates=False),
    PolicyInfo("noncooperative", "straight to the goal at preferred speed", True, True, True,
               privileged=False, communicates=False),
    PolicyInfo("bc", "a behavioural-cloning baseline of training/baselines.py (needs a checkpoint)",
               harness=True, runtime=False, scenario=False, privileged=False, communicates=False),
    PolicyInfo("echo", "test policy: non-cooperative motion plus a radio message naming its sender and tick",
               harness=False, runtime=True, scenario=False, privileged=False, communicates=True),
)

HARNESS_POLICIES = tuple(p.name for p in POLICIES if p.harness)
RUNTIME_POLICIES = tuple(p.name for p in POLICIES if p.runtime)
SCENARIO_POLICIES = tuple(p.name for p in POLICIES if p.scenario)
PRIVILEGED_POLICIES = tuple(p.name for p in POLICIES if p.privileged)
COMMUNICATING_POLICIES = tuple(p.name for p in POLICIES if p.communicates)
