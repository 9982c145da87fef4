"""A direct Zenoh callback's thread keeps its Python state once asked to (foreign_threads):
what a callback leaves in a thread-local is still there at the next call on that thread."""

from __future__ import annotations

import threading
import time

import zenoh

from commgen_swarm.runtime.foreign_threads import kept
from commgen_swarm.runtime.zenoh_config import free_ports


def _sessions():
    port = free_ports(1)[0]

    def conf(**kw):
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        for k, v in kw.items():
            c.insert_json5(k, v)
        return c

    a = zenoh.open(conf(**{"listen/endpoints": f'["tcp/127.0.0.1:{port}"]'}))
    b = zenoh.open(conf(**{"connect/endpoints": f'["tcp/127.0.0.1:{port}"]', "listen/endpoints": "[]"}))
    return a, b


def _calls_seeing_earlier_state(wrap) -> tuple[int, int]:
    """(calls, calls that found the thread-local an earlier call on the same thread set)."""
    local = threading.local()
    seen = [0, 0]

    def cb(_sample):
        seen[0] += 1
        if getattr(local, "mark", None) == threading.get_ident():
            seen[1] += 1
        local.mark = threading.get_ident()

    a, b = _sessions()
    try:
        b.declare_subscriber("t/**", zenoh.handlers.Callback(wrap(cb), indirect=False))
        time.sleep(0.3)
        pub = a.declare_publisher("t/x")
        for _ in range(50):
            pub.put(b"x")
            time.sleep(0.002)
        deadline = time.monotonic() + 5.0
        while seen[0] < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        b.close()
        a.close()
    return seen[0], seen[1]


def _in_a_fresh_process(wrap: str) -> list[str]:
    """Run :func:`_calls_seeing_earlier_state` in a child: this test process never starts Zenoh's
    threads (a test that forks afterwards would inherit them: see conftest.py), and each
    child's receive threads start with no state kept."""
    import os
    import subprocess
    import sys

    code = ("import sys; sys.path.insert(0, %r)\n"
            "from commgen_swarm.runtime.foreign_threads import kept\n"
            "from test_foreign_threads import _calls_seeing_earlier_state\n"
            "print(*_calls_seeing_earlier_state(%s))\n") % (os.path.dirname(__file__), wrap)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-500:]
    return out.stdout.split()


def test_a_kept_callback_thread_remembers_its_thread_locals():
    calls, remembered = (int(x) for x in _in_a_fresh_process("kept"))
    assert calls == 50 and remembered >= 45  # all but each receive thread's first call


def test_without_it_every_call_starts_from_a_fresh_thread_state():
    assert _in_a_fresh_process("lambda fn: fn") == ["50", "0"]


def test_kept_is_a_plain_wrapper():
    def f(x):
        """doc"""
        return x + 1

    g = kept(f)
    assert g(1) == 2 and g.__name__ == "f" and g.__doc__ == "doc"
