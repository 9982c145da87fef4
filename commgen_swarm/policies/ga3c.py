"""GA3C-CADRL, a second privileged expert, from the pretrained weights in ``gym-collision-avoidance``.

The package ships the LSTM policy network of Everett et al. (IROS 2018, "GA3C-CADRL-10" in the
package's evaluation suite) as a TensorFlow 1 checkpoint, ``envs/policies/GA3C_CADRL/checkpoints/
IROS18/network_01900000``. We read its weights with our own checkpoint reader
(:mod:`commgen_swarm.tf_checkpoint`) and run the network in numpy, so TensorFlow is not needed.

The network (as built in the checkpoint's graph), for one agent's observation vector ``x`` [138]:

* ``x = [n, d_goal, heading_ego, v_pref, radius, s_1 .. s_19]`` with ``s_k`` [7] the other agents'
  states ``[p_par, p_orth, v_par, v_orth, r_other, r + r_other, surface distance]`` in the agent's
  goal frame (x-axis towards the goal), zero-padded after the ``n`` observed ones;
* normalised as ``(x - OBS_MEAN) / OBS_STD`` (the constants the graph embeds);
* an LSTM (64 units, forget-gate bias 1) runs over ``s_1 .. s_n``; its last hidden state joins the
  4 normalised host values, then three ReLU layers (256 each) and the 11-way policy head;
* the agent takes the argmax action ``(speed fraction, heading change)`` -> ``[fraction * v_pref,
  heading change]``, exactly as the package's ``GA3CCADRLPolicy.find_next_action`` does.

The observation follows the package's ``OtherAgentsStatesSensor`` with the settings of its
GA3C-CADRL-10 evaluation (``agent_sorting_method="closest_last"``, 19 agents observed): the 19
nearest other agents (surface distance rounded to cm, ties by lateral offset; done agents included,
they stay obstacles) are fed farthest first, nearest last, with their current velocities.

The package is an optional dependency (``pip install --no-deps gym-collision-avoidance==0.0.3
gym==0.26.2``); without it :func:`checkpoint_prefix` raises an ImportError that says how to install it.
"""

from __future__ import annotations

import importlib.util
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commgen_swarm.agent_model import AgentLimits, wrap_angle
from commgen_swarm.simulator import SimConfig, WorldState
from commgen_swarm.tf_checkpoint import read_checkpoint

MAX_OBSERVED = 19
"""Other agents the network's input has room for."""
HOST_SIZE = 4
OTHER_SIZE = 7
OBS_SIZE = 1 + HOST_SIZE + MAX_OBSERVED * OTHER_SIZE  # 138
LSTM_UNITS = 64
FORGET_BIAS = 1.0

CHECKPOINT = Path("envs", "policies", "GA3C_CADRL", "checkpoints", "IROS18", "network_01900000")
"""The checkpoint prefix inside the gym_collision_avoidance package (the one its GA3C-CADRL-10 loads)."""

# Normalisation of the observation vector, the constants embedded in the checkpoint's graph (the
# package's config.py lists the same per field, except a mean of 1 for n, which the network only
# uses raw, as the LSTM's sequence length): [n, d_goal, heading_ego, v_pref, radius] then per other
# agent [p_par, p_orth, v_par, v_orth, r_other, r + r_other, surface distance].
HOST_MEAN = np.array([0.0, 0.0, 0.0, 1.0, 0.5], dtype=np.float32)
HOST_STD = np.array([1.0, 5.0, 3.14, 1.0, 1.0], dtype=np.float32)
OTHER_MEAN = np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 1.0], dtype=np.float32)
OTHER_STD = np.array([5.0, 5.0, 1.0, 1.0, 1.0, 5.0, 1.0], dtype=np.float32)
OBS_MEAN = np.concatenate([HOST_MEAN, np.tile(OTHER_MEAN, MAX_OBSERVED)])
OBS_STD = np.concatenate([HOST_STD, np.tile(OTHER_STD, MAX_OBSERVED)])

# The 11 discrete actions (speed fraction of v_pref, heading change in rad), in the network's order.
ACTIONS = np.array(
    [(1.0, h) for h in (-math.pi / 6, -math.pi / 12, 0.0, math.pi / 12, math.pi / 6)]
    + [(0.5, h) for h in (-math.pi / 6, 0.0, math.pi / 6)]
    + [(0.0, h) for h in (-math.pi / 6, 0.0, math.pi / 6)]
)

INSTALL_HINT = (
    "GA3C-CADRL needs the package gym-collision-avoidance (for its pretrained checkpoint): "
    "pip install --no-deps gym-collision-avoidance==0.0.3 gym==0.26.2 "
    "(or run scripts/install.sh)"
)

_WEIGHTS_LOCK = threading.Lock()
_WEIGHTS_CACHE: dict[str, "GA3CWeights"] = {}


