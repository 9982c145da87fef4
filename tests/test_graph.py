"""The ONNX Runtime graphs of the execution network (commgen_swarm/model/graph.py) and the
per-agent form's plain-float steps: a row's numbers do not depend on the rows beside it, and the
one-agent shortcuts give the batched functions' numbers exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _commgen_fixtures import tiny_model
from commgen_swarm.model.fast import FastNetwork
from commgen_swarm.model.noise import NoiseStream, agent_keys, plan_noise


def test_a_rows_field_does_not_depend_on_its_batch():
    net = FastNetwork(tiny_model(5))
    rng = np.random.default_rng(0)
    width = net.inp[0].shape[0]
    x = rng.standard_normal((300, width)).astype(np.float32)
    whole = net._field(x=x)
    for rows in ([0], [7, 8], list(range(120, 151))):
        part = net._field(x=x[rows])
        np.testing.assert_array_equal(part, whole[rows])


def test_a_receivers_aggregate_does_not_depend_on_its_batch():
    net = FastNetwork(tiny_model(6))
    rng = np.random.default_rng(1)
    width = net.pair_first[0].shape[1]
    own = rng.standard_normal((200, net.pair_first[0].shape[0])).astype(np.float32)
    pre = rng.standard_normal((200, 6, width)).astype(np.float32)
    received = rng.uniform(size=(200, 6)) < 0.5
    received[:50] = False  # receivers that heard nobody: zeros, has_message False
    whole, has = net._aggregate(own, pre.copy(), received)
    assert not has[:50].any() and (whole[:50] == 0).all()
    for rows in ([60], [0, 99], list(range(40, 90))):
        part, part_has = net._aggregate(own[rows], pre[rows].copy(), received[rows])
        np.testing.assert_array_equal(part, whole[rows])
        np.testing.assert_array_equal(part_has, has[rows])
    # None (the per-agent form: every pair heard) is the all-true mask
    a, _ = net._aggregate(own[:3, :], pre[:3].copy(), None)
    b, _ = net._aggregate(own[:3, :], pre[:3].copy(), np.ones((3, 6), dtype=bool))
    np.testing.assert_array_equal(a, b)


def test_one_agents_first_action_in_floats_is_the_batched_one():
    net = FastNetwork(tiny_model(7))
    rng = np.random.default_rng(2)
    plans = (rng.standard_normal((500, net.horizon, 2)) * 3).astype(np.float32)
    obs = np.zeros((500, 8))
    obs[:, 1] = rng.uniform(-math.pi, math.pi, 500)  # phi
    obs[:, 2] = rng.uniform(0.5, 1.5, 500)  # v_pref
    batched = net.first_actions(plans, obs)
    for r in range(500):
        speed, turn = net.first_action_one(plans[r], float(obs[r, 2]), float(obs[r, 1]))
        assert (speed, turn) == (batched[r, 0], batched[r, 1])


def test_a_scaled_noise_stream_is_the_scaled_batch_draw():
    stream = NoiseStream(3, 1, 2, 8, scale=0.5)
    key = agent_keys(3, [1], [2])[0, 0]
    for c in range(70):  # past the first block
        expected = plan_noise(np.array([key]), np.array([c]), 8) * np.float32(0.5)
        np.testing.assert_array_equal(stream.next_row(), expected)


def test_the_graphs_are_valid_onnx_models():
    """The bytes graph.py writes itself (no onnx import at run time) pass onnx's own checker,
    shapes inferred through every node."""
    onnx = pytest.importorskip("onnx")
    from commgen_swarm.model.graph import _aggregate_model, _decide_one_model, _euler_model, _field_model, _mlp_model

    net = FastNetwork(tiny_model(8))
    d = net.message_dim
    own_first = (net.pair_first[0][:d], net.pair_first[1])
    for model in (_mlp_model(net.message), _mlp_model(net.message, raw=13),
                  _field_model(net.inp, net.blocks, net.out, net._eps),
                  _euler_model(net.inp, net.blocks, net.out, net._eps, guided=True),
                  _euler_model(net.inp, net.blocks, net.out, net._eps, guided=False),
                  _aggregate_model(own_first, net.interaction, net.compatibility, net.pair_first[2]),
                  _aggregate_model(own_first, net.interaction, net.compatibility, net.pair_first[2],
                                   pairs_first=net.pair_first[0][d:]),
                  *(_decide_one_model((own_first, net.interaction, net.compatibility, net.pair_first[2],
                                       net.pair_first[0][d:]), (net.inp, net.blocks, net.out, net._eps), net.null,
                                      guided) for guided in (True, False))):
        onnx.checker.check_model(onnx.load_from_string(model), full_check=True)


def test_a_rows_numbers_do_not_depend_on_the_threads(monkeypatch):
    """Two inference threads (compute.inference_threads): the graphs' large calls go to a second,
    multi-threaded session and the pair products are split by receivers; the numbers are the
    one-thread ones exactly. The shipped network's sizes, where ONNX Runtime does split its work."""
    from commgen_swarm.compute import INFERENCE_THREADS_VARIABLE
    from commgen_swarm.model.fast import SPLIT_RECEIVERS
    from commgen_swarm.model.graph import PARALLEL_ROWS
    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.resources import shipped_checkpoint

    model = SwarmPolicy.from_pretrained(shipped_checkpoint()).model
    nets = {}
    for threads in (1, 2):
        monkeypatch.setenv(INFERENCE_THREADS_VARIABLE, str(threads))
        nets[threads] = FastNetwork(model)
    one, two = nets[1], nets[2]
    assert (one._field.threads, two._field.threads) == (1, 2)
    rng = np.random.default_rng(3)
    rows = max(2 * PARALLEL_ROWS, SPLIT_RECEIVERS) + 37
    x = rng.standard_normal((rows, one.inp[0].shape[0])).astype(np.float32)
    np.testing.assert_array_equal(one._field(x=x), two._field(x=x))
    width = one.message_dim + 13  # a message: the learned part, the observation and the pose
    own = rng.standard_normal((rows, width)).astype(np.float32)
    peers = rng.standard_normal((rows, 7, width)).astype(np.float32)
    received = rng.uniform(size=(rows, 7)) < 0.7
    for a, b in zip(one.aggregate_pairs(own, peers, received), two.aggregate_pairs(own, peers, received)):
        np.testing.assert_array_equal(a, b)
    # and the batch split did run: the pair products of the first receivers alone are the same
    np.testing.assert_array_equal(two._split_receivers(two._pairs_first_layer, own, peers)[:5],
                                  one._pairs_first_layer(own[:5], peers[:5]))


