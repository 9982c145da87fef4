"""Communication and message passing (paper Section III-A, Eqs. 5-8).

Shapes: B episodes (scenes), N agents, d_m message size, d_c token size.

* message encoder      ``m_i = M(o_i)``                      obs features [B, N, F] -> [B, N, d_m]
* interaction encoder  ``z_ij = I(m_i, m_j)``                -> [B, N, N, d_c] (i receives from j)
* compatibility        ``alpha_ij = alpha(m_i, m_j)``        -> [B, N, N]
* aggregation          ``w_ij = softmax_j(alpha_ij)`` over the peers i actually received (self
  masked), ``m_bar_i = sum_j w_ij z_ij``                      -> [B, N, d_c]

Pair geometry (``ModelConfig.pair_geometry``, default on): a message also carries the sender's raw
8-number observation, ``m_i = [M(o_i), o_i]``, and I and alpha see, besides the two learned parts,
rotation-invariant features of the ordered pair computed from the two observations
(:func:`pair_geometry`). When i and j are each other's nearest neighbours these are exact: the
rotation between the two ego frames follows from ``p_i`` (j seen by i) and ``p_j`` (i seen by j),
which puts j's heading, goal and radius in i's frame, and the consistency residuals are zero,
which lets alpha find that peer. Nothing global is used; it is only a function of (m_i, m_j).

An agent that received no message gets ``m_bar_i = 0`` and ``has_message_i = False``; the policy
then uses the unconditional embedding (the paper's null symbol) instead of ``m_bar_i``: receiving
nothing is treated exactly as acting independently. All modules are shared across agents and
pairs, so the aggregate is permutation-equivariant and works for any N.
"""

from __future__ import annotations

import torch
from torch import nn

from commgen_swarm.model.arrays import ops_of
from commgen_swarm.model.config import ModelConfig
from commgen_swarm.model.normalization import FEATURE_DIM


RAW_DIM = 8
PAIR_FEATURE_DIM = 13
POSE_DIM = 5
"""``ModelConfig.message_pose``: the sender's pose in a frame every agent shares,
``[p_x, p_y, heading, v_x, v_y]`` (commgen_swarm.observation.shared_pose), after its raw observation."""
POSE_FEATURE_DIM = 9
RELAY_FEATURE_DIM = 5
MATCH_FEATURE_DIM = 2


def raw_dim(config: ModelConfig) -> int:
    """Width of the raw input a message carries after its learned part: 0, 8 (pair geometry) or
    13 (pair geometry and the shared-frame pose)."""
    if not config.pair_geometry:
        return 0
    return RAW_DIM + (POSE_DIM if config.message_pose else 0)


def pair_feature_dim(config: ModelConfig) -> int:
    """Pair features I and alpha see besides the two learned messages."""
    if not config.pair_geometry:
        return 0
    return (PAIR_FEATURE_DIM + (POSE_FEATURE_DIM if config.message_pose else 0)
            + (RELAY_FEATURE_DIM if config.relay_neighbours else 0)
            + (MATCH_FEATURE_DIM if config.neighbour_match else 0))


def pair_geometry(o_i, o_j, relay: bool = False, match: bool = False):
    """Features of the ordered pair (receiver i, sender j) from their raw observations [..., 8]
    (broadcastable; NumPy arrays, torch tensors, or one pair as two 8-float lists) -> [..., 13]
    (with the shared-frame pose after each observation, [..., 13] -> [..., 22]: :func:`pose_geometry`;
    and ``relay``, 5 more: :func:`relay_geometry`; ``match``, 2 more: :func:`match_geometry`):

    ``[|p_i| - |p_j|, |v_i| - |v_j|, |v_i + R v_j|, cos t, sin t, cos(t + phi_j), sin(t + phi_j),
    g_x / 5, g_y / 5, r_j, v_pref_j, d_j / 5, |p_i| / 5]``

    with p, v the nearest-neighbour blocks, ``t = angle(p_i) - angle(-p_j)`` the rotation from
    j's ego frame to i's (exact if they are mutual nearest neighbours, then the first three are
    0), and g = p_i + d_j (cos t, sin t) j's goal in i's frame."""
    xp = ops_of(o_i)
    cols_i, cols_j = xp.columns(o_i), xp.columns(o_j)
    _, _, _, _, p_ix, p_iy, v_ix, v_iy = cols_i[:RAW_DIM]
    d_j, phi_j, v_pref_j, r_j, p_jx, p_jy, v_jx, v_jy = cols_j[:RAW_DIM]
    dist_i, dist_j = xp.norm2(p_ix, p_iy), xp.norm2(p_jx, p_jy)
    t = xp.atan2(p_iy, p_ix) - xp.atan2(-p_jy, -p_jx)
    c, s = xp.cos(t), xp.sin(t)
    rv_x = c * v_jx - s * v_jy
    rv_y = s * v_jx + c * v_jy
    v_res = xp.sqrt((v_ix + rv_x) ** 2 + (v_iy + rv_y) ** 2)
    heading_j = t + phi_j
    features = [
        dist_i - dist_j, xp.norm2(v_ix, v_iy) - xp.norm2(v_jx, v_jy), v_res,
        c, s, xp.cos(heading_j), xp.sin(heading_j), (p_ix + d_j * c) / 5.0, (p_iy + d_j * s) / 5.0,
        r_j, v_pref_j, d_j / 5.0, dist_i / 5.0,
    ]
    if len(cols_i) > RAW_DIM:
        features += pose_geometry(xp, cols_i, cols_j)
        if relay:
            features += relay_geometry(xp, cols_i, cols_j)
        if match:
            features += match_geometry(xp, cols_i, cols_j)
    return xp.stack(features)


