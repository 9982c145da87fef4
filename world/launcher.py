"""The launcher: one command starts a whole run and leaves nothing behind.

``commgen-swarm launch SCENARIO.yaml [--view] [--serve [PORT]] [--connect-viewer URL] [--loss P]
[--mode lockstep|realtime] [--config ZENOH.json5] [--insecure] ...``

Processes, each a forked child of the launcher (a forkserver: heavy imports -- numpy, zenoh, the
simulator, the expert's network, torch and the learned policy's weights -- are loaded *once*
here, then every child is forked; Zenoh sessions are opened only after the fork)::

    router   Zenoh router of the sensing plane: tcp/127.0.0.1:<P>
    radio    Zenoh router of the radio plane: udp/127.0.0.1:<U> only, joined to the sensing
             router; a separate process, so the radio fan-out (N (N - 1) datagrams a tick) never
             delays observations and actions

Security (on unless ``--insecure``; docs/SECURITY.md): fresh credentials per run in
``<out>/credentials/`` (0600), user/password authentication on both routers and access-control
rules by role (:mod:`commgen_swarm.runtime.security`).
    relay    lossy UDP relay: one port per agent -> radio router UDP
    recorder world/recorder.py (Rerun .rrd + trajectory log)            [unless --no-record]
    world    world/world_process.py
    agent i  agents/agent_process.py, one per agent

CPU priorities, for when the CPUs are oversubscribed: the world, the sensing router and the
recorder run at the launcher's; agents ``runtime.agent_nice`` steps below it (single-threaded
infrastructure would otherwise get one agent thread's share and fall behind everyone), their
network threads ``runtime.agent_io_nice`` lower still (the decision first); the radio plane (radio
router and relay) ``runtime.radio_nice`` below the launcher, under the agents' deciding threads,
and in Linux's idle class (``runtime.radio_idle``: only CPU time nobody else wants), once every
process is up (the start-up handshakes go at full priority), in realtime runs: the emulated radio
then loses capacity (late or missing messages, which the agents are built to act without) before
an agent loses the time to act (a late action changes the physics). Lockstep runs keep the radio
plane at the launcher's priority: they wait for every message anyway. The relay also drops messages
past their lifetime (``network.lifetime_ms``), so an overloaded radio sheds load early.

Supervision: the launcher waits for the world to finish, then for the agents and the recorder to
exit on their own (they see ``world/end``), then stops the relay and the router. A crashed relay
or router ends the run; an agent or recorder that dies before every process is up fails the
launch at once; an agent that dies mid-run is printed (which, and how) and the world, which
notices its liveliness token leave, stops its body where it is (an obstacle) and stops waiting
for it. Every child runs in its own process group, so a terminal's Ctrl-C reaches only the
launcher, which stops the run in order: the world first (it records the outcome; the recorder
gets it), then the agents, the recorder, the relay and the routers; anything still running after
a grace period is killed. Every child also has ``PR_SET_PDEATHSIG`` = SIGKILL, so even a killed
launcher leaves no orphan.

Across hosts (``--listen tls/ADDR:PORT --remote-agents 8-15``; docs/RUNTIME.md, "Across hosts"):
the routers also listen on ``tls/ADDR:PORT`` (sensing) and ``PORT+1`` (radio), mutual TLS with a
per-run CA (:mod:`commgen_swarm.runtime.tls`); those agents are left to ``commgen-swarm join`` on their
host (:mod:`world.join`), which reads ``<out>/join/host<k>.json``; the world waits for them
(``--join-timeout``) and a remote agent whose liveliness token leaves is reported and fails the run.

Exit code: 0 every agent reached its goal; 1 the run completed but some agent did not; 2 the run
itself failed (bad input, start-up, a process that died: the launcher prints which and how, and
outcome.json's ``failed_processes`` names it); 130 interrupted (SIGINT), 143 terminated (SIGTERM).

Why one file of ~1,000 lines: the launch is one sequence (spec, credentials, routers, relay,
world, agents, recorder, supervision, the table), and every part shares the run's process
records and its shutdown order; split, the order would live in several places.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import signal
import socket
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from commgen_swarm.runtime.priority import (idle_process, leave_idle_class, lower_own_priority, lower_process,
                                           restore_nice)
from commgen_swarm.runtime.radio_losses import describe as describe_radio_losses
from commgen_swarm.runtime.radio_losses import radio_losses
from commgen_swarm.runtime.config import STARTED_FILE, NetworkSection, RunSpec, RuntimeSection
from commgen_swarm.runtime.zenoh_config import free_ports

_PR_SET_PDEATHSIG = 1
LOST_FILE = "lost_agents.json"  # the world lists agents whose liveliness token left mid-run
ROUTER_GRACE_S = 3.0  # a router closing its sessions (UDP links through the relay linger) may take a moment


@dataclass
class Child:
    name: str
    pid: int
    role: str
    rc: int | None = None


@dataclass
class LaunchResult:
    exit_code: int
    outcome: dict | None
    out_dir: str
    timings: dict = field(default_factory=dict)
    children: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)  # [{name, role, rc, how}] processes that died mid-run


def describe_exit(rc: int) -> str:
    """How a child ended, from its exit code (negative: the signal that killed it)."""
    if rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = "?"
        return f"killed by signal {-rc} ({name})"
    return f"exited with code {rc}"


def _child_setup(log_path: str | None) -> None:
    # the preloaded heap (numpy, zenoh, torch, weights: ~180k objects with torch) is never
    # garbage: freeze it, so a full collection never scans it (measured ~130 ms with torch, a
    # whole tick) and never touches its pages (they stay shared copy-on-write with the parent)
    gc.freeze()
    # its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches the
    # launcher only, which then stops the run in order (the world first, so it records the outcome)
    os.setpgid(0, 0)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if log_path:
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)


def fork_child(name: str, role: str, target, log_path: str | None) -> Child:
    """Fork and run ``target()`` (its return value is the exit code) in the child."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # child
        code = 1
        try:
            _child_setup(log_path)
            code = int(target() or 0)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    return Child(name, pid, role)


