"""How many threads numerical work may use: torch's intra-op pool, NumPy's BLAS and the
inference graphs' (ONNX Runtime), set together.

Training runs torch; inference runs ONNX Runtime graphs and a few NumPy products
(:mod:`commgen_swarm.model.fast`). Never give torch and BLAS both more than one thread in a
process that runs inference: they take turns and each spins while the other works (batched
evaluation at N=8 on 2 cores: 14.5k agent-steps/s with 1 + 1 threads, 15.9k with BLAS 2 and
torch 1, 5.0k with 2 + 2). The inference graphs' threads do not spin (they sleep between
calls), so they may have more (:func:`inference_threads`); two processes on two cores must each
use one thread of each.
"""

from __future__ import annotations

import os


INFERENCE_THREADS_VARIABLE = "COMMGEN_INFERENCE_THREADS"


def inference_threads() -> int:
    """Threads a large batch of the inference graphs and the batched pair products may use in
    this process (``COMMGEN_INFERENCE_THREADS``, default 1): read when a network's graphs are
    built (:class:`~commgen_swarm.model.fast.FastNetwork`), so set it before. Results do not
    depend on it (a row's numbers never depend on how the work is split; tested)."""
    try:
        return max(1, int(os.environ.get(INFERENCE_THREADS_VARIABLE, "1")))
    except ValueError:
        raise ValueError(f"{INFERENCE_THREADS_VARIABLE} must be a whole number of threads, "
                         f"got {os.environ[INFERENCE_THREADS_VARIABLE]!r}") from None


def set_compute_threads(threads: int, blas_threads: int | None = None,
                        inference_threads: int | None = None) -> None:
    """Use ``threads`` threads for torch, ``blas_threads`` (default: the same) for NumPy's BLAS
    and ``inference_threads`` (default: the same) for the inference graphs built from now on, in
    this process (and in children: OMP_NUM_THREADS, COMMGEN_INFERENCE_THREADS)."""
    threads = max(1, int(threads))
    blas = threads if blas_threads is None else max(1, int(blas_threads))
    os.environ["OMP_NUM_THREADS"] = str(threads)
    os.environ[INFERENCE_THREADS_VARIABLE] = str(threads if inference_threads is None else max(1, int(inference_threads)))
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
    os.environ[INFERENCE_THREADS_VARIABLE] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
