"""Test-session setup.

The runtime tests fork the test process (the launcher's preloading parent forks world, agents and
recorder from itself). Forking a process in which earlier tests started threads (Rerun's
in-process logging in the recorder tests, torch's thread pool in the training tests) left the
forked children deadlocked or crashed in full-suite runs (the runtime tests pass alone), so the
tests that launch swarms run first, while the test process has no such threads.

Tests that launch swarms of processes are marked ``slow`` (so are tests marked so by hand):
``pytest -m "not slow"`` is the inner loop, plain ``pytest`` (CI) runs everything.
"""

from __future__ import annotations

import pytest

FIRST = ("test_runtime_",)
SLOW_MODULES = ("test_runtime_",)


def pytest_collection_modifyitems(session, config, items):
    def rank(item) -> int:
        name = item.path.name
        return 0 if name.startswith(FIRST) else 1

    for item in items:
        if item.path.name.startswith(SLOW_MODULES):
            item.add_marker(pytest.mark.slow)
    items.sort(key=rank)  # stable: keeps each group's own order