def test_one_agents_fused_step_is_the_aggregation_then_the_euler_step():
    """FastNetwork.euler_heard (the per-agent form's one graph) gives the numbers of the aggregation
    graph followed by the guided Euler graph (to float32 rounding), and what heard_one gathers is
    what aggregate_pairs reads."""
    from _commgen_fixtures import TINY

    net = FastNetwork(tiny_model(8, TINY.model_copy(update={"message_pose": True})))
    rng = np.random.default_rng(4)
    width = net.message_dim + 13
    for k in (1, 3, 9, 30):
        own = rng.standard_normal((1, width)).astype(np.float32)
        peers = rng.standard_normal((1, k, width)).astype(np.float32)
        heard = net.heard_one(own, peers)
        m_bar = heard.m_bar(net)
        m_ref, has = net.aggregate_pairs(own, peers, one_agent=True)
        np.testing.assert_allclose(m_bar, m_ref, rtol=1e-5, atol=1e-6)  # one product in ORT, one in NumPy
        a = rng.standard_normal((1, net.horizon, 2)).astype(np.float32)
        features = rng.standard_normal((1, net.feature_mean.shape[0])).astype(np.float32)
        coef, mix = np.full(1, 0.5, np.float32), np.array([-1.0, 2.0], np.float32)
        fused = net.euler_heard(a, features, 0.5, heard, coef, mix)
        conditions = np.concatenate([m_bar, net.null[None]])
        two = net.euler_rows(a, np.concatenate([features, features]), 0.5, conditions, coef, mix)
        # the same function in fewer nodes (softmax as one node, the mix before the affine output
        # layer): equal up to float32 rounding, not bit for bit
        np.testing.assert_allclose(fused, two, rtol=1e-5, atol=1e-6)
        # w = 1 (a guidance-distilled network): the conditioned row alone, the same numbers as euler_rows'
        alone = net.euler_heard(a, features, 0.5, heard, coef, None)
        np.testing.assert_allclose(alone, net.euler_rows(a, features, 0.5, m_bar, coef), rtol=1e-5, atol=1e-6)
        assert not np.allclose(alone, fused, atol=1e-3)  # the guidance does change the step
    assert net.heard_one(own, peers[:, :0]) is None  # nobody heard: the caller's other path
