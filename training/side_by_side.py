"""Training runs side by side: several at a time, each in its own process on one torch thread.

A training step on this project's model gains ~10% from a second torch thread, while two
one-thread trainings at once do 1.5-1.7x the steps of one on two threads (``commgen-swarm bench``'s
training lines; docs/BENCHMARKS.md). So several runs go faster side by side than one after
another. Each process is spawned (a fresh interpreter: no torch thread pool inherited across a
fork) and trains one job; a run's numbers depend on its own config (its seed, its thread count),
not on which runs share the machine (tests/test_reproduce.py)."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
from typing import Callable, Iterable, Iterator


def one_thread(config):
    """The config of a run trained side by side: one torch thread."""
    return config.model_copy(update={"num_threads": 1})


def run_side_by_side(jobs: Iterable[tuple[str, Callable, tuple]], at_once: int = 2) -> Iterator[tuple[str, object]]:
    """jobs: (name, fn, args), ``fn(*args)`` picklable (a module-level function) -> (name, its
    result) as each finishes, ``at_once`` at a time in spawned processes. A job that raises
    stops the rest and re-raises here."""
    jobs = list(jobs)
    with cf.ProcessPoolExecutor(max(1, at_once), mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(fn, *args): name for name, fn, args in jobs}
        try:
            for future in cf.as_completed(futures):
                yield futures[future], future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise
