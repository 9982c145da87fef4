"""Behaviour of the shipped checkpoint (a regression guard for its weights and settings): the
paper's diagonal swap is solved, and fixed random cases keep their success, with the network
alone, with its messages lost, and behind the filter. Seeded: the same numbers every run (the
floors sit below the figures measured on these cases with clear 3: N=4 .983, 75% silent 1.0,
N=8 95% silent with held messages .883 against .792 without)."""

from __future__ import annotations

import numpy as np
import pytest

from commgen_swarm.evaluation import run_episodes, summarize
from commgen_swarm.generators import generate
from commgen_swarm.policies.commgen import CommgenPolicy
from commgen_swarm.scenario import load_scenario


def _success(cases, **options) -> float:
    policy = CommgenPolicy.from_options(seed=0, **options)
    return summarize(run_episodes(cases, {"commgen": policy}, "commgen"))["success"]


def test_the_diagonal_swap_is_solved_by_the_network_alone():
    # 20 noise draws of the paper's swap: the shipped network (clear 3; clear 1 before it too) solves
    # all 20 (pose 7 failed 1); commgen-local (no pose in its messages) all 20 too
    cases = load_scenario("scenarios/diagonal_swap_4.yaml").build_cases(episodes=20)
    assert _success(cases, shield=False) >= 0.95
    assert _success(cases, shield=False, checkpoint="checkpoints/commgen-local") == 1.0
    assert _success(cases, shield=True) == 1.0  # behind the filter


@pytest.mark.slow
@pytest.mark.parametrize("n, options, floor", [
    (4, {"shield": False}, 0.93),                    # these 30 cases: .983 (benchmark seeds .990)
    (8, {"shield": False}, 0.93),                    # .988 (.983)
    (4, {"shield": False, "dropout": 0.75}, 0.93),   # 1.0 with held messages (.985)
    (8, {"shield": True}, 0.95),                     # .996 behind the filter
])
def test_fixed_random_cases_keep_their_success(n, options, floor):
    assert _success(generate("random", n, 30, 4242), **options) >= floor


@pytest.mark.slow
def test_messages_matter():
    cases = generate("random", 8, 30, 4243)
    with_messages = _success(cases, shield=False)
    ignored = _success(cases, shield=False, guidance_weight=0.0)
    assert with_messages - ignored >= 0.15  # issue 13's floor; these cases: .983 against .812


@pytest.mark.slow
def test_held_messages_help_when_messages_are_lost():
    # the shipped network copes with 75% of steps silent even without holding; at 95% silent with
    # 8 agents holding is worth .06 on these cases (.904 against .842; clear 3: .883 against .792,
    # clear 1: .875 against .763: the later networks need the held messages less)
    cases = generate("random", 8, 30, 4244)
    held = _success(cases, shield=False, dropout=0.95)
    not_held = _success(cases, shield=False, dropout=0.95, message_hold=0)
    assert held >= not_held + 0.04
    # without loss the held messages are never used: fed the same states, holding and not holding
    # decide alike (to float rounding: the two aggregation paths sum in different orders, which the
    # closed loop can amplify into a different episode, so outcomes are not compared here)
    from commgen_swarm.observation import shared_pose
    from commgen_swarm.simulator import Simulator
    sim = Simulator(generate("random", 4, 30, 4244))
    held, plain = (CommgenPolicy.from_options(seed=0, shield=False, message_hold=h).swarm for h in (20, 0))
    for swarm in (held, plain):
        swarm.reset(4, seed=0, batch_size=30)
    for _ in range(40):
        s = sim.state
        pose = shared_pose(s.position, s.heading, s.velocity)
        a = held.act_batch(sim.observations(), None, s.active, pose=pose)
        np.testing.assert_allclose(plain.act_batch(sim.observations(), None, s.active, pose=pose), a, atol=1e-4)
        sim.step(a)


def test_the_paper_checkpoint_is_the_paper_method_and_its_raw_space_beats_the_plan_space_at_s5():
    """commgen-paper keeps the paper's settings (raw commands, messages alone, S = 5 warm start,
    w = 1, no held messages), and on these fixed cases it is ahead of the same recipe in the plan
    space under that inference (measured on the benchmark seeds: N=4 .690 against .460)."""
    from commgen_swarm.model.policy import SwarmPolicy

    paper = SwarmPolicy.from_pretrained("checkpoints/commgen-paper")
    cfg, inf = paper.model.config, paper.inference
    assert (cfg.action_space, cfg.pair_geometry, cfg.message_pose) == ("raw", False, False)
    assert (inf.euler_steps, inf.guidance_weight, inf.message_hold, inf.shield) == (5, 1.0, 0, None)
    cases = generate("random", 4, 30, 4242)
    raw = _success(cases, shield=False, checkpoint="checkpoints/commgen-paper")
    plan = _success(cases, shield=False, checkpoint="checkpoints/commgen-paper-plan")
    assert raw >= plan + 0.1


def test_the_distilled_checkpoint_solves_the_swap_in_one_field_row():
    """checkpoints/commgen-distilled: clear 3's guided decision in one field evaluation (w = 1);
    these 20 draws of the swap: all solved, alone and behind the filter."""
    from commgen_swarm.model.policy import SwarmPolicy

    checkpoint = "checkpoints/commgen-distilled"
    assert SwarmPolicy.from_pretrained(checkpoint).inference.guidance_weight == 1.0
    cases = load_scenario("scenarios/diagonal_swap_4.yaml").build_cases(episodes=20)
    assert _success(cases, shield=False, checkpoint=checkpoint) >= 0.95
    assert _success(cases, shield=True, checkpoint=checkpoint) == 1.0


@pytest.mark.slow
def test_the_distilled_checkpoints_messages_still_matter():
    # its unconditioned branch is clear 3's: these cases .988 with the messages, .829 without
    cases = generate("random", 8, 30, 4243)
    checkpoint = "checkpoints/commgen-distilled"
    with_messages = _success(cases, shield=False, checkpoint=checkpoint)
    assert with_messages >= 0.95
    assert with_messages - _success(cases, shield=False, checkpoint=checkpoint, guidance_weight=0.0) >= 0.15
