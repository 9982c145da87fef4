"""commgen-swarm: decentralised collision avoidance with a communication-conditioned flow policy.

    from commgen_swarm import local_observations   # the paper's 8-number observation
    from commgen_swarm import SwarmPolicy          # the learned policy (imports torch lazily)
"""

import os

# Our arrays are tiny ([N, 8], a few hundred-wide MLPs): multi-threaded BLAS only thrashes when a
# swarm of processes shares a few cores (measured: 2x slower SA-CADRL decisions). Users can still
# override it by setting the variable themselves before the import.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# torch's OpenMP threads spin ~300,000 times waiting for work before they sleep: beside any other
# busy process on few cores a 2-thread training step then fell from ~19 to 0.25 steps/s. 1,000
# spins keep the idle speed (measured level) and 8 steps/s under such a load (docs/BENCHMARKS.md).
# Read when torch loads its OpenMP runtime, so it must be set before torch is first imported.
os.environ.setdefault("GOMP_SPINCOUNT", "1000")

from commgen_swarm.observation import local_observations  # noqa: E402

__all__ = ["local_observations", "SwarmPolicy"]


def __getattr__(name: str):
    # lazy, so `import commgen_swarm` does not pull in torch
    if name == "SwarmPolicy":
        from commgen_swarm.model.policy import SwarmPolicy

        return SwarmPolicy
    raise AttributeError(f"module 'commgen_swarm' has no attribute {name!r}")
