"""CPU priorities of the runtime's processes and threads (Linux nice values, the idle class).

Lowered while a run goes (any user may), raised back only to stop (:func:`restore_nice`, where
the user's ``RLIMIT_NICE`` allows it); on a system without ``/proc`` (or without ``SCHED_IDLE``)
the thread-level calls do nothing. Why each process gets which priority: :mod:`world.launcher`.
"""

from __future__ import annotations

import os
import threading
from typing import Callable


def lower_own_priority(nice: int) -> None:
    """Run this process ``nice`` steps below its current priority (threads it starts later
    inherit it)."""
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass


def _for_each_thread(pid: int, apply: Callable[[int], None], skip: int | None = None) -> int:
    """Call ``apply(tid)`` for each thread of ``pid`` but ``skip``. Returns how many calls
    succeeded (a thread may end meanwhile)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return 0
    done = 0
    for tid in tids:
        if tid == skip:
            continue
        try:
            apply(tid)
            done += 1
        except OSError:
            pass
    return done


def _set_threads_nice(pid: int, nice_of: Callable[[int], int], skip: int | None = None) -> int:
    """Set each thread of ``pid`` (but ``skip``) to ``nice_of(tid)``, capped at 19."""
    return _for_each_thread(
        pid, lambda tid: os.setpriority(os.PRIO_PROCESS, tid, min(nice_of(tid), 19)), skip)


def lower_process(pid: int, nice: int) -> int:
    """Lower every thread of process ``pid`` by ``nice`` steps; threads it starts later inherit
    it. Returns how many threads were lowered."""
    return _set_threads_nice(pid, lambda tid: os.getpriority(os.PRIO_PROCESS, tid) + nice)


def lower_other_threads(nice: int) -> int:
    """Run every thread of this process but the calling one ``nice`` steps below the caller
    (idempotent: the target is the caller's priority plus ``nice``). Returns how many."""
    if nice <= 0:
        return 0
    me = threading.get_native_id()
    target = os.getpriority(os.PRIO_PROCESS, me) + nice
    return _set_threads_nice(os.getpid(), lambda tid: target, skip=me)


def idle_process(pid: int) -> int:
    """Move every thread of process ``pid`` to Linux's ``SCHED_IDLE`` class: it runs on the CPU
    time that no normal thread wants (a weight of 3, against nice 19's 15) and its nice value no
    longer counts; threads it starts later inherit the class. Any user may lower a thread to it.
    Returns how many threads were moved (0 where the class does not exist)."""
    policy = getattr(os, "SCHED_IDLE", None)
    if policy is None:
        return 0
    return _for_each_thread(pid, lambda tid: os.sched_setscheduler(tid, policy, os.sched_param(0)))


def leave_idle_class(pid: int) -> int:
    """Move every thread of ``pid`` from ``SCHED_IDLE`` back to the normal class, keeping its
    nice value, so that a process asked to stop gets the CPU to do it while the machine is
    saturated (an idle-class process may wait for seconds). Linux lets an unprivileged user do
    this only within its ``RLIMIT_NICE``; elsewhere nothing changes. Returns how many threads moved."""
    if getattr(os, "SCHED_IDLE", None) is None:
        return 0

    def normal(tid: int) -> None:
        if os.sched_getscheduler(tid) == os.SCHED_IDLE:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))

    return _for_each_thread(pid, normal)


def restore_nice(pid: int, nice: int | None = None) -> int:
    """Set every thread of ``pid`` back to ``nice`` (default: this process's own nice value), so
    that a lowered process asked to stop gets the CPU to do it while other processes keep the
    machine busy (at nice 11 beside a busy swarm a router took over 3 s to close). Raising a
    priority needs root or a ``RLIMIT_NICE`` that allows it; elsewhere nothing changes. Returns
    how many threads were set."""
    target = os.getpriority(os.PRIO_PROCESS, 0) if nice is None else int(nice)
    return _set_threads_nice(pid, lambda tid: target)
