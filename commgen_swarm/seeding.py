"""Deriving one seed per component from a run's seed (the radio relay's per-link loss models).

Light on purpose (no imports), so every process can use it.
"""

SEED_STRIDE = 1_000_003
"""A prime larger than any component index: ``seed * SEED_STRIDE + index`` gives distinct seeds to
the components of one run, and to the same component of runs whose seeds differ."""


def mix_seed(seed: int, index: int) -> int:
    """The seed of component ``index`` (>= 0, < SEED_STRIDE) of a run seeded ``seed``."""
    return int(seed) * SEED_STRIDE + int(index)