# ------------------------------------------------------------------------ child bodies
def run_router(listen: list[str], connect: list[str] = (), radio_plane: bool = True,
               low_latency: bool = False, config_file: str | None = None, ready: str | None = None,
               security: dict | None = None, lockstep: bool = False, tls: dict | None = None) -> int:
    """A Zenoh router until SIGTERM/SIGINT; ``radio_plane=False`` for the sensing router (not the
    radio plane's small buffers: it carries whole-swarm observations and states); ``low_latency``:
    Zenoh's low-latency transport with 32 KiB batches, see
    :func:`commgen_swarm.runtime.zenoh_config.sensing_transport`; ``ready``: a file written once it
    listens; ``security``: :func:`~commgen_swarm.runtime.zenoh_config.router_config`'s
    ``dictionary_file``, ``access_control`` and ``credential``; ``lockstep``: the radio plane's
    queues hold messages rather than drop them; ``tls``: the TLS files of a router serving (or
    dialling) ``tls/`` endpoints (:func:`commgen_swarm.runtime.zenoh_config.tls_settings`)."""
    import threading

    import zenoh

    from commgen_swarm.runtime.zenoh_config import router_config

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with zenoh.open(router_config(listen, connect=list(connect), radio_buffers=radio_plane,
                                  low_latency=low_latency, config_file=config_file, lockstep=lockstep,
                                  tls=tls, **(security or {}))):
        print(f"router listening on {listen}" + (f", joined to {list(connect)}" if connect else "")
              + (" (authentication and access control on)" if security else ""), flush=True)
        if ready:
            Path(ready).write_text("")
        stop.wait()
        t_close = time.monotonic()
    print(f"router closed its sessions in {time.monotonic() - t_close:.2f} s", flush=True)
    return 0


def router_security(spec: RunSpec, plane: str) -> dict | None:
    """The ``security`` of :func:`run_router` for the ``sensing`` or ``radio`` router of a run
    (None with security off)."""
    if not spec.security:
        return None
    from commgen_swarm.runtime import security

    folder = Path(spec.credentials_dir)
    if plane == "sensing":
        return {"dictionary_file": str(folder / security.DICTIONARY_FILE),
                "access_control": security.sensing_acl(spec.run_id, spec.n, spec.remote_hosts())}
    hosts = {k: spec.agents_on(k) for k in range(spec.remote_hosts())}
    return {"dictionary_file": str(folder / security.DICTIONARY_FILE),
            "access_control": security.radio_acl(spec.run_id, spec.n, hosts=hosts, agents=spec.agents_on(-1),
                                                  bundle=spec.runtime.radio_bundle_ms is not None),
            "credential": spec.credential(security.ROUTER_LINK)}


REJECTS_DIR = "rejects"  # in the run folder: one JSON file of rejected-message counts per process
RELAY_COUNTERS = ("up_sent", "up_dropped", "down_sent", "down_dropped", "down_delivered", "exempt",
                  "out_of_range", "stale", "expired")


def rejects_path(spec: RunSpec, name: str) -> Path:
    return Path(spec.out_dir) / REJECTS_DIR / f"{name}.json"


def write_rejects(spec: RunSpec, name: str, counts: dict[str, int]) -> None:
    """Process ``name``'s rejected-message counts (``kind:reason`` -> count), for the outcome."""
    try:
        path = rejects_path(spec, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(counts, sort_keys=True))
    except OSError:
        pass


def hub_endpoint(spec: RunSpec) -> str | None:
    """Where the radio router listens for the relay's hub (``runtime.radio_bundle_ms``), or None:
    a Unix stream socket, so the hub's bursts of bundles (one per receiver, several kilobytes
    each) meet flow control instead of the router's UDP receive buffer, which dropped a few
    percent of them when the router lagged (measured: 136 buffer overflows in a 32-agent run, 0
    without bundles). Its file is in the system's temporary folder (a socket path is limited to
    ~100 bytes), named after the run; the router still asks the hub's credential."""
    if spec.runtime.radio_bundle_ms is None:
        return None
    return f"unixsock-stream/{Path(tempfile.gettempdir()) / f'commgen-{spec.run_id}-hub.sock'}"


def run_relay(spec: RunSpec, router_udp: int, ports: list[int], sensing: list[str],
              agents: list[int] | None = None, name: str = "relay", host: int | None = None) -> int:
    """The lossy relay of this host's agents (``agents``, default all; ``name``: its credential;
    ``host``: a joining host's index, whose relay answers the world's ``host/<k>`` query and
    leaves the recorder's link counters to the launching host's relay)."""
    from commgen_swarm.runtime.radio import Relay, serve

    bundle_ms = spec.runtime.radio_bundle_ms
    lockstep = spec.runtime.mode == "lockstep"
    relay = Relay(("127.0.0.1", router_udp), ports, spec.network, seed=spec.seed, horizon=spec.horizon(),
                  max_tick=spec.max_tick(), tombstones=lockstep, agents=agents, decides=bundle_ms is None)
    hub = hub_kwargs = None
    if bundle_ms is not None:  # the hub decides each message and bundles them (commgen_swarm.runtime.radio_hub)
        from commgen_swarm.policies.registry import COMMUNICATING_POLICIES
        from commgen_swarm.runtime.radio_hub import BundleHub

        talkers = [i for i, p in enumerate(spec.policies) if p in COMMUNICATING_POLICIES]
        hub = BundleHub(relay.decide, relay.counters, talkers, spec.n, bundle_ms * 1e-3, rejected=relay.rejected)
        hub_kwargs = {**spec.session_kwargs(name), "connect": [hub_endpoint(spec)], "tls": None}
    signal.signal(signal.SIGTERM, lambda *_: relay.stop())
    signal.signal(signal.SIGINT, lambda *_: relay.stop())
    try:
        started = Path(spec.out_dir) / STARTED_FILE  # a joining host's: the world's first tick came
        serve(relay, spec.run_id, spec.n, {**spec.session_kwargs(name), "low_latency": spec.sensing_low_latency()},
              host=host, on_armed=None if host is None else lambda: started.write_text(""),
              hub=hub, hub_kwargs=hub_kwargs, lockstep=lockstep)
    finally:
        write_rejects(spec, "relay", {**relay.rejected.as_dict(), "sockets_reaped": relay.reaped})
        st = relay.stats()  # the run's datagram totals, for the outcome (relay_counters)
        write_rejects(spec, "relay_counters", {f: sum(getattr(st, f) or [0]) for f in RELAY_COUNTERS})
        # ... and per receiver link (agent id -> counters): each host's relay decides for its own
        write_rejects(spec, "relay_links", {str(agent): {f: getattr(st, f)[k] for f in RELAY_COUNTERS}
                                            for k, agent in enumerate(st.agents)})
    return 0


