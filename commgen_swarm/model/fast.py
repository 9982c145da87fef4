"""A NumPy copy of the execution-time network for one agent's decision (no torch dispatch).

One decision of the per-agent form (message, aggregation over k received messages, one guided
flow step) is a few dozen small matrix products; torch's per-op overhead dominates at that size,
so :class:`AgentController` runs them here. The arithmetic is the same as the torch modules
(float32), so the per-agent form matches the swarm form to float rounding; the tests check it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from commgen_swarm.model.network import CommGenModel


def _silu(x: np.ndarray) -> np.ndarray:
    return x / (1.0 + np.exp(-x))


def _mlp_weights(seq: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
            for m in seq if isinstance(m, torch.nn.Linear)]


def _run_mlp(layers, x: np.ndarray) -> np.ndarray:
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            x = _silu(x)
    return x


def _layer_norm(x: np.ndarray, w: np.ndarray, b: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    # add.reduce / n is what ndarray.mean computes, without its Python-level wrapper (a third of
    # this function's time at these sizes); the centred values are computed once
    n = x.shape[-1]
    centred = x - np.add.reduce(x, axis=-1, keepdims=True) / n
    var = np.add.reduce(centred * centred, axis=-1, keepdims=True) / n
    return centred / np.sqrt(var + eps) * w + b


def pair_geometry(o_i: np.ndarray, o_j: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`commgen_swarm.model.communication.pair_geometry`: [k, 8] x2 -> [k, 13]."""
    p_i, v_i, p_j, v_j = o_i[:, 4:6], o_i[:, 6:8], o_j[:, 4:6], o_j[:, 6:8]
    dist_i, dist_j = np.sqrt((p_i ** 2).sum(-1)), np.sqrt((p_j ** 2).sum(-1))
    t = np.arctan2(p_i[:, 1], p_i[:, 0]) - np.arctan2(-p_j[:, 1], -p_j[:, 0])
    c, s = np.cos(t), np.sin(t)
    rv_x = c * v_j[:, 0] - s * v_j[:, 1]
    rv_y = s * v_j[:, 0] + c * v_j[:, 1]
    v_res = np.sqrt((v_i[:, 0] + rv_x) ** 2 + (v_i[:, 1] + rv_y) ** 2)
    heading_j = t + o_j[:, 1]
    d_j = o_j[:, 0]
    return np.stack([
        dist_i - dist_j, np.sqrt((v_i ** 2).sum(-1)) - np.sqrt((v_j ** 2).sum(-1)), v_res,
        c, s, np.cos(heading_j), np.sin(heading_j), (p_i[:, 0] + d_j * c) / 5.0, (p_i[:, 1] + d_j * s) / 5.0,
        o_j[:, 3], o_j[:, 2], d_j / 5.0, dist_i / 5.0,
    ], axis=-1).astype(np.float32)


_LOOP_BELOW = 9  # up to this many senders the scalar loop beats NumPy's per-call overhead


def pair_geometry_from(o_i: np.ndarray, o_j: np.ndarray) -> np.ndarray:
    """:func:`pair_geometry` for one receiver: o_i [8], o_j [k, 8] -> [k, 13] float32. The
    receiver's terms are computed once; few senders take a plain-float loop (same formulas)."""
    if o_j.shape[0] >= _LOOP_BELOW:
        return pair_geometry(np.broadcast_to(o_i, o_j.shape), o_j)
    pix, piy, vix, viy = (float(x) for x in o_i[4:8])
    dist_i, speed_i, angle_i = math.sqrt(pix * pix + piy * piy), math.sqrt(vix * vix + viy * viy), math.atan2(piy, pix)
    rows = []
    for d_j, phi_j, vpref_j, r_j, pjx, pjy, vjx, vjy in o_j.tolist():
        t = angle_i - math.atan2(-pjy, -pjx)
        c, s = math.cos(t), math.sin(t)
        rvx, rvy = c * vjx - s * vjy, s * vjx + c * vjy
        rows.append((dist_i - math.sqrt(pjx * pjx + pjy * pjy), speed_i - math.sqrt(vjx * vjx + vjy * vjy),
                     math.sqrt((vix + rvx) ** 2 + (viy + rvy) ** 2), c, s, math.cos(t + phi_j), math.sin(t + phi_j),
                     (pix + d_j * c) / 5.0, (piy + d_j * s) / 5.0, r_j, vpref_j, d_j / 5.0, dist_i / 5.0))
    return np.array(rows, dtype=np.float32).reshape(-1, 13)