# =========================================================================== weights
WEIGHT_VARIABLES = {
    # GA3CWeights field -> checkpoint variable (the value head logits_v and Adam slots are not used)
    "lstm_kernel": "rnn/lstm_cell/kernel:0", "lstm_bias": "rnn/lstm_cell/bias:0",
    "layer1_kernel": "layer1/kernel:0", "layer1_bias": "layer1/bias:0",
    "layer2_kernel": "layer2/kernel:0", "layer2_bias": "layer2/bias:0",
    "fc1_kernel": "fullyconnected1/kernel:0", "fc1_bias": "fullyconnected1/bias:0",
    "logits_kernel": "logits_p/kernel:0", "logits_bias": "logits_p/bias:0",
}


@dataclass(frozen=True)
class GA3CWeights:
    """The policy network's parameters (float32; kernels are [inputs, outputs])."""

    lstm_kernel: np.ndarray  # [7 + 64, 4 * 64], gates (input, candidate, forget, output)
    lstm_bias: np.ndarray    # [256]
    layer1_kernel: np.ndarray  # [4 + 64, 256]
    layer1_bias: np.ndarray
    layer2_kernel: np.ndarray  # [256, 256]
    layer2_bias: np.ndarray
    fc1_kernel: np.ndarray     # [256, 256]
    fc1_bias: np.ndarray
    logits_kernel: np.ndarray  # [256, 11]
    logits_bias: np.ndarray

    @classmethod
    def from_checkpoint(cls, prefix: str | Path) -> "GA3CWeights":
        arrays = read_checkpoint(prefix, names=WEIGHT_VARIABLES.values())
        return cls(**{field: arrays[var] for field, var in WEIGHT_VARIABLES.items()})


def checkpoint_prefix() -> Path:
    """Path prefix of the pretrained checkpoint shipped by gym-collision-avoidance.

    Found without importing the package (which would import gym). ImportError when the package is
    missing, FileNotFoundError when it lacks the checkpoint."""
    spec = importlib.util.find_spec("gym_collision_avoidance")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(INSTALL_HINT)
    prefix = Path(list(spec.submodule_search_locations)[0]) / CHECKPOINT
    if not Path(f"{prefix}.index").is_file():
        raise FileNotFoundError(f"gym-collision-avoidance has no GA3C-CADRL checkpoint at {prefix}.index")
    return prefix


def load_weights() -> GA3CWeights:
    """The pretrained GA3C-CADRL weights (read once per process)."""
    with _WEIGHTS_LOCK:
        if "IROS18" not in _WEIGHTS_CACHE:
            _WEIGHTS_CACHE["IROS18"] = GA3CWeights.from_checkpoint(checkpoint_prefix())
        return _WEIGHTS_CACHE["IROS18"]


# =========================================================================== network
def sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)  # = 1 / (1 + exp(-x)), without overflow warnings


def relu_dense(x: np.ndarray, kernel: np.ndarray, bias: np.ndarray) -> np.ndarray:
    return np.maximum(x @ kernel + bias, 0.0)


