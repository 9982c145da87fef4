"""Policies for the batched harness, by name.

``make_policy(name, **options)`` builds one of :data:`~commgen_swarm.policies.registry.HARNESS_POLICIES`
(the names and what each policy is: :mod:`commgen_swarm.policies.registry`).
"""

from __future__ import annotations

import functools

from commgen_swarm.policies.registry import BY_NAME, HARNESS_POLICIES as POLICY_NAMES, policy_info, resolve


def make_policy(name: str, **options):
    """Build a harness policy by name (its row of :mod:`commgen_swarm.policies.registry`).
    Options only reach the policies that take them (commgen: checkpoint, guidance_weight,
    dropout, link_loss, seed, ...; bc: checkpoint)."""
    info = policy_info(name, POLICY_NAMES)
    build = resolve(info.harness)
    return build(**options) if info.options else build()


def make_policies(names, **options) -> dict:
    """{name: policy} for every distinct name in ``names`` (commgen options passed through)."""
    return {n: make_policy(n, **(options if BY_NAME[n].options else {})) for n in sorted(set(names))}


def policies_factory(names, **options):
    """A picklable zero-argument factory for :func:`make_policies` (for worker processes)."""
    return functools.partial(make_policies, tuple(sorted(set(names))), **options)