def run_world(spec: RunSpec) -> int:
    from commgen_swarm.compute import one_thread_per_process
    from commgen_swarm.world.world_process import WorldProcess

    one_thread_per_process()
    world = WorldProcess(spec)
    signal.signal(signal.SIGTERM, lambda *_: world.shutdown("terminated"))
    signal.signal(signal.SIGINT, lambda *_: world.shutdown("interrupted"))
    outcome = world.run()
    return 0 if outcome.reason in ("done", "max_steps") else 1


def run_agent(spec: RunSpec, index: int) -> int:
    from commgen_swarm.agents.agent_process import AgentProcess

    lower_own_priority(spec.runtime.agent_nice)
    proc = AgentProcess(spec, index)
    signal.signal(signal.SIGTERM, lambda *_: proc.shutdown())
    signal.signal(signal.SIGINT, lambda *_: proc.shutdown())
    try:
        return proc.run()
    finally:
        write_rejects(spec, f"agent{index}", proc.rejected.as_dict())


def merge_rejects(spec: RunSpec, failures=()) -> dict | None:
    """Add every process's rejected-message counts to outcome.json (``rejected_by``: world,
    agents (per agent), recorder, relay) and the processes that died mid-run
    (``failed_processes``); the merged outcome, or None without one."""
    path = Path(spec.out_dir) / "outcome.json"
    try:
        outcome = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    by: dict = {"world": outcome.get("rejected", {}), "agents": {}, "recorder": None, "relay": None}
    for i in range(spec.n):
        by["agents"][str(i)] = _read_rejects(rejects_path(spec, f"agent{i}"))
    for name in ("recorder", "relay"):
        by[name] = _read_rejects(rejects_path(spec, name))
    outcome["rejected_by"] = by
    outcome["relay_counters"] = _read_rejects(rejects_path(spec, "relay_counters"))
    outcome["radio_losses"] = radio_losses(int(outcome.get("heard") or 0), int(outcome.get("heard_expected") or 0),
                                           outcome["relay_counters"])
    outcome["failed_processes"] = list(failures)
    outcome["rejected_total"] = {
        "world": sum(by["world"].values()),
        "agents": sum(sum(v.values()) for v in by["agents"].values() if v),
        "recorder": sum(by["recorder"].values()) if by["recorder"] else 0,
        "relay": sum(v for k, v in by["relay"].items() if k != "sockets_reaped") if by["relay"] else 0,
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(outcome, indent=1))
    os.replace(tmp, path)
    return outcome


def _read_rejects(path: Path) -> dict | None:
    try:
        counts = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return counts if isinstance(counts, dict) else None


def run_recorder(argv: list[str]) -> int:
    from commgen_swarm.world import recorder

    return recorder.main(argv)


# ------------------------------------------------------------------------ the launcher
def _wait_file(path: Path, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            return True
        time.sleep(0.02)
    return False


def _wait_port(port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.02)
    return False


def new_run_id(name: str = "run") -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in name)[:40] or "run"
    return f"{safe}-{uuid.uuid4().hex[:8]}"