def match_geometry(xp, cols_i, cols_j) -> list:
    """``ModelConfig.neighbour_match`` (beyond the paper): is the sender j the neighbour the
    receiver i observes? 2 columns from i's observation and the two poses:

    ``[e / 5, exp(-10 e)]``, e = |p_obs - dp| (m)

    p_obs the observed neighbour's position (o_i's ``p_par, p_perp``) and dp = p_j - p_i in i's ego
    frame: e is 0 when j is the agent i sees (up to sensing noise), so a receiver that sees a
    neighbour none of whose senders match knows it does not talk (a non-cooperative agent, or a
    lost message)."""
    _, phi_i = cols_i[:2]
    p_x, p_y = cols_i[4:6]
    x_i, y_i, h_i = cols_i[RAW_DIM:RAW_DIM + 3]
    x_j, y_j = cols_j[RAW_DIM:RAW_DIM + 2]
    frame = h_i - phi_i
    c, s = xp.cos(frame), xp.sin(frame)
    dx, dy = x_j - x_i, y_j - y_i
    e = xp.norm2(p_x - (c * dx + s * dy), p_y - (c * dy - s * dx))
    return [e / 5.0, xp.exp(-10.0 * e)]


def extrapolate_held(messages, ages, message_dim: int, dt: float):
    """``InferenceConfig.held_pose_dt``: held messages [..., k, d_m] (float32, changed in place) of
    ages [..., k] steps have their shared-frame position moved on by their velocity x age x dt
    (constant velocity); the same arithmetic in the batched and the per-agent forms."""
    at = message_dim + RAW_DIM  # the pose: [x, y, heading, v_x, v_y]
    messages[..., at:at + 2] += messages[..., at + 3:at + 5] * (ages * dt)[..., None]
    return messages


def relay_geometry(xp, cols_i, cols_j) -> list:
    """``ModelConfig.relay_neighbours`` (beyond the paper): where the sender's nearest neighbour
    is, from the sender's observation of it and the two poses, in i's ego frame, 5 columns:

    ``[q_par / 5, q_perp / 5, w_par, w_perp, (|q| - r_i) / 5]``

    q = (p_j + R_j p_nb) - p_i the neighbour's position relative to i, w = (v_j + R_j v_nb) - v_i
    its velocity relative to i, with R_j the rotation of j's ego frame into the shared one. This
    tells i about agents j sees, whether or not they talk (non-cooperative agents). A sender with
    no neighbour relays a point 20 m behind itself."""
    _, phi_i, _, r_i = cols_i[:4]
    _, phi_j, _, _, nb_x, nb_y, nv_x, nv_y = cols_j[:RAW_DIM]
    x_i, y_i, h_i, vx_i, vy_i = cols_i[RAW_DIM:RAW_DIM + POSE_DIM]
    x_j, y_j, h_j, vx_j, vy_j = cols_j[RAW_DIM:RAW_DIM + POSE_DIM]
    frame_j = h_j - phi_j
    cj, sj = xp.cos(frame_j), xp.sin(frame_j)
    qx, qy = x_j + cj * nb_x - sj * nb_y - x_i, y_j + sj * nb_x + cj * nb_y - y_i
    wx, wy = vx_j + cj * nv_x - sj * nv_y - vx_i, vy_j + sj * nv_x + cj * nv_y - vy_i
    frame_i = h_i - phi_i
    c, s = xp.cos(frame_i), xp.sin(frame_i)
    return [(c * qx + s * qy) / 5.0, (c * qy - s * qx) / 5.0, c * wx + s * wy, c * wy - s * wx,
            (xp.norm2(qx, qy) - r_i) / 5.0]


