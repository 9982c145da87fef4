"""Counter-based randomness for the learned policy: the same numbers in every form.

A decision's starting noise is a pure function of ``(seed, episode, agent, decision)``, and a
message link's loss draw of ``(seed, episode, step, receiver, sender)``. Nothing depends on
how episodes are batched, chunked over workers, or dropped from a batch once they end, so the
batched evaluator (thousands of agents at once), one episode alone, and one agent's process in
the runtime draw the very same numbers, and a whole batch's draws are a handful of NumPy calls
instead of one generator call per agent.

The mixer is SplitMix64's finaliser (a bijection on 64-bit words with good avalanche), chained
over the key's parts; uniforms take the top 53 bits; normals come by Box-Muller in float64 and
are returned as float32.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_ROOT = np.uint64(0x243F6A8885A308D3)


def _mix(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on a uint64 array (wrapping arithmetic)."""
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def hash_words(*parts) -> np.ndarray:
    """Chain ``parts`` (integer arrays, broadcast together; negative ints wrap) into uint64 words."""
    with np.errstate(over="ignore"):
        h = np.asarray(_ROOT, dtype=np.uint64)
        for p in parts:
            word = np.asarray(p).astype(np.int64).astype(np.uint64)
            h = _mix(h ^ (word + _GOLDEN))
    return h


def uniforms(words: np.ndarray) -> np.ndarray:
    """uint64 words -> float64 uniforms in the open interval (0, 1), same shape."""
    return ((words >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def _seed_words(seed, *trailing: int) -> np.ndarray:
    """A seed (int, or one per episode [B]) as the first word of a key, shaped [1 or B, *trailing ones]."""
    return (np.asarray(seed, dtype=np.int64) & 0xFFFFFFFFFFFF).reshape((-1,) + (1,) * len(trailing))


def agent_keys(seed, episodes, agents) -> np.ndarray:
    """The noise key of each agent: seed (int, or [B]: each episode's), episodes [B] and agents [N]
    -> uint64 [B, N]."""
    e = np.asarray(episodes, dtype=np.int64).reshape(-1, 1)
    a = np.asarray(agents, dtype=np.int64).reshape(1, -1)
    return hash_words(_seed_words(seed, 1), e, a)


def plan_noise(keys: np.ndarray, counters: np.ndarray, horizon: int, action_dim: int = 2) -> np.ndarray:
    """Standard normal starting noise of one decision per row.

    keys [M] uint64 (:func:`agent_keys`), counters [M] int (the agent's how-many-th draw) ->
    [M, horizon, action_dim] float32. Row r depends on (keys[r], counters[r]) alone."""
    keys = np.asarray(keys, dtype=np.uint64).reshape(-1)
    counters = np.asarray(counters, dtype=np.int64).reshape(-1)
    size = horizon * action_dim
    half = (size + 1) // 2
    with np.errstate(over="ignore"):
        words = hash_words(keys[:, None], counters[:, None], np.arange(2 * half)[None, :])
    u = uniforms(words)
    radius = np.sqrt(-2.0 * np.log(u[:, :half]))
    angle = (2.0 * np.pi) * u[:, half:]
    normals = np.concatenate([radius * np.cos(angle), radius * np.sin(angle)], axis=1)[:, :size]
    return normals.astype(np.float32).reshape(len(keys), horizon, action_dim)


def link_uniforms(seed, episodes, step: int, num_agents: int) -> np.ndarray:
    """One uniform per (episode, receiver, sender) message of a step: seed (int, or [B]: each
    episode's), episodes [B] -> [B, N, N]."""
    n = int(num_agents)
    e = np.asarray(episodes, dtype=np.int64).reshape(-1, 1, 1)
    i = np.arange(n).reshape(1, n, 1)
    j = np.arange(n).reshape(1, 1, n)
    return uniforms(hash_words(_seed_words(seed, 1, 1), 0x4C494E4B, e, int(step), i, j))


class NoiseStream:
    """One agent's decisions' noise, drawn a block at a time (the per-agent form's source):
    ``next()`` -> [K, 2] float32, the same as :func:`plan_noise` for that agent and counter, times
    ``scale`` (the block is scaled as it is drawn: the same float32 products as scaling each row)."""

    BLOCK = 64

    def __init__(self, seed: int, episode: int, agent: int, horizon: int, action_dim: int = 2,
                 scale: float = 1.0) -> None:
        self.key = agent_keys(seed, [episode], [agent])[0, 0]
        self.horizon, self.action_dim = int(horizon), int(action_dim)
        self.scale = None if scale == 1.0 else np.float32(scale)
        self.count = 0
        self._block = np.empty((0, self.horizon, self.action_dim), np.float32)
        self._block_start = 0

    def next_row(self) -> np.ndarray:
        """The next draw as a [1, K, 2] view (one row of a batch)."""
        offset = self.count - self._block_start
        if offset >= len(self._block):
            self._block_start = self.count
            counters = np.arange(self.count, self.count + self.BLOCK)
            self._block = plan_noise(np.full(self.BLOCK, self.key, dtype=np.uint64), counters,
                                     self.horizon, self.action_dim)
            if self.scale is not None:
                self._block *= self.scale
            offset = 0
        self.count += 1
        return self._block[offset:offset + 1]

    def next(self) -> np.ndarray:
        return self.next_row()[0]