class Launcher:
    """Start, supervise and tear down one run. ``launch()`` is the whole life cycle."""

    def __init__(self, spec: RunSpec, *, record: bool = True, view: bool = False,
                 rrd_path: str | None = None, quiet: bool = False, grace_s: float = 5.0,
                 wall_timeout_s: float | None = None, extra_children=(), on_poll=None,
                 serve_port: int | None = None, viewer_url: str | None = None,
                 listen: tuple[str, str, int] | None = None) -> None:
        """view: spawn a local viewer; serve_port: the recorder also serves the recording over
        gRPC on that port, all interfaces (a remote viewer: ``rerun rerun+http://HOST:PORT/proxy``);
        viewer_url: it also streams to a viewer or server already running there; listen:
        (protocol, host, port) the routers also serve for joining hosts (sensing on port, radio
        on port + 1; :mod:`commgen_swarm.runtime.multihost`), needed when the spec leaves agents to them."""
        if spec.remote_hosts() and listen is None:
            raise ValueError("agents on other hosts need --listen (the address they join)")
        if (serve_port is not None or viewer_url) and not record:
            raise ValueError("serving or streaming to a viewer needs the recorder (drop --no-record)")
        if serve_port is not None and not 1 <= serve_port <= 65535:
            raise ValueError(f"the serve port must be in 1..65535, got {serve_port}")
        self.on_poll = on_poll  # called with the children list while the world runs
        self.spec = spec
        self.extra_children = list(extra_children)  # (name, fn(spec) -> int), forked last
        self.record = record
        self.view = view
        self.serve_port = serve_port
        self.viewer_url = viewer_url
        self.rrd_path = rrd_path
        self.quiet = quiet
        self.grace_s = grace_s
        self.wall_timeout_s = wall_timeout_s
        self.children: list[Child] = []
        self.failures: list[dict] = []  # processes that died while the run needed them
        self.interrupted = 0
        self.timings: dict[str, float] = {}
        self.listen = listen
        self._lost_seen: set[str] = set()  # remote agents already reported lost

    def _log(self, msg: str) -> None:
        if not self.quiet:
            print(msg, flush=True)

    def _on_signal(self, signum, frame) -> None:
        self.interrupted = signum

    def _reap(self, block_for: float = 0.0) -> None:
        deadline = time.monotonic() + block_for
        while True:
            for c in self.children:
                if c.rc is None:
                    try:
                        pid, status = os.waitpid(c.pid, os.WNOHANG)
                    except ChildProcessError:
                        c.rc = -1
                        continue
                    if pid:
                        c.rc = os.waitstatus_to_exitcode(status)
            if time.monotonic() >= deadline or all(c.rc is not None for c in self.children):
                return
            time.sleep(0.02)

    def _running(self, role: str | None = None) -> list[Child]:
        return [c for c in self.children if c.rc is None and (role is None or c.role == role)]

    def _signal(self, children, sig) -> None:
        for c in children:
            if c.rc is None:
                try:
                    os.kill(c.pid, sig)
                except ProcessLookupError:
                    pass

    def _stop(self, roles, timeout: float, sig=signal.SIGTERM) -> None:
        """Signal (SIGTERM) the children of ``roles`` in that order, each given ``timeout``;
        SIGKILL what is left."""
        for role in roles:
            group = self._running(role)
            for c in group:  # a lowered radio plane may not get the CPU to exit on a busy machine
                if c.name in ("radio_router", "relay") and c.rc is None:
                    if self.spec.runtime.radio_idle:
                        leave_idle_class(c.pid)
                    if self.spec.runtime.radio_nice:
                        restore_nice(c.pid)
            self._signal(group, sig)
            deadline = time.monotonic() + timeout
            while any(c.rc is None for c in group) and time.monotonic() < deadline:
                self._reap(0.05)
        left = [c for c in self._running() if c.role in roles]
        if left:
            self._signal(left, signal.SIGKILL)
            self._reap(2.0)

    def launch(self) -> LaunchResult:
        spec = self.spec
        out = Path(spec.out_dir)
        (out / "logs").mkdir(parents=True, exist_ok=True)
        for stale in (STARTED_FILE, "outcome.json"):  # a previous run in this folder must not be read as this one's
            (out / stale).unlink(missing_ok=True)
        for stale in (out / REJECTS_DIR).glob("*.json"):
            stale.unlink(missing_ok=True)
        for stale in [*(out / "join").glob("host*.json"), out / LOST_FILE]:  # another run's join files
            stale.unlink(missing_ok=True)
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.monotonic()
        failure = None
        try:
            from commgen_swarm.agents.adapters import preload

            preload(spec)  # heavy imports and weights once, before any fork
            import zenoh  # noqa: F401  (imported, never opened, in the parent)

            import commgen_swarm.world.world_process  # noqa: F401
            import commgen_swarm.agents.agent_process  # noqa: F401
            if self.record:
                import commgen_swarm.world.recorder  # noqa: F401
            self.timings["preload_s"] = time.monotonic() - t0
            local = spec.agents_on(-1)
            tcp, udp, *relay_ports = free_ports(2 + len(local))
            sensing = [f"tcp/127.0.0.1:{tcp}"]
            port_of = dict(zip(local, relay_ports))
            spec = spec.model_copy(update={
                "sensing_connect": sensing,
                "radio_connect": [[f"udp/127.0.0.1:{port_of[i]}"] if i in port_of else [] for i in range(spec.n)],
                "expect_recorder": self.record, "telemetry_plans": self.record,
            })
            if spec.security:  # fresh credentials per run (0600 files in the run folder)
                from commgen_swarm.runtime.security import make_credentials

                spec = spec.model_copy(update={"credentials_dir": str(make_credentials(
                    out, spec.n, spec.remote_hosts()))})
            spec, remote = self._prepare_remote(spec, out)
            self.spec = spec
            (out / "run.json").write_text(spec.model_dump_json(indent=1))
            logs = out / "logs"
            low_latency = spec.sensing_low_latency()
            self.children.append(fork_child(
                "router", "router", lambda: run_router(sensing + remote["sensing"], radio_plane=False,
                                                       low_latency=low_latency, config_file=spec.zenoh_config,
                                                       security=router_security(spec, "sensing"), tls=spec.tls),
                str(logs / "router.log")))
            if not _wait_port(tcp, 15.0):
                failure = "the router did not come up"
                return self._finish(2, failure)
            # the radio router listens on UDP only (its agents come through the relay), so its one
            # TCP link is the one it opens to the sensing router (the access rules rely on that)
            radio_ready = out / "logs" / ".radio_router.ready"
            radio_ready.unlink(missing_ok=True)
            hub = hub_endpoint(spec)  # bundled radio: the relay's hub reaches the radio router here
            self.children.append(fork_child(
                "radio_router", "router",
                lambda: run_router([f"udp/127.0.0.1:{udp}"] + ([hub] if hub else []) + remote["radio"], sensing,
                                   config_file=spec.zenoh_config, ready=str(radio_ready),
                                   security=router_security(spec, "radio"),
                                   lockstep=spec.runtime.mode == "lockstep", tls=spec.tls),
                str(logs / "radio_router.log")))
            if not _wait_file(radio_ready, 15.0):
                failure = "the radio router did not come up"
                return self._finish(2, failure)
            self.timings["router_up_s"] = time.monotonic() - t0
            self.children.append(fork_child("relay", "relay",
                                            lambda: run_relay(spec, udp, relay_ports, sensing, agents=local),
                                            str(logs / "relay.log")))
            if self.record:
                argv = ["--run-id", spec.run_id, "--out", self.rrd_path or str(out / "recording.rrd"),
                        "--connect", sensing[0], "--rejects", str(rejects_path(spec, "recorder"))]
                argv += ["--low-latency"] if low_latency else []
                argv += ["--config", spec.zenoh_config] if spec.zenoh_config else []
                if spec.security:
                    argv += ["--credential", str(Path(spec.credentials_dir) / "recorder.json5")]
                if self.view:
                    argv.append("--rr-view")
                if self.serve_port is not None:
                    argv += ["--rr-serve", "--rr-port", str(self.serve_port)]
                if self.viewer_url:
                    argv += ["--rr-connect", self.viewer_url]
                self.children.append(fork_child("recorder", "recorder", lambda: run_recorder(argv),
                                                str(logs / "recorder.log")))
            t_agents = time.monotonic()
            self.t_fork_agents = time.time()
            for i in local:
                self.children.append(fork_child(f"agent{i}", "agent", lambda i=i: run_agent(spec, i),
                                                str(logs / f"agent{i}.log")))
            self.timings["fork_agents_s"] = time.monotonic() - t_agents
            self.children.append(fork_child("world", "world", lambda: run_world(spec),
                                            str(logs / "world.log")))
            for name, fn in self.extra_children:
                self.children.append(fork_child(name, "extra", lambda fn=fn: fn(spec),
                                                str(logs / f"{name}.log")))
            self._log(f"run {spec.run_id}: {spec.n} agents ({', '.join(sorted(set(spec.policies)))}), "
                      f"{spec.runtime.mode}, loss {spec.network.loss}; logs in {logs}")
            for line in remote["notes"]:
                self._log(line)
            return self._supervise(t0)
        finally:
            if self._running():
                self._stop(["world", "agent", "recorder", "extra", "relay", "router"], 2.0)
            for s, h in old.items():
                signal.signal(s, h)

    def _prepare_remote(self, spec: RunSpec, out: Path) -> tuple[RunSpec, dict]:
        """For a run across hosts: the routers' extra endpoints, the run's CA and certificates
        (TLS), and one join file per remote host. Returns the spec (with this host's TLS files)
        and {"sensing": [...], "radio": [...], "notes": [lines to print]}."""
        if self.listen is None:
            return spec, {"sensing": [], "radio": [], "notes": []}
        from commgen_swarm.runtime import multihost

        proto, host, port = self.listen
        sensing = multihost.endpoint(proto, host, port)
        radio = multihost.endpoint(proto, host, port + multihost.RADIO_PORT_OFFSET)
        host_tls = ca_pem = None
        if proto == "tls":
            from commgen_swarm.runtime.tls import make_run_tls

            folder = spec.credentials_dir or str(out / "credentials")
            files, host_tls, ca_pem = make_run_tls(folder, spec.run_id, host, spec.remote_hosts())
            spec = spec.model_copy(update={"tls": files.as_dict()})
        paths = multihost.write_join_files(spec, out, sensing, radio, host_tls, ca_pem)
        notes = [f"listening for other hosts on {sensing} (sensing) and {radio} (radio)"
                 + ("" if proto == "tls" else ": PLAINTEXT (--insecure)")]
        for k, path in enumerate(paths):
            agents = multihost.format_agents(spec.agents_on(k))
            notes.append(f"agents {agents} wait for host{k}: copy {path} there and run "
                         f"`commgen-swarm join {sensing} --agents {agents} --credentials {path.name}` "
                         f"(within {spec.runtime.startup_timeout_s:g} s)")
        return spec, {"sensing": [sensing], "radio": [radio], "notes": notes}

    def _check_lost_remote(self) -> None:
        """Report each remote agent whose liveliness token left (the world writes them to
        ``lost_agents.json`` as it retires them): a lost host is a failure of the run."""
        if not self.spec.remote_hosts():
            return
        try:
            lost = json.loads((Path(self.spec.out_dir) / LOST_FILE).read_text())
        except (OSError, ValueError):
            return
        for key, info in sorted(lost.items(), key=lambda kv: int(kv[0])):
            i = int(key)
            if key in self._lost_seen or self.spec.host_of(i) < 0:
                continue
            self._lost_seen.add(key)
            k = self.spec.host_of(i)
            how = (f"on host{k} lost: its liveliness token left at tick {info.get('tick')} "
                   f"(its process, host{k}'s join or the link to host{k} is gone)")
            self.failures.append({"name": f"agent{i}", "role": "remote agent", "rc": None, "how": how,
                                  "host": k, "at_startup": False})
            self._log(f"agent{i} {how}")

    def _lower_radio_plane(self) -> None:
        """Once every process is up, the radio router and relay drop to ``runtime.radio_nice``
        and, with ``runtime.radio_idle``, to the idle class (not before: at start-up they carry
        every radio session's handshake and declarations, which Zenoh's UDP links do not resend
        if a socket buffer overflows)."""
        for c in self.children:
            if c.rc is None and c.name in ("radio_router", "relay"):
                lower_process(c.pid, self.spec.runtime.radio_nice)
                if self.spec.runtime.radio_idle:
                    idle_process(c.pid)

    def _check_deaths(self, started: bool) -> str | None:
        """Name every agent or recorder that died while the world runs (once each, printed with
        how it ended; exit code 0 is not a death: they exit so on the world's end). Returns a
        reason to fail the launch at once: a death before every process was up (the world would
        wait for it until its start-up timeout)."""
        fatal = None
        for c in self.children:
            if (c.rc is None or c.rc == 0 or c.role not in ("agent", "recorder")
                    or any(f["name"] == c.name for f in self.failures)):
                continue
            how = describe_exit(c.rc)
            self.failures.append({"name": c.name, "role": c.role, "rc": c.rc, "how": how,
                                  "at_startup": not started})
            log = Path(self.spec.out_dir) / "logs" / f"{c.name}.log"
            self._log(f"{c.name} died: {how} ({'at start-up; ' if not started else ''}log: {log})")
            if not started:
                fatal = f"{c.name} {how} at start-up (log: {log})"
        return fatal

    def _stop_in_order(self, sig=signal.SIGTERM) -> None:
        """The world first (it publishes the outcome and the end, and writes outcome.json), then
        a moment for the agents and the recorder to finish on their own (the recorder records the
        outcome), then the rest in dependency order."""
        self._stop(["world"], self.grace_s, sig=sig)
        end = time.monotonic() + min(self.grace_s, 2.0)
        while (self._running("agent") or self._running("recorder")) and time.monotonic() < end:
            self._reap(0.05)
        self._stop(["agent"], 1.0)
        self._stop(["recorder"], self.grace_s)
        self._stop(["extra", "relay"], 1.0)
        self._stop(["router"], ROUTER_GRACE_S)

    def _supervise(self, t0: float) -> LaunchResult:
        world = next(c for c in self.children if c.role == "world")
        deadline = None if self.wall_timeout_s is None else t0 + self.wall_timeout_s
        outcome_path = Path(self.spec.out_dir) / "outcome.json"
        started = Path(self.spec.out_dir) / STARTED_FILE
        rt = self.spec.runtime
        # lockstep waits for every radio message (or its tombstone): a starved radio plane would
        # only slow every tick and, its queues full, drop messages the loss model kept (measured:
        # 3 CPU hogs, 6 agents, 150 ticks: 0.998 delivered in 40 s lowered, exact in 3 s not)
        radio_lowered = rt.mode == "lockstep" or (rt.radio_nice == 0 and not rt.radio_idle)
        is_up = False
        while world.rc is None:
            self._reap(0.05)
            is_up = is_up or started.exists()
            if not radio_lowered and is_up:
                self._lower_radio_plane()
                radio_lowered = True
            if self.on_poll is not None:
                self.on_poll(self.children)
            if self.interrupted:
                self._log(f"interrupted ({signal.Signals(self.interrupted).name}): stopping the run")
                self._stop_in_order(sig=signal.SIGINT)
                return self._finish(128 + self.interrupted, "interrupted")
            fatal = self._check_deaths(is_up)
            self._check_lost_remote()
            if fatal:
                self._stop(["world", "agent", "recorder", "extra", "relay", "router"], self.grace_s)
                return self._finish(2, fatal)
            dead = [c for c in self.children if c.role in ("router", "relay") and c.rc is not None]
            if dead:
                self._stop(["world", "agent", "recorder", "extra", "relay", "router"], self.grace_s)
                return self._finish(2, f"{dead[0].name} {describe_exit(dead[0].rc)}")
            if deadline is not None and time.monotonic() > deadline:
                self._stop(["world", "agent", "recorder", "extra", "relay", "router"], self.grace_s)
                return self._finish(2, f"wall-clock timeout {self.wall_timeout_s} s")
        self.timings["world_done_s"] = time.monotonic() - t0
        self._check_lost_remote()
        try:
            up = json.loads(outcome_path.read_text()).get("agents_up_at")
            if up:
                self.timings["agents_up_s"] = up - self.t_fork_agents
        except (OSError, ValueError):
            pass
        # agents and recorder exit by themselves on world/end; give them a moment
        end = time.monotonic() + self.grace_s
        while self._running("agent") or self._running("recorder"):
            if time.monotonic() > end or self.interrupted:
                break
            self._reap(0.05)
        self._stop(["agent", "recorder", "extra", "relay"], 1.0)
        self._stop(["router"], ROUTER_GRACE_S)
        if not outcome_path.exists():
            return self._finish(2, f"the world {describe_exit(world.rc)} and wrote no outcome")
        outcome = json.loads(outcome_path.read_text())
        if outcome["reason"] not in ("done", "max_steps"):
            missing = outcome.get("startup_missing")
            return self._finish(2, f"run ended: {outcome['reason']}"
                                + (f" (still waiting for {missing})" if missing else ""), outcome)
        if self.failures:
            return self._finish(2, "; ".join(f"{f['name']} {f['how']}" for f in self.failures), outcome)
        return self._finish(0 if all(outcome["success"]) else 1, None, outcome)

    def _finish(self, code: int, failure: str | None, outcome: dict | None = None) -> LaunchResult:
        if self._running():  # every process's reject counts are written when it exits
            self._stop(["world", "agent", "recorder", "extra", "relay", "router"], 2.0)
        merged = merge_rejects(self.spec, self.failures)
        if merged is not None:
            outcome = merged
        if outcome is None:
            p = Path(self.spec.out_dir) / "outcome.json"
            if p.exists():
                try:
                    outcome = json.loads(p.read_text())
                except (OSError, json.JSONDecodeError):
                    outcome = None
        if failure:
            self._log(f"run failed: {failure}")
        if outcome is not None and not self.quiet:
            print(format_outcome(outcome, self.timings), flush=True)
        return LaunchResult(code, outcome, self.spec.out_dir, dict(self.timings),
                            {c.name: c.rc for c in self.children}, list(self.failures))


