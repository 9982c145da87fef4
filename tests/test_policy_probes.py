"""The two policy probes of docs/POLICY.md (benchmarks/warm_start_commitment.py,
benchmarks/noncoop_failures.py) measure what they say, on a few seeded cases."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

_BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, _BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_warm_start_commits_more_with_a_larger_alpha_and_more_in_the_plan_space():
    probe = _module("warm_start_commitment")
    raw5, n = probe.commitment("checkpoints/commgen-paper", 4, 8, 1001, 5, 1.0)
    raw2, _ = probe.commitment("checkpoints/commgen-paper", 4, 8, 1001, 2, 1.0)
    plan5, _ = probe.commitment("checkpoints/commgen-paper-plan", 4, 8, 1001, 5, 1.0)
    assert n > 500
    assert np.all(raw5 > raw2 + 0.2)          # measured on 50 cases: .58 / .43 against .11 / .07
    assert np.all(plan5 > raw5)               # .72 / .59 against .58 / .43
    assert np.all(raw5 < 1.0) and np.all(raw2 > -0.5)


def test_every_cooperative_agent_gets_exactly_one_outcome_beside_noncooperative_ones():
    probe = _module("noncoop_failures")
    c = probe.classify("commgen", 4, 2, 1001, 10)
    assert c["agents"] == 20
    hits = c["hit_noncoop"] + c["hit_coop"] + c["hit_done"]
    assert c["arrived"] + c["timeout"] + hits == c["agents"]
    assert 0 <= c["partner_was_observed"] <= hits and 0 <= c["partner_from_behind"] <= hits
