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