def format_outcome(outcome: dict, timings: dict | None = None) -> str:
    """The per-agent outcome table and the run's totals."""
    m = outcome.get("metrics", {})
    hosts = outcome.get("hosts")  # a run across hosts: where each agent ran
    width = max([len(h) for h in hosts] + [4]) if hosts else 0
    rows = [f"{'agent':>5} {'policy':<15} {'status':<10} {'time_s':>7} {'path_m':>7} {'min_sep_m':>9}"
            + (f" {'host':<{width}}" if hosts else "")]
    for i, st in enumerate(outcome["status"]):
        ttg = m.get("time_to_goal", [None] * len(outcome["status"]))[i]
        rows.append(f"{i:>5} {outcome['policies'][i]:<15} {st:<10} "
                    f"{(f'{ttg:.1f}' if ttg is not None and ttg == ttg else '-'):>7} "
                    f"{m.get('path_length', [0] * (i + 1))[i]:>7.2f} {m.get('min_separation', [0] * (i + 1))[i]:>9.2f}"
                    + (f" {hosts[i]:<{width}}" if hosts else ""))
    n = len(outcome["status"])
    late = outcome["late_actions"]
    exp = max(outcome["actions_expected"], 1)
    df = outcome.get("delivered_fraction")
    rows.append(
        f"success {sum(outcome['success'])}/{n}, collisions {sum(outcome['collision'])}, "
        f"{outcome['steps']} steps ({outcome['time']:.1f} s sim), late actions {late}/{exp} "
        f"({100 * late / exp:.2f}%), delivered fraction "
        f"{'-' if df is None else f'{df:.3f}'}, end: {outcome['reason']}")
    if outcome.get("stall_ticks"):
        rows.append(f"host stalls moved {outcome['stall_ticks']} ticks' deadlines "
                    f"({1e3 * outcome.get('stall_grace_s', 0.0):.0f} ms in all); without that "
                    f"{outcome.get('late_without_grace', 0)} more actions would have been late")
    radio = describe_radio_losses(outcome.get("radio_losses"))
    if radio:
        rows.append(radio)
    if timings:
        rows.append("timings: " + ", ".join(f"{k} {v:.2f}" for k, v in timings.items()))
    return "\n".join(rows)


