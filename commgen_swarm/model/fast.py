"""The execution-time network and the one receding-horizon step every form runs.

Inference runs here, not in torch: one decision of the per-agent form (message, aggregation over
k received messages, one guided flow step) is a few dozen small matrix products, and torch's
per-op overhead (5-20 us a call on this machine) dominates at that size. The weights are copied
out of the torch modules (:class:`FastNetwork`), never written beside them. The layers of the
velocity field and of the aggregation after the pairs' first layer run as two ONNX Runtime graphs
built from those copies (:mod:`.graph`: one call each instead of ~45 and ~25 NumPy calls; half
the field's time at every batch size); the input and output transforms (featurizer, pair
geometry, tau embedding, plan denormalisation) are the torch modules' own functions, run on
NumPy arrays or plain floats (:mod:`.arrays`); the aggregation is the factored form of
:meth:`CommunicationModule.aggregate`. Every form matches the torch modules to float rounding,
and a row's numbers do not depend on the rows beside it; the tests check both.

:func:`plan_step` is the receding-horizon step (paper Eqs. 16-18) of every form of the policy:
the batched harness and the swarm form run it on many rows, the per-agent form
(:class:`~commgen_swarm.model.policy.AgentController`) on one.

Batched shapes: L episodes, N agents, M acting agents (receivers), R rows of the field.
"""

from __future__ import annotations

import functools
import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from commgen_swarm.model.communication import (MATCH_FEATURE_DIM, PAIR_FEATURE_DIM, POSE_FEATURE_DIM, RAW_DIM,
                                               RELAY_FEATURE_DIM, pair_geometry)
from commgen_swarm.model.flow import tau_embedding, tau_frequencies, warm_start_alpha
from commgen_swarm.model.graph import (aggregate_session, decide_one_session, euler_session, field_session,
                                       mlp_session)
from commgen_swarm.model.network import CommGenModel
from commgen_swarm.model.normalization import denormalize_plan, featurize_observation


