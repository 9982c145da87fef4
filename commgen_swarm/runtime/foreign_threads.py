"""Python callbacks on threads Python did not start (Zenoh's receive threads), made cheap.

A direct Zenoh callback (``zenoh.handlers.Callback(fn, indirect=False)``) runs ``fn`` on
Zenoh's own receive thread, which takes the GIL for it with ``PyGILState_Ensure``. Such a
thread has no Python thread state of its own, so CPython 3.11 makes one for every call and
frees it after: a ``gettid``, a fresh frame stack (an ``mmap`` of 16 KiB) and its ``munmap``,
whose TLB shoot-down interrupts the process's other threads. ``strace`` of one agent at 32
learned agents counted ~250 mmap/munmap pairs a second, one per radio message; ``perf`` put
the kernel's share of the receive threads at 40%.

:func:`keep_thread_state`, called at the top of such a callback, takes one more reference to
the thread's state the first time a thread runs it (``PyGILState_Ensure`` once, never
released), so the state outlives the call and the next callbacks on that thread only take the
GIL. Measured here (``benchmarks/probes/thread_state.py``: 20,000 small puts to a direct callback in one
process, 2 busy cores): 17-18 us of process CPU per message without, 6 us with. A thread that
ends keeps its (small) state until the process exits; Zenoh's runtime threads live as long as
the process. As before, no callback may run once the interpreter is finalizing: every runtime
process closes its sessions first (and a forked child leaves with ``os._exit``).
"""

from __future__ import annotations

import ctypes
import threading

_pinned: set[int] = set()  # thread idents whose state is kept
_ensure = ctypes.pythonapi.PyGILState_Ensure
_ensure.restype = ctypes.c_int
_ensure.argtypes = []


def keep_thread_state() -> None:
    """Keep this thread's Python state past the running callback (once per thread; later calls
    cost a set look-up). Call it with the GIL held, from the callback itself."""
    ident = threading.get_ident()
    if ident in _pinned:
        return
    _ensure()  # the GIL is held: this only counts one more user of the thread's state
    _pinned.add(ident)


def kept(fn):
    """``fn`` wrapped to call :func:`keep_thread_state` first (for a direct Zenoh callback)."""

    def callback(*args):
        keep_thread_state()
        return fn(*args)

    callback.__name__ = getattr(fn, "__name__", "callback")
    callback.__doc__ = fn.__doc__
    return callback
