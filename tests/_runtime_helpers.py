"""Shared pieces of the runtime tests: small cases, specs, and the orphan check."""

from __future__ import annotations

import json
import os

import numpy as np

from commgen_swarm.runtime.config import NetworkSection, RunSpec, RuntimeSection
from commgen_swarm.simulator import Cases, SimConfig
from commgen_swarm.world.launcher import new_run_id


def lanes(n: int, length: float = 30.0, gap: float = 3.0) -> Cases:
    """n agents on parallel lanes, far apart: nobody collides for length / 1 m/s seconds."""
    y = gap * np.arange(n)
    start = np.stack([np.zeros(n), y], -1)
    goal = np.stack([np.full(n, length), y], -1)
    return Cases(start, goal, np.full(n, 0.3), np.full(n, 1.0))


def make_spec(cases: Cases, policies, out_dir, network=None, runtime=None, seed: int = 0,
              checkpoint=None, security: bool = True) -> RunSpec:
    """security=False: a run without credentials and access control (launch --insecure), for
    the tests that attack its input paths with a plain Zenoh client."""
    return RunSpec.from_parts(
        cases, SimConfig(), policies, run_id=new_run_id("test"), out_dir=str(out_dir), seed=seed,
        checkpoint=None if checkpoint is None else str(checkpoint), security=security,
        network=NetworkSection(**(network or {})), runtime=RuntimeSection(**(runtime or {})),
    )


def child_pids(parent: int | None = None) -> list[int]:
    """Live (non-zombie) processes whose parent is ``parent`` (default: this process)."""
    parent = os.getpid() if parent is None else parent
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == parent and fields[0] != "Z":
            out.append(int(d))
    return out


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def descendants(root: int) -> list[int]:
    found, todo = [], [root]
    while todo:
        kids = child_pids(todo.pop())
        found += kids
        todo += kids
    return found


def in_child(probe) -> dict:
    """``probe()`` in a forked child (Zenoh is never opened in the test process, whose later
    tests fork the runtime's children); its JSON-able result."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        code = 1
        try:
            os.close(r)
            os.write(w, json.dumps(probe()).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r) as f:
        raw = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0 and raw
    return json.loads(raw)