def _mlp_weights(seq: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """The Linear layers of a Sequential as (w [in, out], b [out]) float32 arrays."""
    return [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
            for m in seq if isinstance(m, torch.nn.Linear)]


SPLIT_RECEIVERS = 128  # from here the batched pair products run on inference_threads() threads

_FLOATS_BELOW = 22  # one receiver with fewer senders: its pair geometry in plain floats (~4 us a pair;
# NumPy's ~100 calls on [k]-long arrays take ~85 us whatever k, bench of 2026-12-21)


def _one_receiver_geometry(o_i: np.ndarray, o_j: np.ndarray, relay: bool = False, match: bool = False) -> np.ndarray:
    """:func:`pair_geometry` of one receiver o_i [8] and k senders o_j [k, 8] -> [k, 13] float32,
    evaluated on plain floats (float64, then rounded): for the per-agent form's few senders that is
    a fifth of the time of NumPy's per-call overhead on [k]-long arrays."""
    mine = o_i.tolist()
    extra = POSE_FEATURE_DIM + (RELAY_FEATURE_DIM if relay else 0) + (MATCH_FEATURE_DIM if match else 0)
    width = PAIR_FEATURE_DIM + (extra if len(mine) > RAW_DIM else 0)
    return np.array([pair_geometry(mine, theirs, relay, match) for theirs in o_j.tolist()],
                    dtype=np.float32).reshape(len(o_j), width)


class FastNetwork:
    """Execution parameters of a :class:`CommGenModel` as float32 NumPy arrays."""

    def __init__(self, model: CommGenModel) -> None:
        n = model.normalizer
        f32 = lambda t: t.detach().numpy().astype(np.float32).copy()
        self.feature_mean, self.feature_std = f32(n.feature_mean), f32(n.feature_std)
        self.action_mean, self.action_std = f32(n.action_mean), f32(n.action_std)
        self.raw_actions = n.raw  # ModelConfig.action_space == "raw": plans are the commands themselves
        comm = model.communication
        self.message_dim = model.config.message_dim
        self.pair = model.config.pair_geometry
        self.raw_width = model.config.input_dim if self.pair else 0  # the observation a message carries
        self.relay, self.match = model.config.relay_neighbours, model.config.neighbour_match
        self.message = _mlp_weights(comm.message_encoder.net)
        self.interaction = _mlp_weights(comm.interaction_encoder.interaction)
        self.compatibility = _mlp_weights(comm.interaction_encoder.compatibility)
        # I and alpha read the same pair features: their first (hidden) layers run as one product
        self.pair_first = None
        if len(self.interaction) > 1 and len(self.compatibility) > 1:
            (wi, bi), (wc, bc) = self.interaction[0], self.compatibility[0]
            self.pair_first = (np.concatenate([wi, wc], axis=1), np.concatenate([bi, bc]), wi.shape[1])
        vf = model.velocity_field
        self.horizon, self.tau_dim = vf.horizon, vf.tau_dim
        self.null = f32(vf.null_embedding)
        self.inp = (f32(vf.input.weight).T.copy(), f32(vf.input.bias))
        self.blocks = [(f32(b.norm.weight), f32(b.norm.bias), f32(b.fc1.weight).T.copy(), f32(b.fc1.bias),
                        f32(b.fc2.weight).T.copy(), f32(b.fc2.bias)) for b in vf.blocks]
        ln, _, lin = vf.output
        self.out = (f32(ln.weight), f32(ln.bias), f32(lin.weight).T.copy(), f32(lin.bias))
        self.freqs = tau_frequencies(self.tau_dim, np.zeros(0, np.float32))
        self._eps = float(ln.eps)
        self._build_sessions()
        self._tau_rows: dict[float, np.ndarray] = {}
        self._heard = np.ones((0, 0), dtype=bool)  # the all-true mask of the last per-agent shape

    def __getstate__(self) -> dict:  # the ONNX Runtime sessions do not pickle: rebuilt from the weights
        return {k: v for k, v in self.__dict__.items()
                if k not in ("_field", "_aggregation", "_aggregation_pairs", "_decide_one", "_message", "_euler",
                             "_pool", "_pool_pid")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._build_sessions()

    def _build_sessions(self) -> None:
        from commgen_swarm.compute import inference_threads

        self._threads = inference_threads()  # the graphs' and the pair products' (large batches)
        self._pool, self._pool_pid = None, None
        self._aggregation = None if self.pair_first is None else aggregate_session(
            (self.pair_first[0][:self.message_dim], self.pair_first[1]), self.interaction, self.compatibility,
            self.pair_first[2])
        # the per-agent form's: the senders' part of the first layer inside the graph too
        self._aggregation_pairs = None if self.pair_first is None else aggregate_session(
            (self.pair_first[0][:self.message_dim], self.pair_first[1]), self.interaction, self.compatibility,
            self.pair_first[2], pairs_first=self.pair_first[0][self.message_dim:])
        # ... and its aggregation and guided Euler step as one graph (:meth:`euler_heard`)
        # (built at first use: guided, the null and the conditioned row mixed; or the conditioned row alone, w = 1)
        self._decide_one = None if self.pair_first is None or not self.pair else {}
        self._field = field_session(self.inp, self.blocks, self.out, eps=self._eps)
        self._message = mlp_session(self.message, self.raw_width)  # the whole message: learned part, observation
        # the Euler step's graphs (euler_rows), guided or not: built here, not at an agent's first tick
        self._euler = {guided: euler_session(self.inp, self.blocks, self.out, eps=self._eps, guided=guided)
                       for guided in (True, False)}

    def features(self, obs: np.ndarray) -> np.ndarray:
        """[..., 8] raw -> standardised [..., F] float32 (normalization.featurize_observation;
        one observation [1, 8] in plain floats, the rest in float32 arrays)."""
        o = np.asarray(obs, dtype=np.float32)
        if o.shape[:-1] == (1,):
            raw = np.array([featurize_observation(o[0].tolist())], dtype=np.float32)
        else:
            raw = featurize_observation(o)
        return (raw - self.feature_mean) / self.feature_std

    def messages(self, features: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """features [..., F], raw obs [..., input_dim] (8, or 13 with the pose) -> messages
        [..., d_m (+ input_dim with pair geometry)] float32."""
        f = np.asarray(features, dtype=np.float32)
        rows = f.reshape(-1, f.shape[-1])
        if not self.pair:
            return self._message(x=rows).reshape(*f.shape[:-1], -1)
        raw = np.asarray(obs, dtype=np.float32).reshape(len(rows), -1)
        return self._message(x=rows, raw=raw).reshape(*f.shape[:-1], -1)

    def from_arrived(self, messages: np.ndarray, tolerance: float | None) -> np.ndarray:
        """messages [..., d_m] -> [...] bool: the sender's own observation in the message (``pair``
        messages carry it after the learned part) puts it within ``tolerance`` of its goal (all
        False when tolerance is None)."""
        if tolerance is None:
            return np.zeros(messages.shape[:-1], dtype=bool)
        if not self.pair:
            raise ValueError("ignore_arrived needs pair_geometry: only then does a message carry its "
                             "sender's observation")
        return messages[..., self.message_dim] <= np.float32(tolerance)

    def aggregate_all(self, messages: np.ndarray, li: np.ndarray, ni: np.ndarray,
                       received: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Receivers (episode li [M], agent ni [M]) of messages [L, N, d_m]; received [M, N] bool
        (who each receiver heard, itself excluded) -> (m_bar [M, d_c], has_message [M] bool).
        The factored form of :meth:`CommunicationModule.aggregate` (the same function): the
        senders' part of the first layer once per agent, the pair geometry's per pair."""
        d = self.message_dim
        w_first, _, _ = self._pair_first_stacked()
        pre = (messages[..., :d] @ w_first[d:2 * d])[li]                    # [M, N, 2h]
        if self.pair:
            pre += pair_geometry(messages[li, ni][:, None, d:], messages[li][..., d:], self.relay, self.match) @ w_first[2 * d:]
        return self._aggregate(messages[li, ni], pre, received)

    def heard_one(self, own: np.ndarray, peers: np.ndarray) -> "HeardPairs | None":
        """The per-agent form's aggregation left to the guided step (:class:`HeardPairs`): own [1,
        d_m], peers [1, k, d_m] every one heard -> the pairs' inputs, or None where that form does not
        apply (no pair geometry, or nobody heard). The geometry in plain floats below
        :data:`_FLOATS_BELOW` senders, in arrays from there."""
        k = peers.shape[1]
        if self._decide_one is None or own.shape[0] != 1 or k == 0:
            return None
        d = self.message_dim
        pairs = np.empty((1, k, self.pair_first[0].shape[0] - d), np.float32)
        pairs[0, :, :d] = peers[0, :, :d]
        pairs[0, :, d:] = _one_receiver_geometry(own[0, d:], peers[0, :, d:], self.relay, self.match) \
            if k < _FLOATS_BELOW else pair_geometry(own[:, None, d:], peers[..., d:], self.relay, self.match)[0]
        return HeardPairs(np.ascontiguousarray(own[:, :d]), pairs, self._all_heard((1, k)))

    def euler_heard(self, a: np.ndarray, features: np.ndarray, tau: float, heard: "HeardPairs", coef: np.ndarray,
                    mix: np.ndarray | None) -> np.ndarray:
        """One guided Euler step of one agent (a [1, K, 2], features [1, F], tau, coef float32 [1], mix
        (1 - w, w) float32 [2]) conditioned on what it heard: the aggregation, both rows of the
        field, the mix and the step in one graph; the numbers of :meth:`HeardPairs.m_bar` then
        :meth:`euler_rows` to float32 rounding -> [1, K, 2]. ``mix`` None (w = 1): the conditioned
        row alone."""
        k, f = a.shape[1] * a.shape[2], features.shape[1]
        base = np.empty((1, k + f + self.tau_dim), dtype=np.float32)
        flat = a.reshape(1, k)
        base[:, :k] = flat
        base[:, k:k + f] = features
        base[:, k + f:] = self._tau_row(float(np.float32(tau)))
        if mix is None:
            return self._decide_one_graph(False)(own=heard.own, pairs=heard.pairs[0], base=base,
                                                 a=np.ascontiguousarray(flat), coef=coef).reshape(a.shape)
        return self._decide_one_graph(True)(own=heard.own, pairs=heard.pairs[0], base=base,
                                            a=np.ascontiguousarray(flat), coef=coef, mix=mix.reshape(1, 2)).reshape(a.shape)

    def _decide_one_graph(self, guided: bool):
        graph = self._decide_one.get(guided)
        if graph is None:
            graph = self._decide_one[guided] = decide_one_session(
                ((self.pair_first[0][:self.message_dim], self.pair_first[1]), self.interaction, self.compatibility,
                 self.pair_first[2], self.pair_first[0][self.message_dim:]),
                (self.inp, self.blocks, self.out, self._eps), self.null, guided)
        return graph

    def aggregate_pairs(self, own: np.ndarray, peers: np.ndarray, received: np.ndarray | None = None,
                        one_agent: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`aggregate_all` with a message per (receiver, sender) pair: own [M, d_m],
        peers [M, N, d_m] (what each receiver holds from each sender), received [M, N] bool
        (None: every pair). The sender's part and the geometry's go through the first layer as one
        product. ``one_agent`` (the per-agent form, M = 1): the pair geometry in plain floats when
        there are few senders (faster; its last bits differ from the arrays', so the batched form
        never takes it, and an episode's outcome does not depend on how many receivers share a call)."""
        d = self.message_dim
        w_first, _, _ = self._pair_first_stacked()
        if self.pair and one_agent and own.shape[0] == 1 and peers.shape[1] < _FLOATS_BELOW:
            heard = self.heard_one(own, peers) if received is None else None
            if heard is not None:  # every pair heard (the per-agent form's call): one graph from the pairs' inputs
                return heard.m_bar(self), _HEARD_ONE
            geometry = _one_receiver_geometry(own[0, d:], peers[0, :, d:], self.relay, self.match)[None]
            return self._aggregate(own, np.concatenate([peers[..., :d], geometry], axis=-1) @ w_first[d:], received)
        return self._aggregate(own, self._split_receivers(self._pairs_first_layer, own, peers), received)

    def _pairs_first_layer(self, own: np.ndarray, peers: np.ndarray) -> np.ndarray:
        """own [M, d_m], peers [M, N, d_m] -> the pairs' first layer less the receiver's part
        [M, N, 2h]: the sender's message and the pair geometry through it (NumPy; the product is
        one [N, *] x [*, 2h] per receiver, so a receiver's numbers do not depend on M)."""
        d = self.message_dim
        x = peers[..., :d]
        if self.pair:
            x = np.concatenate([x, pair_geometry(own[:, None, d:], peers[..., d:], self.relay, self.match)], axis=-1)
        return x @ self._pair_first_stacked()[0][d:]

    def _split_receivers(self, fn, own: np.ndarray, peers: np.ndarray) -> np.ndarray:
        """fn(own, peers) on :func:`~commgen_swarm.compute.inference_threads` slices of the
        receivers at once when there are :data:`SPLIT_RECEIVERS` or more (NumPy releases the GIL
        in its loops and products), else in one call; the same numbers either way, since fn
        treats every receiver alone."""
        m, parts = own.shape[0], self._threads
        if parts < 2 or m < SPLIT_RECEIVERS:
            return fn(own, peers)
        if self._pool is None or self._pool_pid != os.getpid():  # none yet, or made before a fork
            self._pool, self._pool_pid = ThreadPoolExecutor(parts - 1, thread_name_prefix="pairs"), os.getpid()
        bounds = np.linspace(0, m, parts + 1).astype(int)
        futures = [self._pool.submit(fn, own[lo:hi], peers[lo:hi]) for lo, hi in zip(bounds[1:-1], bounds[2:])]
        first = fn(own[:bounds[1]], peers[:bounds[1]])
        return np.concatenate([first] + [f.result() for f in futures])

    def _aggregate(self, own_msg, pre, received):
        """own_msg [M, d_m]; pre [M, N, 2h] the pairs' first layer less the receiver's part;
        received [M, N] -> (m_bar [M, d_c], has_message [M]). The rest of I and alpha, the softmax
        over the received pairs and the weighted sum run as one ONNX Runtime graph
        (:func:`~commgen_swarm.model.graph.aggregate_session`), on the receivers that heard someone."""
        d, m = self.message_dim, len(own_msg)
        self._pair_first_stacked()
        if pre.shape[1] == 0:  # no senders at all: nothing received
            return np.zeros((m, self.null.shape[0]), np.float32), np.zeros(m, dtype=bool)
        if received is None:  # every pair heard (the per-agent form)
            received = self._all_heard(pre.shape[:2])
            has = _HEARD_ONE if m == 1 else np.ones(m, dtype=bool)
        else:
            has = received.any(axis=-1)
        rows = slice(None) if received is self._heard or has.all() else np.flatnonzero(has)
        if not isinstance(rows, slice):
            own_msg, pre, received = own_msg[rows], pre[rows], received[rows]
        m_bar = self._aggregation(own=np.ascontiguousarray(own_msg[:, :d]), pre=pre,
                                  received=np.ascontiguousarray(received))
        if isinstance(rows, slice):
            return m_bar, has
        out = np.zeros((m, m_bar.shape[1]), np.float32)
        out[rows] = m_bar
        return out, has

    def _all_heard(self, shape) -> np.ndarray:
        if self._heard.shape != shape:
            self._heard = np.ones(shape, dtype=bool)
        return self._heard

    def _pair_first_stacked(self):
        if self.pair_first is None:
            raise ValueError("the interaction encoder needs two layers or more for the batched form")
        return self.pair_first

    def velocities(self, plans: np.ndarray, features: np.ndarray, tau: np.ndarray | float,
                   conditions: np.ndarray) -> np.ndarray:
        """plans [R, K, 2], features [R, F], tau [R] (or one float for every row), conditions
        [R, d_c] -> u [R, K, 2]. The field's layers run as one ONNX Runtime graph
        (:func:`field_session`)."""
        r = plans.shape[0]
        k, f = plans.shape[1] * plans.shape[2], features.shape[1]
        x = np.empty((r, k + f + self.tau_dim + conditions.shape[1]), dtype=np.float32)
        x[:, :k] = plans.reshape(r, k)
        x[:, k:k + f] = features
        if isinstance(tau, float):  # one tau for every row (an Euler step): its embedding computed once
            x[:, k + f:k + f + self.tau_dim] = self._tau_row(tau)
        else:
            x[:, k + f:k + f + self.tau_dim] = tau_embedding(np.asarray(tau, dtype=np.float32).reshape(r),
                                                             self.tau_dim, self.freqs)
        x[:, k + f + self.tau_dim:] = conditions
        return self._field(x=x).reshape(r, self.horizon, 2)

    def euler_rows(self, a: np.ndarray, features: np.ndarray, tau: float, conditions: np.ndarray,
                   coef: np.ndarray, mix: np.ndarray | None = None) -> np.ndarray:
        """One Euler step of R plans whose rows are all alike: a [R, K, 2]; features [C R, F] and
        conditions [C R, d_c] the field's rows (C = 1; or C = 2, the conditioned rows then the null
        ones, mixed as ``mix[0] u_null + mix[1] u_cond``, mix = (1 - w, w) float32 [2]); tau one
        float; coef float32 [1] -> a + coef u [R, K, 2]. The field's layers, the mix and the
        step run as one graph (:func:`~commgen_swarm.model.graph.euler_session`)."""
        r, k = a.shape[0], a.shape[1] * a.shape[2]
        f, c = features.shape[1], features.shape[0] // max(r, 1)
        flat = a.reshape(r, k)
        x = np.empty((c * r, k + f + self.tau_dim + conditions.shape[1]), dtype=np.float32)
        x[:r, :k] = flat
        if c == 2:
            x[r:, :k] = flat
        x[:, k:k + f] = features
        x[:, k + f:k + f + self.tau_dim] = self._tau_row(float(np.float32(tau)))
        x[:, k + f + self.tau_dim:] = conditions
        feeds = {"x": x, "a": np.ascontiguousarray(flat), "coef": coef}
        if mix is not None:
            feeds["mix"] = mix
        return self._euler[mix is not None](**feeds).reshape(a.shape)

    def _tau_row(self, tau: float) -> np.ndarray:
        row = self._tau_rows.get(tau)
        if row is None:
            row = self._tau_rows[tau] = tau_embedding(np.full(1, tau, np.float32), self.tau_dim, self.freqs)[0]
        return row

    def first_actions(self, plans: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Standardised plans [M, K, 2], raw obs [M, 8] -> first commands [M, 2] float64
        [speed, heading change] (unclipped)."""
        o = np.asarray(obs, dtype=np.float64)
        return denormalize_plan(plans[:, :1], self.action_mean, self.action_std, o[:, 2], o[:, 1],
                                self.raw_actions)[:, 0]

    def first_action_one(self, plan: np.ndarray, pref_speed: float, phi: float) -> tuple[float, float]:
        """:meth:`first_actions` of one agent in plain floats (the per-agent hot path): its
        standardised plan [K, 2] and observation's v_pref and phi -> (speed, heading change)."""
        speed, psi = (plan[0] * self.action_std + self.action_mean).tolist()  # float32 arithmetic, as the arrays'
        if self.raw_actions:
            return speed, psi  # already the command: psi is the heading change
        return speed * pref_speed, (psi - phi + math.pi) % (2 * math.pi) - math.pi

    def plans_in_units(self, plans: np.ndarray, obs_ref: np.ndarray) -> np.ndarray:
        """Standardised plans [..., K, 2] and their observations' (v_pref, phi) [..., 2] ->
        [..., K, 2] float64 [speed, heading change] (unclipped)."""
        ref = np.asarray(obs_ref, dtype=np.float64)
        return denormalize_plan(np.asarray(plans, dtype=np.float32), self.action_mean, self.action_std,
                                ref[..., 0], ref[..., 1], self.raw_actions)


class HeardPairs:
    """What one agent heard, as the inputs of its pairs (:meth:`FastNetwork.heard_one`): own [1, d]
    its learned message, pairs [1, k, P] each sender's learned message and the pair's geometry,
    received [1, k] all True. Passed where m_bar goes, the per-agent form's guided step runs the
    aggregation inside its own graph (:meth:`FastNetwork.euler_heard`); anywhere else
    :meth:`m_bar` computes it."""

    __slots__ = ("own", "pairs", "received")

    def __init__(self, own: np.ndarray, pairs: np.ndarray, received: np.ndarray) -> None:
        self.own, self.pairs, self.received = own, pairs, received

    def m_bar(self, net: FastNetwork) -> np.ndarray:
        """-> m_bar [1, d_c] (the aggregation graph from the pairs' inputs)."""
        return net._aggregation_pairs(own=self.own, pairs=self.pairs, received=self.received)


def guided_step(net: FastNetwork, guidance_weight: float, features: np.ndarray, m_bar: np.ndarray,
                has_message: np.ndarray):
    """One Euler step of the guided field for R agents, as a closure (A [R, K, 2], tau float, coef
    float32 [1]) -> A + coef u(A, tau) [R, K, 2], with ``u = (1 - w) u_uncond + w u_cond`` where a
    message was received and ``u_uncond`` elsewhere. The conditioned and unconditioned
    evaluations run as one batch. Rows all alike (every agent heard someone, or none did, or w is
    0) run as one graph with the mix and the step inside (:meth:`FastNetwork.euler_rows`); rows
    that differ are gathered and mixed here, in the same float32 operations."""
    w = float(guidance_weight)
    r = features.shape[0]
    nc = 0 if w == 0.0 else int(has_message[0]) if r == 1 else int(np.count_nonzero(has_message))
    nu = r - nc if w == 1.0 else r
    if isinstance(m_bar, HeardPairs):  # one agent that heard someone (plan_step's per-agent form)
        if nc == 1 and nu == 1:
            mix = _f32(1.0 - w, w)
            return lambda a, tau, coef: net.euler_heard(a, features, tau, m_bar, coef, mix)
        if nc == 1 and nu == 0:  # w = 1: the conditioned row alone
            return lambda a, tau, coef: net.euler_heard(a, features, tau, m_bar, coef, None)
        m_bar = m_bar.m_bar(net)
    conditions = np.empty((nc + nu, net.null.shape[0]), dtype=np.float32)
    conditions[nc:] = net.null
    if nc in (0, r):  # every row alike: the rows are all conditioned, all null, or both in turn
        conditions[:nc] = m_bar[:nc]  # all rows or none
        both = nc > 0 and nu > 0
        f = np.concatenate([features, features]) if both else features
        mix = _f32(1.0 - w, w) if both else None
        return lambda a, tau, coef: net.euler_rows(a, f, tau, conditions, coef, mix)
    cond_rows = np.flatnonzero(has_message)
    uncond_rows = np.flatnonzero(~has_message) if w == 1.0 else np.arange(r)
    conditions[:nc] = m_bar[cond_rows]
    rows = np.concatenate([cond_rows, uncond_rows])
    f = features[rows]

    def step(a: np.ndarray, tau: float, coef: np.ndarray) -> np.ndarray:
        v = net.velocities(a[rows], f, float(np.float32(tau)), conditions)
        u = np.empty_like(a)
        u[uncond_rows] = v[nc:]
        u[cond_rows] = v[:nc] if w == 1.0 else (1.0 - w) * u[cond_rows] + w * v[:nc]
        return a + coef * u
    return step


def shift_plans(net: FastNetwork, previous: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
    """The receding-horizon shift ``[a2..aK, aK]`` of standardised plans [M, K, 2]. With ``phi``
    [M] (the current observations' heading from the goal direction; ``InferenceConfig.rereference_plans``)
    the headings are re-expressed in the current ego frame: ``psi'_k = phi + (psi_(k+1) - psi_1)``,
    the plan's turns kept relative to the heading the agent actually has now (nothing to do in the
    ``"raw"`` action space, whose heading changes are relative already)."""
    shifted = np.concatenate([previous[:, 1:], previous[:, -1:]], axis=1)
    if phi is None or net.raw_actions:
        return shifted
    mean, std = net.action_mean[1], net.action_std[1]
    psi = shifted[..., 1] * std + mean                                   # [M, K] rad
    psi_first = previous[:, 0, 1] * std + mean                           # [M]
    out = shifted.copy()
    out[..., 1] = (np.asarray(phi, np.float32)[:, None] + (psi - psi_first[:, None]) - mean) / std
    return out


def plan_step(net: FastNetwork, inference, features: np.ndarray, m_bar: np.ndarray, has_message: np.ndarray,
              previous: np.ndarray, has_plan: np.ndarray, noise: np.ndarray, keep: np.ndarray,
              phi: np.ndarray | None = None) -> np.ndarray:
    """One receding-horizon decision of M agents (paper Eqs. 16-18; any mix of first and later
    steps). features [M, F]; m_bar [M, d_c]; has_message, has_plan, keep [M] bool (keep: execute
    the shifted plan unrefined); previous [M, K, 2] standardised plans; noise [M, K, 2] the
    decisions' starting noise, already scaled; phi [M] the current heading from the goal direction
    (used when ``inference.rereference_plans``). Returns the new plans [M, K, 2] float32.

    * first decision: S Euler steps of the guided field from tau = 0 (the noise) to 1;
    * later: the previous plan shifted by the executed action ``[a2..aK, aK]``, corrupted to
      ``tau = alpha = 1 - 1/S`` with the noise, one Euler step back to tau = 1;
    * kept: the shifted plan as it is."""
    steps = int(inference.euler_steps)
    alpha = warm_start_alpha(steps, inference.warm_start_tau)
    if not inference.warm_start:  # every refined decision starts from noise
        has_plan = has_plan & keep
    if isinstance(m_bar, HeardPairs) and (len(has_plan) != 1 or (steps > 1 and not has_plan[0])):
        m_bar = m_bar.m_bar(net)  # rows to gather, or S steps from the noise: the aggregation once
    if len(has_plan) == 1:  # one agent (the per-agent form): its one kind of row, from plain bools
        kind = 0 if not has_plan[0] else (2 if keep[0] else 1)
        (cold, n_cold), (warm, n_warm), (kept, n_kept) = [(slice(None), 1) if kind == k else (_NO_ROWS, 0)
                                                          for k in range(3)]
    else:
        cold, n_cold = _rows(~has_plan)
        warm, n_warm = _rows(has_plan & ~keep) if n_cold < len(has_plan) else (_NO_ROWS, 0)
        kept, n_kept = _rows(keep) if n_cold + n_warm < len(has_plan) else (_NO_ROWS, 0)
    # (with alpha = 0, S = 1, a refined decision starts from the noise alone: no shift needed)
    shifted = shift_plans(net, previous, phi if inference.rereference_plans else None) \
        if n_kept or (n_warm and alpha != 0.0) else None
    w, m = inference.guidance_weight, len(previous)
    out = None if m in (n_cold, n_warm, n_kept) else np.empty_like(previous)  # None: one kind of row
    if n_cold:
        step = guided_step(net, w, features[cold], _rows_of(m_bar, cold), has_message[cold])
        a, dt = noise[cold], 1.0 / steps
        coef = _f32(dt)
        for k in range(steps):
            a = step(a, k * dt, coef)
        if out is None:
            return a
        out[cold] = a
    if n_warm:
        step = guided_step(net, w, features[warm], _rows_of(m_bar, warm), has_message[warm])
        start = noise[warm] if alpha == 0.0 else \
            np.float32(alpha) * shifted[warm] + np.float32(1.0 - alpha) * noise[warm]
        refined = step(start, alpha, _f32(1.0 - alpha))
        if out is None:
            return refined
        out[warm] = refined
    if out is None:
        return shifted
    if n_kept:
        out[kept] = shifted[kept]
    return out


@functools.lru_cache(maxsize=64)
def _f32(*values: float) -> np.ndarray:
    """A read-only float32 array of a few constants (a step's coefficient, the guidance mix), made
    once per value instead of once per decision."""
    out = np.array(values, dtype=np.float32)
    out.flags.writeable = False
    return out


def _rows_of(m_bar, rows):
    """m_bar [M, d_c] at rows; a :class:`HeardPairs` (one agent, whose one row is taken) as it is."""
    return m_bar if isinstance(m_bar, HeardPairs) else m_bar[rows]


def _rows(mask: np.ndarray) -> tuple[np.ndarray | slice, int]:
    """The rows where mask [M] holds, as an index (a slice when they are all rows: no gathering)
    and their count."""
    count = int(np.count_nonzero(mask))
    if count == len(mask):
        return slice(None), count
    return (np.flatnonzero(mask) if count else _NO_ROWS), count


_NO_ROWS = np.zeros(0, dtype=np.int64)
_HEARD_ONE = np.ones(1, dtype=bool)  # the per-agent form's "heard someone" (read-only: shared)
_HEARD_ONE.flags.writeable = False