class FastNetwork:
    """Execution parameters of a :class:`CommGenModel` as float32 NumPy arrays."""

    def __init__(self, model: CommGenModel) -> None:
        n = model.normalizer
        f32 = lambda t: t.detach().numpy().astype(np.float32).copy()
        self.feature_mean, self.feature_std = f32(n.feature_mean), f32(n.feature_std)
        self.action_mean, self.action_std = f32(n.action_mean), f32(n.action_std)
        comm = model.communication
        self.message_dim = model.config.message_dim
        self.pair = model.config.pair_geometry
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
        half = self.tau_dim // 2
        self.freqs = np.exp(np.arange(half, dtype=np.float32) * np.float32(-math.log(1000.0) / max(half - 1, 1)))

    def features(self, obs: np.ndarray) -> np.ndarray:
        """[8] -> standardised [F] (as normalization.featurize_observation)."""
        o = obs.astype(np.float32)
        d, phi = o[0], o[1]
        dist = np.sqrt(o[4] * o[4] + o[5] * o[5])
        raw = np.array([d, min(d, 2.0), np.cos(phi), np.sin(phi), o[2], o[3], o[4], o[5], dist, o[6], o[7]],
                       dtype=np.float32)
        return (raw - self.feature_mean) / self.feature_std

    def message_of(self, features: np.ndarray, obs: np.ndarray) -> np.ndarray:
        learned = _run_mlp(self.message, features)
        if not self.pair:
            return learned.astype(np.float32)
        return np.concatenate([learned, obs.astype(np.float32)]).astype(np.float32)

    def aggregate(self, own: np.ndarray, received: np.ndarray) -> np.ndarray | None:
        """own [d_m], received [k, d_m] -> m_bar [d_c], or None when k = 0."""
        if received.shape[0] == 0:
            return None
        d = self.message_dim
        mine = np.broadcast_to(own, received.shape)
        parts = [mine[:, :d], received[:, :d]]
        if self.pair:
            parts.append(pair_geometry_from(own[d:], received[:, d:]))
        pair = np.concatenate(parts, axis=-1).astype(np.float32)
        if self.pair_first is not None:
            w_first, b_first, split = self.pair_first
            h = _silu(pair @ w_first + b_first)
            z = _run_mlp(self.interaction[1:], h[:, :split])
            alpha = _run_mlp(self.compatibility[1:], h[:, split:])[:, 0]
        else:
            z = _run_mlp(self.interaction, pair)
            alpha = _run_mlp(self.compatibility, pair)[:, 0]
        w = np.exp(alpha - alpha.max())
        w = w / w.sum()
        return (w[:, None] * z).sum(0)

    def velocity(self, plan: np.ndarray, features: np.ndarray, tau: float, condition: np.ndarray) -> np.ndarray:
        """plan [K, 2], features [F], condition [d_c] -> u [K, 2]."""
        return self.velocities(plan, features, tau, condition[None])[0]

    def velocities(self, plan: np.ndarray, features: np.ndarray, tau: float, conditions: np.ndarray) -> np.ndarray:
        """The field at one point under C conditions in one pass: plan [K, 2], features [F],
        conditions [C, d_c] -> u [C, K, 2] (guidance needs C = 2: the message and the null)."""
        angles = np.float32(100.0) * np.float32(tau) * self.freqs
        x = np.concatenate([plan.reshape(-1), features, np.sin(angles), np.cos(angles)]).astype(np.float32)
        w_in, b_in = self.inp
        split = x.shape[0]
        h = (x @ w_in[:split] + b_in) + conditions.astype(np.float32) @ w_in[split:]   # [C, H]
        for nw, nb, w1, b1, w2, b2 in self.blocks:
            h = h + (_silu(_silu(_layer_norm(h, nw, nb)) @ w1 + b1) @ w2 + b2)
        nw, nb, w, b = self.out
        return (_silu(_layer_norm(h, nw, nb)) @ w + b).reshape(-1, self.horizon, 2)

    def plan_actions(self, plan: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Standardised plan [K, 2] -> [K, 2] float64 [speed, heading change] (unclipped; as
        ``Normalizer.denormalize_actions``, heading changes wrapped to [-pi, pi))."""
        scaled = plan.astype(np.float32) * self.action_std + self.action_mean
        psi = scaled[:, 1].astype(np.float64)
        previous = np.concatenate([[obs[1]], psi[:-1]])
        dtheta = np.remainder(psi - previous + math.pi, 2 * math.pi) - math.pi
        return np.stack([scaled[:, 0].astype(np.float64) * float(obs[2]), dtheta], axis=-1)

    def first_action(self, plan: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Standardised plan [K, 2] -> its first command [speed, heading change] (unclipped)."""
        speed_frac, psi = plan[0] * self.action_std + self.action_mean
        dtheta = (psi - obs[1] + math.pi) % (2 * math.pi) - math.pi
        return np.array([speed_frac * obs[2], dtheta])
