"""How many threads numerical work may use: torch's intra-op pool and NumPy's BLAS, set together.

Inference runs NumPy matrix products (OpenBLAS) with torch's fused element-wise kernels
(:mod:`commgen_swarm.model.fast`), so both pools matter; two processes on two cores must each use
one thread, or their spinning threads slow each other down many times over.
"""

from __future__ import annotations

import os


def set_compute_threads(threads: int) -> None:
    """Use ``threads`` threads for torch and for NumPy's BLAS in this process from now on (and in
    children that import torch later: OMP_NUM_THREADS)."""
    threads = max(1, int(threads))
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    threadpool_limits(limits=threads, user_api="blas")
