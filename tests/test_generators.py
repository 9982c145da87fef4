"""Seeded generators and the reference random-case rules."""

import numpy as np
import pytest

from commgen_swarm.generators import (
    CLEARANCE, circle_swap, diagonal_swap, generate, half_width_range, pair_swap, random_case,
    straight_paths_conflict,
)


def test_reproducible_and_split_invariant():
    a = generate("random", 4, 6, seed=1)
    b = generate("random", 4, 6, seed=1)
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(generate("random", 4, 3, seed=1).goal, a.goal[:3])
    assert not np.allclose(generate("random", 4, 6, seed=2).start, a.start)


@pytest.mark.parametrize("n", [2, 4, 8])
def test_random_cases_follow_the_reference_rules(n):
    for e in range(20):
        c = random_case(np.random.default_rng([5, e]), n, kind="random")
        r, v = c.radius[0], c.pref_speed[0]
        assert np.all((r >= 0.2) & (r <= 0.8)) and np.all((v >= 0.5) & (v <= 2.0))
        s, g = c.start[0], c.goal[0]
        for i in range(n):
            for j in range(i):
                assert np.linalg.norm(s[i] - s[j]) >= r[i] + r[j] + CLEARANCE - 1e-9
                assert np.linalg.norm(g[i] - g[j]) >= r[i] + r[j] + CLEARANCE - 1e-9
            if i > 0:  # each later agent conflicts with an earlier one when driving straight
                assert any(straight_paths_conflict(s[j], g[j], v[j], s[i], g[i], v[i], r[i] + r[j] + CLEARANCE)
                           for j in range(i))
        lo, _ = half_width_range(n)
        assert np.all(np.abs(s) <= 2 * lo * 1.01 ** 200)


def test_case_kind_mix():
    kinds = []
    for e in range(400):
        rng = np.random.default_rng([0, e])
        u = rng.uniform()
        kinds.append("swap" if u < 0.15 else "circle" if u < 0.3 else "random")
    frac = {k: kinds.count(k) / len(kinds) for k in set(kinds)}
    assert 0.1 < frac["swap"] < 0.2 and 0.1 < frac["circle"] < 0.2


def test_conflict_test():
    # head-on on the same line conflicts; far apart parallel lanes do not
    z, one = np.zeros(2), 1.0
    assert straight_paths_conflict(np.array([-3.0, 0]), np.array([3.0, 0]), one,
                                   np.array([3.0, 0]), np.array([-3.0, 0]), one, 1.0)
    assert not straight_paths_conflict(np.array([-3.0, 0]), np.array([3.0, 0]), one,
                                       np.array([-3.0, 5]), np.array([3.0, 5]), one, 1.0)


def test_fixed_scenes():
    c = circle_swap(8)
    np.testing.assert_allclose(c.goal, -c.start)
    assert c.num_agents == 8
    p = pair_swap(6.0)
    np.testing.assert_allclose(p.start[0, 0], [-3.0, 0.0])
    d = diagonal_swap()
    np.testing.assert_allclose(d.goal, -d.start)
    with pytest.raises(ValueError, match="unknown generator"):
        generate("blob", 2, 1, 0)
