"""CPU priority helpers: they only ever lower a process, thread by thread."""

import os
import subprocess
import sys

import pytest

from commgen_swarm.runtime.priority import idle_process, leave_idle_class, lower_process, restore_nice

needs_linux = pytest.mark.skipif(not hasattr(os, "SCHED_IDLE") or not os.path.isdir("/proc/self/task"),
                                 reason="Linux scheduling classes and /proc")


def _threaded_child() -> subprocess.Popen:
    """A child with a few threads that waits on its stdin."""
    code = ("import sys, threading\n"
            "ts = [threading.Thread(target=sys.stdin.read) for _ in range(3)]\n"
            "[t.start() for t in ts]\nprint('ready', flush=True)\n[t.join() for t in ts]\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    return child


def _threads(pid: int) -> list[int]:
    return [int(t) for t in os.listdir(f"/proc/{pid}/task")]


@needs_linux
def test_idle_process_moves_every_thread_to_the_idle_class_and_keeps_lowering():
    child = _threaded_child()
    try:
        tids = _threads(child.pid)
        assert len(tids) >= 4
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_OTHER}
        before = os.getpriority(os.PRIO_PROCESS, child.pid)
        assert lower_process(child.pid, 2) == len(tids)
        assert idle_process(child.pid) == len(tids)
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_IDLE}
        assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {min(before + 2, 19)}
        if os.geteuid() == 0:  # unprivileged users may only where RLIMIT_NICE allows
            assert leave_idle_class(child.pid) == len(tids)  # asked to stop: back to the normal class
            assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_OTHER}
            assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {min(before + 2, 19)}
            assert restore_nice(child.pid) == len(tids)  # and back to this process's nice value
            assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {os.getpriority(os.PRIO_PROCESS, 0)}
    finally:
        child.communicate("")
    assert child.returncode == 0


def test_priority_helpers_on_a_gone_process_do_nothing():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert idle_process(child.pid) == 0
    assert leave_idle_class(child.pid) == 0
    assert lower_process(child.pid, 3) == 0
    assert restore_nice(child.pid) == 0