def lstm_last_hidden(w: GA3CWeights, sequence: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Final LSTM hidden state of each sequence.

    sequence: [M, T, 7] normalised other-agent states; lengths: [M] ints (steps past a sequence's
    length leave its state unchanged; length 0 gives zeros) -> [M, 64].
    """
    m = sequence.shape[0]
    h = np.zeros((m, LSTM_UNITS), dtype=np.float32)
    c = np.zeros((m, LSTM_UNITS), dtype=np.float32)
    for t in range(int(lengths.max(initial=0))):
        gates = np.concatenate([sequence[:, t], h], axis=1) @ w.lstm_kernel + w.lstm_bias
        i, j, f, o = np.split(gates, 4, axis=1)
        c_new = c * sigmoid(f + FORGET_BIAS) + sigmoid(i) * np.tanh(j)
        h_new = np.tanh(c_new) * sigmoid(o)
        running = (t < lengths)[:, None]
        c, h = np.where(running, c_new, c), np.where(running, h_new, h)
    return h


def policy_logits(w: GA3CWeights, obs: np.ndarray) -> np.ndarray:
    """Unnormalised action scores. obs: [M, 138] raw observation vectors -> [M, 11].

    Computed in float32 like the reference graph (its input placeholder is float32)."""
    x = np.asarray(obs, dtype=np.float32)
    if x.ndim != 2 or x.shape[1] != OBS_SIZE:
        raise ValueError(f"obs must be [M, {OBS_SIZE}], got {x.shape}")
    lengths = x[:, 0].astype(np.int32)  # the graph casts the raw count (truncating)
    z = (x - OBS_MEAN) / OBS_STD
    host = z[:, 1:1 + HOST_SIZE]
    others = z[:, 1 + HOST_SIZE:].reshape(-1, MAX_OBSERVED, OTHER_SIZE)
    hidden = np.concatenate([host, lstm_last_hidden(w, others, lengths)], axis=1)
    hidden = relu_dense(hidden, w.layer1_kernel, w.layer1_bias)
    hidden = relu_dense(hidden, w.layer2_kernel, w.layer2_bias)
    hidden = relu_dense(hidden, w.fc1_kernel, w.fc1_bias)
    return hidden @ w.logits_kernel + w.logits_bias


def action_probabilities(w: GA3CWeights, obs: np.ndarray) -> np.ndarray:
    """Softmax of :func:`policy_logits`: [M, 138] -> [M, 11] (the reference's ``predict_p``)."""
    logits = policy_logits(w, obs)
    e = np.exp(logits - logits.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


# =========================================================================== observation
def goal_frame(position: np.ndarray, goal: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(distance to goal, unit x-axis towards the goal, y-axis) of one agent: [2] vectors."""
    to_goal = goal - position
    dist = math.hypot(to_goal[0], to_goal[1])
    e_par = to_goal / dist if dist > 1e-8 else to_goal
    return dist, e_par, np.array([-e_par[1], e_par[0]])


def observed_order(surface: np.ndarray, lateral: np.ndarray, candidates: np.ndarray) -> list[int]:
    """Which other agents the network sees and in what order (the sensor's "closest_last").

    surface, lateral: [K] surface distance and lateral offset of the candidates [K] (agent indices).
    Keeps the MAX_OBSERVED nearest (distance rounded to cm, then lateral offset, then index), fed
    farthest first so the nearest agent is the LSTM's last input."""
    keyed = [(round(float(d), 2), float(y), int(j)) for d, y, j in zip(surface, lateral, candidates)]
    nearest = sorted(keyed, key=lambda k: (k[0], k[1]))[:MAX_OBSERVED]
    return [j for _, _, j in sorted(nearest, key=lambda k: (-k[0], k[1]))]


def observation_vector(state: WorldState, b: int, i: int) -> np.ndarray:
    """The raw (unnormalised) GA3C-CADRL observation of agent i of episode b: [138] float64."""
    s = state
    pos, r = s.position[b, i], s.radius[b, i]
    dist_goal, e_par, e_orth = goal_frame(pos, s.goal[b, i])
    heading_ego = float(wrap_angle(s.heading[b, i] - math.atan2(e_par[1], e_par[0])))
    others = np.array([j for j in range(s.num_agents) if j != i], dtype=np.int64)
    rel = s.position[b, others] - pos                               # [K, 2]
    surface = np.linalg.norm(rel, axis=1) - r - s.radius[b, others]
    order = observed_order(surface, rel @ e_orth, others) if others.size else []
    obs = np.zeros(OBS_SIZE)
    obs[:1 + HOST_SIZE] = [len(order), dist_goal, heading_ego, s.pref_speed[b, i], r]
    if order:
        sel = np.asarray(order)
        rel_sel, vel_sel = s.position[b, sel] - pos, s.velocity[b, sel]
        states = np.stack([
            rel_sel @ e_par, rel_sel @ e_orth, vel_sel @ e_par, vel_sel @ e_orth,
            s.radius[b, sel], r + s.radius[b, sel],
            np.linalg.norm(rel_sel, axis=1) - r - s.radius[b, sel],
        ], axis=1)                                                  # [n, 7]
        obs[1 + HOST_SIZE:1 + HOST_SIZE + states.size] = states.ravel()
    return obs


def commands_from_actions(action_index: np.ndarray, pref_speed: np.ndarray, limits: AgentLimits) -> np.ndarray:
    """Discrete action indices [M] and preferred speeds [M] -> [M, 2] (speed, heading change),
    clipped to the agent model (GA3C turns at most pi/6 per step)."""
    fraction, turn = ACTIONS[action_index, 0], ACTIONS[action_index, 1]
    return limits.clip(np.stack([fraction * pref_speed, turn], axis=-1), pref_speed)


# =========================================================================== policy
class GA3CPolicy:
    """Privileged GA3C-CADRL expert over the batched world state (one network call per step for
    all the agents it drives)."""

    name = "ga3c"
    privileged = True

    def __init__(self) -> None:
        self.weights = load_weights()
        self.limits = AgentLimits()

    def reset(self, state: WorldState, controlled: np.ndarray, config: SimConfig) -> None:
        self.limits = config.limits

    def act(self, state: WorldState, controlled: np.ndarray) -> np.ndarray:
        out = np.zeros(state.position.shape)
        todo = np.argwhere(controlled & state.active)
        if todo.size == 0:
            return out
        bs, idx = todo[:, 0], todo[:, 1]
        obs = np.stack([observation_vector(state, int(b), int(i)) for b, i in todo])  # [M, 138]
        choice = np.argmax(action_probabilities(self.weights, obs), axis=1)
        out[bs, idx] = commands_from_actions(choice, state.pref_speed[bs, idx], self.limits)
        return out