# ------------------------------------------------------------------------ CLI
def spec_from_scenario(path: str, *, run_id: str | None = None, out_dir: str | None = None,
                       seed: int | None = None, network: dict | None = None,
                       runtime: dict | None = None, policy_options: dict | None = None) -> RunSpec:
    """Resolve a scenario file (and flag overrides) into a RunSpec. ``policy_options`` override
    the scenario's commgen options (e.g. ``{"shield": False}``)."""
    from commgen_swarm.scenario import load_scenario

    sc = load_scenario(path)
    seed = sc.seed if seed is None else seed
    cases = sc.build_cases(seed=seed)
    net = NetworkSection.model_validate({**sc.network.model_dump(), **(network or {})})
    rt = RuntimeSection.model_validate({**sc.runtime.model_dump(), **(runtime or {})})
    run_id = run_id or new_run_id(sc.name)
    names = sc.policy_names()
    ckpt = None
    if "commgen" in names:
        from commgen_swarm.resources import checkpoint_folder as _resolve_checkpoint

        ckpt = _resolve_checkpoint(sc.checkpoint)
    return RunSpec.from_parts(
        cases, sc.sim_config(), names, run_id=run_id, checkpoint=ckpt, seed=seed, network=net,
        runtime=rt, out_dir=out_dir or str(Path("runs") / run_id),
        policy_options={**sc.commgen_options(), **(policy_options or {})} if "commgen" in names else {},
    )


