"""The 8-number local observation on hand-made scenes."""

import math

import numpy as np
import pytest

from commgen_swarm import local_observations
from commgen_swarm.observation import NO_NEIGHBOUR, OBS_DIM, global_reference


def test_hand_made_scene():
    # ego at origin facing +y, goal 4 m along +x: ego frame x-axis = +x
    pos = np.array([[0.0, 0.0], [1.0, 2.0], [5.0, 5.0]])
    vel = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, 0.0]])
    heading = np.array([math.pi / 2, math.pi, 0.0])
    goal = np.array([[4.0, 0.0], [1.0, -3.0], [5.0, 6.0]])
    radii = np.array([0.5, 0.3, 0.2])
    vpref = np.array([1.0, 1.5, 2.0])
    obs = local_observations(pos, vel, heading, goal, radii, vpref)
    assert obs.shape == (3, OBS_DIM)
    o = obs[0]
    assert o[0] == pytest.approx(4.0)               # distance to goal
    assert o[1] == pytest.approx(math.pi / 2)       # heading relative to goal direction
    assert o[2] == 1.0 and o[3] == 0.5
    np.testing.assert_allclose(o[4:6], [1.0, 2.0])  # neighbour 1 relative position
    np.testing.assert_allclose(o[6:8], [-1.0, -1.0])  # v1 - v0 in ego frame
    # agent 1: goal straight down (-y) -> e_par = (0,-1), e_perp = (1, 0)
    o1 = obs[1]
    assert o1[0] == pytest.approx(5.0)
    assert o1[1] == pytest.approx(-math.pi / 2)     # facing -x while the goal is at -y
    np.testing.assert_allclose(o1[4:6], [2.0, -1.0])  # agent 0 is at (-1,-2): par = 2, perp = -1
    np.testing.assert_allclose(o1[6:8], [-1.0, 1.0])  # v0 - v1 = (1, 1)


def test_nearest_is_by_surface_distance():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.5]])
    radii = np.array([0.2, 0.2, 1.0])  # agent 2 is farther by centre but closer by surface
    obs = local_observations(pos, np.zeros((3, 2)), np.zeros(3), np.array([[1.0, 0.0]] * 3), radii, np.ones(3))
    np.testing.assert_allclose(obs[0, 4:6], [0.0, 2.5])


def test_no_neighbour_case():
    obs = local_observations(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.array([[3.0, 0.0]]),
                             np.array([0.5]), np.array([1.0]))
    np.testing.assert_allclose(obs[0, 4:], NO_NEIGHBOUR)
    present = np.array([True, False])
    obs2 = local_observations(np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros((2, 2)), np.zeros(2),
                              np.array([[3.0, 0.0], [4.0, 0.0]]), np.ones(2) * 0.2, np.ones(2), present)
    np.testing.assert_allclose(obs2[0, 4:], NO_NEIGHBOUR)


def test_at_goal_uses_heading_as_frame():
    obs = local_observations(np.array([[1.0, 1.0], [3.0, 1.0]]), np.zeros((2, 2)), np.array([0.3, 0.0]),
                             np.array([[1.0, 1.0], [5.0, 1.0]]), np.ones(2) * 0.2, np.ones(2))
    assert obs[0, 0] == 0.0 and obs[0, 1] == pytest.approx(0.0)
    assert np.all(np.isfinite(obs))


def test_batched_equals_per_episode():
    rng = np.random.default_rng(0)
    b, n = 3, 5
    args = [rng.normal(size=(b, n, 2)), rng.normal(size=(b, n, 2)), rng.uniform(-3, 3, (b, n)),
            rng.normal(size=(b, n, 2)), rng.uniform(0.2, 0.8, (b, n)), rng.uniform(0.5, 2, (b, n))]
    batched = local_observations(*args)
    for e in range(b):
        np.testing.assert_allclose(batched[e], local_observations(*[a[e] for a in args]))


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="radii"):
        local_observations(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2), np.zeros((2, 2)), np.zeros(3), np.ones(2))


def test_global_reference():
    g = global_reference(np.array([[1.0, 2.0]]), np.array([[3.0, 4.0]]))
    np.testing.assert_array_equal(g, [[1.0, 2.0, 3.0, 4.0]])