def pose_geometry(xp, cols_i, cols_j) -> list:
    """``ModelConfig.message_pose`` (beyond the paper): the pair's exact geometry from the two
    shared-frame poses, in i's ego frame (x-axis to i's goal), 9 columns:

    ``[dp_par / 5, dp_perp / 5, dv_par, dv_perp, cos h, sin h, g_par / 5, g_perp / 5, s / 5]``

    dp = p_j - p_i, dv = v_j - v_i, h = j's heading, g = j's goal relative to p_i, s = the surface
    distance |dp| - r_i - r_j. Only differences of poses enter: the features do not depend on
    where the shared frame's origin is or how it is turned."""
    _, phi_i, _, r_i = cols_i[:4]
    d_j, phi_j, _, r_j = cols_j[:4]
    x_i, y_i, h_i, vx_i, vy_i = cols_i[RAW_DIM:RAW_DIM + POSE_DIM]
    x_j, y_j, h_j, vx_j, vy_j = cols_j[RAW_DIM:RAW_DIM + POSE_DIM]
    frame = h_i - phi_i                      # world angle of i's goal direction
    c, s = xp.cos(frame), xp.sin(frame)
    dx, dy = x_j - x_i, y_j - y_i
    dvx, dvy = vx_j - vx_i, vy_j - vy_i
    goal_angle = h_j - phi_j                 # world angle of j's goal direction
    gx, gy = dx + d_j * xp.cos(goal_angle), dy + d_j * xp.sin(goal_angle)
    rel_heading = h_j - frame
    return [
        (c * dx + s * dy) / 5.0, (c * dy - s * dx) / 5.0, c * dvx + s * dvy, c * dvy - s * dvx,
        xp.cos(rel_heading), xp.sin(rel_heading), (c * gx + s * gy) / 5.0, (c * gy - s * gx) / 5.0,
        (xp.norm2(dx, dy) - r_i - r_j) / 5.0,
    ]


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class MessageEncoder(nn.Module):
    """M: standardised features [..., F] (and raw obs [..., 8]) -> message [..., d_m (+ 8)]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        h = config.comm_hidden
        self.pair_geometry = config.pair_geometry
        self.raw_dim = raw_dim(config)
        self.net = mlp([FEATURE_DIM, h, h, config.message_dim])

    def forward(self, obs_features: torch.Tensor, obs: torch.Tensor | None = None) -> torch.Tensor:
        learned = self.net(obs_features)
        if not self.pair_geometry:
            return learned
        if obs is None or obs.shape[-1] != self.raw_dim:
            raise ValueError(f"messages carry a raw input of {self.raw_dim} numbers (8 observed"
                             f"{' + 5 of shared-frame pose' if self.raw_dim > RAW_DIM else ''}), got "
                             f"{None if obs is None else obs.shape[-1]}")
        return torch.cat([learned, obs.to(learned.dtype)], dim=-1)


class InteractionEncoder(nn.Module):
    """I and alpha: ordered pair (m_i, m_j) -> token z_ij [..., d_c] and score alpha_ij [...]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        h, d = config.comm_hidden, config.message_dim
        self.message_dim, self.pair_geometry = d, config.pair_geometry
        self.relay, self.match = config.relay_neighbours, config.neighbour_match
        width = 2 * d + pair_feature_dim(config)
        self.interaction = mlp([width, h, h, config.comm_dim])
        self.compatibility = mlp([width, h, 1])

    def forward(self, m_i: torch.Tensor, m_j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """m_i, m_j: [..., d_m (+ 8)] (broadcastable) -> (z [..., d_c], alpha [...])."""
        m_i, m_j = torch.broadcast_tensors(m_i, m_j)
        d = self.message_dim
        parts = [m_i[..., :d], m_j[..., :d]]
        if self.pair_geometry:
            parts.append(pair_geometry(m_i[..., d:], m_j[..., d:], self.relay, self.match))
        pair = torch.cat(parts, dim=-1)
        return self.interaction(pair), self.compatibility(pair)[..., 0]

    def first_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The first layers of I and alpha stacked: weight [2h, width], bias [2h]."""
        first_i, first_a = self.interaction[0], self.compatibility[0]
        return torch.cat([first_i.weight, first_a.weight]), torch.cat([first_i.bias, first_a.bias])

    def pooled(self, hidden: torch.Tensor, received: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The rest of I and alpha and the masked softmax pooling (Eqs. 7-8), from the pairs'
        activated first layers hidden [..., P, 2h] and received [..., P] bool ->
        (m_bar [..., d_c], has_message [...]); m_bar is 0 where nothing was received."""
        h = self.interaction[0].out_features
        z_hidden, a_hidden = hidden[..., :h], hidden[..., h:]
        for layer in list(self.interaction)[2:-1]:  # past the first layer and its activation
            z_hidden = layer(z_hidden)
        alpha = a_hidden
        for layer in list(self.compatibility)[2:]:
            alpha = layer(alpha)
        pooled, any_received = aggregate_messages(z_hidden, alpha[..., 0], received)
        last = self.interaction[-1]
        m_bar = pooled @ last.weight.T + last.bias * any_received[..., None].to(pooled.dtype)
        return m_bar, any_received


def aggregate_messages(
    z: torch.Tensor, alpha: torch.Tensor, received: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Masked softmax aggregation (Eqs. 7-8).

    z: [..., N_peers, d_c] tokens z_ij; alpha: [..., N_peers] scores; received: [..., N_peers] bool,
    True where the message of peer j reached i (the caller masks self). Returns
    (m_bar [..., d_c], has_message [...] bool); m_bar is 0 where nothing was received.
    """
    any_received = received.any(dim=-1)
    scores = alpha.masked_fill(~received, float("-inf"))
    # rows with nothing received would be all -inf -> NaN; give them a dummy finite row
    scores = torch.where(any_received[..., None], scores, torch.zeros_like(scores))
    weights = torch.softmax(scores, dim=-1) * received
    m_bar = (weights[..., None] * z).sum(dim=-2)
    return m_bar, any_received


class CommunicationModule(nn.Module):
    """M, I and alpha together: the only part of the decentralised policy that sees peers."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.message_encoder = MessageEncoder(config)
        self.interaction_encoder = InteractionEncoder(config)

    def messages(self, obs_features: torch.Tensor, obs: torch.Tensor | None = None) -> torch.Tensor:
        """features [..., N, F], raw obs [..., N, 8] -> [..., N, d_m (+ 8)]."""
        return self.message_encoder(obs_features, obs)

    def aggregate(self, messages: torch.Tensor, comm_mask: torch.Tensor | None = None,
                  receivers: tuple[torch.Tensor, torch.Tensor] | None = None):
        """messages: [B, N, d_m]; comm_mask: [B, N, N] bool (i receives j), None = everyone hears
        everyone. The diagonal is ignored. receivers: None (every agent) or index tensors
        (episode [M], agent [M]) of the receivers to aggregate for. Returns (m_bar [B, N, d_c],
        has_message [B, N]), or [M, d_c] and [M] for the given receivers.

        Computed in the factored form of I and alpha, which is the same function: their first
        layers are linear in the concatenation ``[m_i, m_j, geometry_ij]``, so the receiver's and
        the sender's parts are computed once per agent and only the pair geometry per pair; the
        last layer of I is linear too, so it is applied once to the attention-weighted sum of its
        hidden layer (the weights sum to one) instead of to every pair's token."""
        b, n, _ = messages.shape
        enc = self.interaction_encoder
        d = enc.message_dim
        learned = messages[..., :d]
        w_first, b_first = enc.first_layer()
        own_part = learned @ w_first[:, :d].T + b_first            # [B, N, 2h]
        peer_part = learned @ w_first[:, d:2 * d].T                # [B, N, 2h]
        eye = torch.eye(n, dtype=torch.bool, device=messages.device)
        if receivers is None:
            received = ~eye.expand(b, n, n)
            if comm_mask is not None:
                received = received & comm_mask.to(torch.bool)
            pre = own_part[:, :, None, :] + peer_part[:, None, :, :]   # [B, N, N, 2h]
            if enc.pair_geometry:
                raw = messages[..., d:]
                pre = pre + pair_geometry(*torch.broadcast_tensors(raw[:, :, None, :], raw[:, None, :, :]), enc.relay, enc.match) @ w_first[:, 2 * d:].T
        else:
            bi, ni = receivers
            received = ~eye[ni]                                         # [M, N]
            if comm_mask is not None:
                received = received & comm_mask[bi, ni].to(torch.bool)
            pre = own_part[bi, ni][:, None, :] + peer_part[bi]           # [M, N, 2h]
            if enc.pair_geometry:
                raw = messages[..., d:]
                pre = pre + pair_geometry(*torch.broadcast_tensors(raw[bi, ni][:, None, :], raw[bi]), enc.relay, enc.match) @ w_first[:, 2 * d:].T
        return enc.pooled(torch.nn.functional.silu(pre), received)

    def forward(self, obs_features: torch.Tensor, obs: torch.Tensor | None = None,
                comm_mask: torch.Tensor | None = None):
        """obs_features [B, N, F], raw obs [B, N, 8] -> (m_bar [B, N, d_c], has_message [B, N])."""
        return self.aggregate(self.messages(obs_features, obs), comm_mask)