def add_run_args(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags shared by ``launch`` and ``sweep`` (each overrides the scenario file)."""
    ap.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    ap.add_argument("--mode", choices=["lockstep", "realtime"], default=None, help="tick protocol")
    ap.add_argument("--speed", type=float, default=None, help="realtime: sim seconds per wall second")
    ap.add_argument("--deadline", type=float, default=None, help="lockstep: action deadline (s)")
    ap.add_argument("--max-steps", type=int, default=None, help="stop after this many ticks")
    ap.add_argument("--model", choices=["bernoulli", "gilbert_elliott"], default=None, help="loss model")
    ap.add_argument("--burst-length", type=float, default=None, help="gilbert_elliott mean burst (datagrams)")
    ap.add_argument("--latency-ms", type=float, default=None, help="added one-way radio latency")
    ap.add_argument("--jitter-ms", type=float, default=None, help="radio latency jitter (std)")
    ap.add_argument("--comm-window-ms", type=float, default=None, help="how long agents wait for peers")
    ap.add_argument("--radio-bundle-ms", type=float, default=None, metavar="MS",
                    help="bundled radio: the relay's hub sends each receiver its messages as one sample "
                    "every MS ms (one host; docs/RUNTIME.md#bundled-radio-many-agents-on-one-host)")
    ap.add_argument("--out", default=None, help="output folder (default runs/<run id>)")
    ap.add_argument("--quiet", action="store_true")
    return ap


def overrides_from(ns) -> tuple[dict, dict]:
    net = {k: v for k, v in (("model", ns.model), ("burst_length", ns.burst_length),
                             ("latency_ms", ns.latency_ms), ("jitter_ms", ns.jitter_ms),
                             ("comm_window_ms", ns.comm_window_ms),
                             ("loss", getattr(ns, "loss", None) if not isinstance(getattr(ns, "loss", None), list) else None),
                             ("blackout", getattr(ns, "blackout", None) if not isinstance(getattr(ns, "blackout", None), list) else None))
           if v is not None}
    rt = {k: v for k, v in (("mode", ns.mode), ("speed", ns.speed), ("action_deadline_s", ns.deadline),
                            ("max_steps", ns.max_steps),
                            ("radio_bundle_ms", getattr(ns, "radio_bundle_ms", None))) if v is not None}
    return net, rt


class LaunchError(ValueError):
    """Bad input to ``launch`` (a file, a flag): one line that names it; exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line and exit 2, as every other bad input of ``launch``."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see --help)\n")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return v


VIEWER_SCHEMES = ("rerun", "rerun+http", "rerun+https", "http", "https")


def check_viewer_url(url: str) -> str:
    """A viewer URL as Rerun takes it (``rerun+http://HOST:PORT/proxy``); LaunchError otherwise.
    Only its form is checked: an unreachable viewer does not stop a run."""
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as e:
        raise LaunchError(f"--connect-viewer {url!r}: not a URL ({e})") from None
    if parts.scheme not in VIEWER_SCHEMES or not parts.hostname:
        raise LaunchError(f"--connect-viewer {url!r}: not a viewer URL (expected e.g. "
                          f"rerun+http://127.0.0.1:9876/proxy; schemes {', '.join(VIEWER_SCHEMES)})")
    if port is None and parts.scheme.startswith("rerun"):
        raise LaunchError(f"--connect-viewer {url!r}: give the viewer's port (e.g. :9876)")
    return url


def check_zenoh_config(path: str) -> str:
    """A Zenoh JSON5 config file Zenoh can read; LaunchError otherwise (absolute path returned:
    the children read it again)."""
    import zenoh

    p = Path(path)
    if not p.is_file():
        raise LaunchError(f"--config {path}: no such file")
    try:
        zenoh.Config.from_file(str(p))
    except Exception as e:  # zenoh.ZError, with Zenoh's own message
        raise LaunchError(f"--config {path}: not a Zenoh config ({_one_line(str(e))[:200]})") from None
    return str(p.resolve())


def check_writable_folder(path: str | Path, flag: str) -> None:
    """Create ``path`` (and parents) and write a probe file in it; LaunchError naming ``flag``
    otherwise. A folder this check created is removed again if the probe fails."""
    p = Path(path)
    missing = [q for q in [p, *p.parents] if not q.exists()]
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".write-probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        for q in missing:  # deepest first: only what this check made
            try:
                q.rmdir()
            except OSError:
                pass
        raise LaunchError(f"{flag} {path}: not a writable folder ({e.strerror or e})") from None


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def build_spec(ns) -> RunSpec:
    """The RunSpec of ``launch``'s flags, every input checked first (LaunchError: one line)."""
    try:
        net, rt = overrides_from(ns)
        spec = spec_from_scenario(ns.scenario, out_dir=ns.out, seed=ns.seed, network=net, runtime=rt)
    except OSError as e:  # a folder given as the scenario, an unreadable file
        raise LaunchError(f"{ns.scenario}: cannot read the scenario ({e.strerror or e})") from None
    except ValueError as e:  # ScenarioError and pydantic ValidationError both are ValueErrors
        raise LaunchError(_one_line(str(e))) from None
    if ns.insecure:
        spec = spec.model_copy(update={"security": False})
    spec = _remote_spec(spec, ns)
    if ns.connect_viewer:
        check_viewer_url(ns.connect_viewer)
    if ns.config:
        spec = spec.model_copy(update={"zenoh_config": check_zenoh_config(ns.config)})
    if "commgen" in spec.policies:
        from commgen_swarm.agents.adapters import CheckpointError, load_swarm_policy

        try:  # loaded now, before any folder is made; cached for the launcher's preload
            load_swarm_policy(spec.checkpoint, limits=spec.sim_config().limits, **spec.policy_options)
        except CheckpointError as e:
            raise LaunchError(str(e)) from None
    check_writable_folder(spec.out_dir, "--out")
    if ns.rrd:
        check_writable_folder(Path(ns.rrd).resolve().parent, "--rrd")
    return spec


