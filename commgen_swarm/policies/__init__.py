"""Policies for the batched harness, by name.

``make_policy(name, **options)`` builds one of :data:`~commgen_swarm.policies.registry.HARNESS_POLICIES`
(the names and what each policy is: :mod:`commgen_swarm.policies.registry`).
"""

from __future__ import annotations

import functools

from commgen_swarm.policies.registry import HARNESS_POLICIES as POLICY_NAMES


def make_policy(name: str, **options):
    """Build a policy by name. Options only apply to the policies that take them
    (commgen: checkpoint, guidance_weight, dropout, link_loss, seed)."""
    if name == "cadrl":
        from commgen_swarm.policies.cadrl import CADRLPolicy

        return CADRLPolicy()
    if name == "ga3c":
        from commgen_swarm.policies.ga3c import GA3CPolicy

        return GA3CPolicy()
    if name == "noncooperative":
        from commgen_swarm.policies.noncooperative import NonCooperativePolicy

        return NonCooperativePolicy()
    if name == "orca":
        from commgen_swarm.policies.orca import ORCAPolicy

        return ORCAPolicy()
    if name == "commgen":
        from commgen_swarm.policies.commgen import CommgenPolicy

        return CommgenPolicy.from_options(**options)
    if name == "bc":
        from commgen_swarm.policies.bc import BCPolicy

        if not options.get("checkpoint"):
            raise ValueError("policy bc needs --checkpoint (a folder written by training/baselines.py)")
        return BCPolicy.from_pretrained(options["checkpoint"])
    raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")


def make_policies(names, **options) -> dict:
    """{name: policy} for every distinct name in ``names`` (commgen options passed through)."""
    return {n: make_policy(n, **(options if n in ("commgen", "bc") else {})) for n in sorted(set(names))}


def policies_factory(names, **options):
    """A picklable zero-argument factory for :func:`make_policies` (for worker processes)."""
    return functools.partial(make_policies, tuple(sorted(set(names))), **options)
