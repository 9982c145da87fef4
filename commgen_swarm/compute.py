"""How many threads numerical work may use: torch's intra-op pool and NumPy's BLAS, set together.

Inference runs NumPy matrix products (OpenBLAS) (:mod:`commgen_swarm.model.fast`) and training
runs torch, so both pools matter. Never give both more than one thread in
a process that runs inference: they take turns and each spins while the other works (batched
evaluation at N=8 on 2 cores: 14.5k agent-steps/s with 1 + 1 threads, 15.9k with BLAS 2 and
torch 1, 5.0k with 2 + 2). Two processes on two cores must each use one thread of each.
"""

from __future__ import annotations

import os


def set_compute_threads(threads: int, blas_threads: int | None = None) -> None:
    """Use ``threads`` threads for torch and ``blas_threads`` (default: the same) for NumPy's BLAS
    in this process from now on (and in children that import torch later: OMP_NUM_THREADS)."""
    threads = max(1, int(threads))
    blas = threads if blas_threads is None else max(1, int(blas_threads))
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    threadpool_limits(limits=blas, user_api="blas")


def one_thread_per_process() -> None:
    """A runtime process (an agent, the world) does its numerical work on its own thread: BLAS
    one thread, and torch one if it is loaded (never imported here). ``OPENBLAS_NUM_THREADS=1``
    (set by ``import commgen_swarm``) is too late when NumPy was imported first, as a script or
    pytest may do: then every forked agent kept OpenBLAS's pool of one thread per core, whose
    threads spin while they wait. Measured on 2 busy cores: a learned agent's decision with 63
    messages took 16 ms of CPU with the pool, 1.3 ms without (31 messages: 0.9 ms either way)."""
    import sys

    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