def parse_listen(ns) -> tuple[str, str, int] | None:
    """``--listen``'s (protocol, host, port), checked (LaunchError: one line); None without it."""
    if ns.listen is None:
        if ns.remote_agents:
            raise LaunchError("--remote-agents needs --listen tls/ADDR:PORT (the address the other hosts join)")
        return None
    from commgen_swarm.runtime.multihost import EndpointError, parse_endpoint

    try:
        proto, host, port = parse_endpoint(ns.listen, ns.insecure)
    except EndpointError as e:
        raise LaunchError(str(e)) from None
    for p in (port, port + 1):  # the sensing and the radio router's ports, before anything starts
        check_listen_port(host, p, ns.listen)
    return proto, host, port


def check_listen_port(host: str, port: int, flag_value: str) -> None:
    """``host:port`` can be listened on here (an address of this host, a free TCP port);
    LaunchError otherwise."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise LaunchError(f"--listen {flag_value}: cannot resolve {host} ({e.strerror})") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind(addr)
        except OSError as e:
            why = "not an address of this host" if e.errno == 99 else (e.strerror or str(e))
            raise LaunchError(f"--listen {flag_value}: cannot listen on {host}:{port} ({why}; the radio "
                              "router takes PORT+1)") from None


def _remote_spec(spec: RunSpec, ns) -> RunSpec:
    """The spec with ``--remote-agents`` groups (one remote host each) and ``--join-timeout``."""
    from commgen_swarm.runtime.multihost import EndpointError, agent_hosts, parse_agents

    try:
        groups = [parse_agents(text, spec.n) for text in ns.remote_agents or []]
        hosts = agent_hosts(spec.n, groups) if groups else []
    except EndpointError as e:
        raise LaunchError(str(e)) from None
    if any(not g for g in groups):
        raise LaunchError("--remote-agents: an empty group")
    runtime = spec.runtime
    if ns.join_timeout is not None or groups:
        runtime = runtime.model_copy(update={"startup_timeout_s": ns.join_timeout or JOIN_TIMEOUT_S})
    try:  # validated again: some settings hold on one host only (runtime.radio_bundle_ms)
        return RunSpec.model_validate({**spec.model_dump(), "agent_hosts": hosts, "runtime": runtime.model_dump()})
    except ValueError as e:  # pydantic's ValidationError: its messages, without the spec it echoes
        why = "; ".join(err["msg"] for err in e.errors()) if hasattr(e, "errors") else str(e)
        raise LaunchError(f"--remote-agents: {_one_line(why)}") from None


JOIN_TIMEOUT_S = 300.0  # a run with remote agents waits this long for them by default


def main(argv: list[str] | None = None) -> int:
    """``commgen-swarm launch SCENARIO.yaml [--view] [--loss P] [--blackout D] ...``"""
    from commgen_swarm.runtime.zenoh_config import add_zenoh_config_arg

    ap = _Parser(prog="commgen-swarm launch", description="run a scenario through the Zenoh swarm runtime")
    ap.add_argument("scenario", help="scenario YAML file")
    ap.add_argument("--view", action="store_true", help="spawn a live Rerun viewer")
    ap.add_argument("--serve", nargs="?", type=int, const=9876, default=None, metavar="PORT",
                    help="also serve the recording over gRPC for a remote viewer, on all interfaces "
                    "(port 9876 if none given): rerun rerun+http://HOST:PORT/proxy")
    ap.add_argument("--connect-viewer", default=None, metavar="URL",
                    help="also stream to a viewer already running, e.g. rerun+http://10.0.0.5:9876/proxy")
    ap.add_argument("--no-record", action="store_true", help="no recorder (no .rrd)")
    ap.add_argument("--rrd", default=None, help="recording path (default <out>/recording.rrd)")
    ap.add_argument("--loss", type=float, default=None, help="per-receiver radio loss probability")
    ap.add_argument("--blackout", type=float, default=None, help="fraction of ticks with no messages")
    ap.add_argument("--timeout", type=_positive_float, default=None, help="wall-clock limit of the run (s)")
    ap.add_argument("--insecure", action="store_true",
                    help="no credentials and no access control (a debugging session: any local process "
                    "may then read and write every key of the run; docs/SECURITY.md)")
    ap.add_argument("--listen", default=None, metavar="tls/ADDR:PORT",
                    help="also serve other hosts' agents: the sensing router on ADDR:PORT, the radio router "
                    "on PORT+1, mutual TLS with a per-run CA (tcp/ only with --insecure); see --remote-agents")
    ap.add_argument("--remote-agents", action="append", default=None, metavar="RANGE",
                    help="leave these agents (e.g. 8-15) to another host, which starts them with `commgen-swarm "
                    "join`; repeat for more hosts (host0, host1, ...; join files in <out>/join/)")
    ap.add_argument("--join-timeout", type=_positive_float, default=None, metavar="S",
                    help=f"how long the world waits for every agent to come up (default {JOIN_TIMEOUT_S:g} s "
                    "with --remote-agents)")
    add_zenoh_config_arg(ap)
    add_run_args(ap)
    ns = ap.parse_args(argv)
    try:
        listen = parse_listen(ns)
        spec = build_spec(ns)
        launcher = Launcher(spec, record=not ns.no_record, view=ns.view, rrd_path=ns.rrd, quiet=ns.quiet,
                            wall_timeout_s=ns.timeout, serve_port=ns.serve, viewer_url=ns.connect_viewer,
                            listen=listen)
    except (LaunchError, ValueError) as e:
        print(f"launch: {_one_line(str(e))}", file=sys.stderr)
        return 2
    if not ns.quiet and ns.serve is not None:
        print(f"serving the recording: rerun rerun+http://{socket.gethostname()}:{ns.serve}/proxy")
    result = launcher.launch()
    if not ns.quiet and result.outcome is not None and not ns.no_record:
        print(f"recording: {ns.rrd or Path(result.out_dir) / 'recording.rrd'}")
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
