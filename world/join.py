"""``commgen-swarm join tls/ADDR:PORT --agents 8-15 --credentials host0.json``: run some agents
of a run launched on another host.

The launching host (``launch SCENARIO --listen tls/ADDR:PORT --remote-agents 8-15``) wrote the
join file; this host starts, each a forked child (as the launcher's, with ``PR_SET_PDEATHSIG``)::

    radio router  udp/127.0.0.1:<U> for this host's agents, joined to the launching host's radio
                  router at tls/ADDR:PORT+1 (mutual TLS, credential radio_h<k>)
    relay         the lossy relay of this host's agents: one port per agent, the loss decisions
                  for every message they receive (wherever it was sent); its control session
                  (the world's clock, the radio model) at tls/ADDR:PORT as relay_h<k>
    agent i       one process per agent: sensing at tls/ADDR:PORT (agent<i>), radio through the relay

It exits when its agents have (the world's end): 0, or 2 when one died or the radio router or
relay did (they print which and how); 130 on SIGINT, 143 on SIGTERM. The world notices this
host's agents leave through liveliness within a second and the launcher reports it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from commgen_swarm.runtime.multihost import (EndpointError, JoinFile, RADIO_PORT_OFFSET, endpoint, format_agents,
                                     parse_agents, parse_endpoint)
from commgen_swarm.runtime.priority import idle_process, leave_idle_class, lower_process, restore_nice
from commgen_swarm.runtime.config import STARTED_FILE, RunSpec
from commgen_swarm.world.launcher import (ROUTER_GRACE_S, Child, LaunchError, _one_line, _Parser, _wait_file, describe_exit,
                            fork_child, run_agent, run_relay, run_router)


def load_join_file(path: str) -> JoinFile:
    """The join file at ``path``; LaunchError (one line) when unreadable or not a join file."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise LaunchError(f"--credentials {path}: cannot read it ({e.strerror or e})") from None
    try:
        jf = JoinFile.model_validate_json(text)
        jf.run_spec()
    except ValueError as e:
        raise LaunchError(f"--credentials {path}: not a join file ({_one_line(str(e))[:200]})") from None
    return jf


def check_request(jf: JoinFile, ns) -> tuple[str, str]:
    """The sensing and radio endpoints to dial, after checking the command against the join
    file (LaunchError): the same agents, TLS exactly when the file carries certificates."""
    try:
        proto, host, port = parse_endpoint(ns.endpoint, insecure=jf.tls is None, flag="join")
        agents = parse_agents(ns.agents, flag="--agents")
    except EndpointError as e:
        raise LaunchError(str(e)) from None
    if agents != jf.agents:
        raise LaunchError(f"--agents {ns.agents}: host{jf.host}'s join file is for agents "
                          f"{format_agents(jf.agents)}")
    if (proto == "tls") != (jf.tls is not None):
        raise LaunchError(f"join {ns.endpoint}: the run was launched "
                          + ("with TLS: use tls/" if jf.tls is not None else "--insecure: use tcp/"))
    return endpoint(proto, host, port), endpoint(proto, host, port + RADIO_PORT_OFFSET)


def _private(path: Path, text: str) -> str:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)
    return str(path)


def host_spec(jf: JoinFile, out: Path, sensing: str, relay_ports: list[int]) -> RunSpec:
    """This host's RunSpec: its credentials and TLS files written under ``out/credentials``
    (0700, 0600 files), sensing at ``sensing``, each of its agents' radio at its relay port."""
    spec = jf.run_spec()
    update: dict = {"sensing_connect": [sensing], "out_dir": str(out)}
    folder = out / "credentials"
    if jf.credentials:
        from commgen_swarm.runtime.security import write_credentials

        update["credentials_dir"] = str(write_credentials(folder, dict(jf.credentials)))
    if jf.tls is not None:
        folder.mkdir(parents=True, exist_ok=True)
        os.chmod(folder, 0o700)
        update["tls"] = {name: _private(folder / f"tls_{name}.pem", jf.tls[name]) for name in ("ca", "cert", "key")}
    port_of = dict(zip(jf.agents, relay_ports))
    update["radio_connect"] = [[f"udp/127.0.0.1:{port_of[i]}"] if i in port_of else [] for i in range(spec.n)]
    if spec.checkpoint:
        from commgen_swarm.resources import checkpoint_folder as _resolve_checkpoint

        update["checkpoint"] = _resolve_checkpoint(spec.checkpoint)
    if spec.checkpoint and not Path(update["checkpoint"]).exists():
        raise LaunchError(f"checkpoint {spec.checkpoint} is not on this host: run join from a clone of "
                          "the repository (or copy the checkpoint to that path)")
    return spec.model_copy(update=update)


def radio_security(spec: RunSpec, jf: JoinFile) -> dict | None:
    """This host's radio router: its own agents' credentials and rules, and the credential it
    shows the launching host's radio router (None with security off)."""
    if not spec.security:
        return None
    from commgen_swarm.runtime import security

    return {"dictionary_file": str(Path(spec.credentials_dir) / security.DICTIONARY_FILE),
            "access_control": security.radio_acl(spec.run_id, spec.n, agents=jf.agents, upstream="tls"),
            "credential": spec.credential(security.host_radio(jf.host))}


def probe_session(spec: RunSpec, name: str, timeout_s: float) -> int:
    """A forked child: open one session to the launching host's sensing router as ``name``
    (TLS and credential checked at its handshake); 0 when it opened within ``timeout_s``."""
    import zenoh

    from commgen_swarm.runtime.zenoh_config import session_config

    conf = session_config(**spec.session_kwargs(name))
    conf.insert_json5("connect/timeout_ms", json.dumps(int(timeout_s * 1000)))
    conf.insert_json5("connect/exit_on_failure", "true")
    try:
        zenoh.open(conf).close()
    except zenoh.ZError as e:
        print(f"probe: {e}", flush=True)
        return 3
    return 0


class Joiner:
    """Start, supervise and stop this host's processes of a run."""

    def __init__(self, jf: JoinFile, sensing: str, radio: str, out: Path, quiet: bool = False,
                 wall_timeout_s: float | None = None, connect_timeout_s: float = 30.0) -> None:
        self.jf, self.sensing, self.radio, self.out = jf, sensing, radio, out
        self.connect_timeout_s = connect_timeout_s
        self.quiet = quiet
        self.wall_timeout_s = wall_timeout_s
        self.children: list[Child] = []
        self.interrupted = 0
        self.failures: list[str] = []

    def _log(self, msg: str) -> None:
        if not self.quiet:
            print(f"join host{self.jf.host}: {msg}", flush=True)

    def _reap(self) -> None:
        for c in self.children:
            if c.rc is None:
                try:
                    pid, status = os.waitpid(c.pid, os.WNOHANG)
                except ChildProcessError:
                    c.rc = -1
                    continue
                if pid:
                    c.rc = os.waitstatus_to_exitcode(status)

    def _stop(self, roles, timeout: float) -> None:
        for role in roles:
            group = [c for c in self.children if c.role == role and c.rc is None]
            for c in group:
                if c.role in ("router", "relay"):  # a lowered radio plane gets the CPU back to exit
                    leave_idle_class(c.pid)
                    restore_nice(c.pid)
                try:
                    os.kill(c.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout
            while any(c.rc is None for c in group) and time.monotonic() < deadline:
                self._reap()
                time.sleep(0.02)
            for c in group:
                if c.rc is None:
                    os.kill(c.pid, signal.SIGKILL)
        while any(c.rc is None for c in self.children if c.role in roles):
            self._reap()
            time.sleep(0.02)

    def run(self) -> int:
        old = {s: signal.signal(s, lambda signum, _: setattr(self, "interrupted", signum))
               for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._run()
        finally:
            if any(c.rc is None for c in self.children):
                self._stop(["agent", "relay", "router"], 2.0)
            for s, h in old.items():
                signal.signal(s, h)

    def _run(self) -> int:
        from commgen_swarm.runtime.zenoh_config import free_ports

        jf = self.jf
        udp, *relay_ports = free_ports(1 + len(jf.agents))
        spec = host_spec(jf, self.out, self.sensing, relay_ports)
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        from commgen_swarm.agents.adapters import preload

        preload(spec)  # heavy imports and weights once, before any fork
        import commgen_swarm.agents.agent_process  # noqa: F401

        from commgen_swarm.runtime.security import host_relay

        probe = fork_child("probe", "probe", lambda: probe_session(spec, host_relay(jf.host), self.connect_timeout_s),
                           str(logs / "probe.log"))
        _, status = os.waitpid(probe.pid, 0)
        if os.waitstatus_to_exitcode(status) != 0:
            return self._fail(f"no session at {self.sensing} within {self.connect_timeout_s:g} s: a wrong address "
                              "or port, a closed port, the run is over, or this join file is not for the run "
                              "listening there", logs)
        ready = logs / ".radio_router.ready"
        ready.unlink(missing_ok=True)
        (self.out / STARTED_FILE).unlink(missing_ok=True)  # the relay writes it at the world's first tick
        self.children.append(fork_child(
            "radio_router", "router",
            lambda: run_router([f"udp/127.0.0.1:{udp}"], [self.radio], ready=str(ready),
                               security=radio_security(spec, jf), lockstep=spec.runtime.mode == "lockstep",
                               tls=spec.tls), str(logs / "radio_router.log")))
        if not _wait_file(ready, 15.0):
            return self._fail("the radio router did not come up", logs)
        self.children.append(fork_child(
            "relay", "relay", lambda: run_relay(spec, udp, relay_ports, [self.sensing], agents=jf.agents,
                                                name=host_relay(jf.host), host=jf.host), str(logs / "relay.log")))
        for i in jf.agents:
            self.children.append(fork_child(f"agent{i}", "agent", lambda i=i: run_agent(spec, i),
                                            str(logs / f"agent{i}.log")))
        self.spec = spec
        self._log(f"agents {format_agents(jf.agents)} of run {jf.run_id} joining {self.sensing} "
                  f"(radio {self.radio}); logs in {logs}")
        return self._supervise(logs)

    def _fail(self, why: str, logs: Path) -> int:
        self._log(f"failed: {why} (logs: {logs})")
        self._stop(["agent", "relay", "router"], 2.0)
        return 2

    def _lower_radio_plane(self, spec: RunSpec) -> bool:
        """Realtime, once the world's first tick reached this host's relay: the radio router and
        relay drop to ``runtime.radio_nice`` and the idle class, as on the launching host (the
        agents act before the emulated radio gets CPU time). Returns whether it is done."""
        rt = spec.runtime
        if rt.mode == "lockstep" or (rt.radio_nice == 0 and not rt.radio_idle):
            return True
        if not (self.out / STARTED_FILE).exists():
            return False
        for c in self.children:
            if c.rc is None and c.role in ("router", "relay"):
                lower_process(c.pid, rt.radio_nice)
                if rt.radio_idle:
                    idle_process(c.pid)
        return True

    def _supervise(self, logs: Path) -> int:
        deadline = None if self.wall_timeout_s is None else time.monotonic() + self.wall_timeout_s
        reported: set[str] = set()
        lowered = False
        while True:
            self._reap()
            lowered = lowered or self._lower_radio_plane(self.spec)
            if self.interrupted:
                self._log(f"interrupted ({signal.Signals(self.interrupted).name}): stopping")
                self._stop(["agent", "relay", "router"], 2.0)
                return 128 + self.interrupted
            for c in self.children:
                if c.role == "agent" and c.rc not in (None, 0) and c.name not in reported:
                    reported.add(c.name)
                    self.failures.append(f"{c.name} {describe_exit(c.rc)}")
                    self._log(f"{c.name} died: {describe_exit(c.rc)} (log: {logs / (c.name + '.log')})")
            dead = [c for c in self.children if c.role in ("router", "relay") and c.rc is not None]
            if dead:
                return self._fail(f"{dead[0].name} {describe_exit(dead[0].rc)}", logs)
            if all(c.rc is not None for c in self.children if c.role == "agent"):
                break
            if deadline is not None and time.monotonic() > deadline:
                return self._fail(f"wall-clock timeout {self.wall_timeout_s} s", logs)
            time.sleep(0.05)
        self._stop(["relay"], 1.0)
        self._stop(["router"], ROUTER_GRACE_S)
        self._log(self.summary())
        return 2 if self.failures else 0

    def summary(self) -> str:
        """The relay's totals of this host's links (its loss decisions)."""
        try:
            c = json.loads((self.out / "rejects" / "relay_counters.json").read_text())
        except (OSError, ValueError):
            return "done (no relay counters)"
        sent, dropped = c.get("down_sent", 0), c.get("down_dropped", 0)
        return (f"done; this host's relay decided {sent} messages to its agents: {dropped} lost "
                f"({dropped / max(sent, 1):.3f}), {c.get('down_delivered', 0)} delivered; "
                + (f"failures: {'; '.join(self.failures)}" if self.failures else "every agent exited cleanly"))


def main(argv: list[str] | None = None) -> int:
    """``commgen-swarm join tls/ADDR:PORT --agents 8-15 --credentials host0.json``"""
    ap = _Parser(prog="commgen-swarm join", description="run some agents of a run launched on another host")
    ap.add_argument("endpoint", help="the launching host's --listen endpoint, e.g. tls/10.0.0.1:7447")
    ap.add_argument("--agents", required=True, metavar="RANGE", help="the agents to run here, e.g. 8-15 "
                    "(as the launcher's --remote-agents)")
    ap.add_argument("--credentials", required=True, metavar="FILE",
                    help="the join file the launcher wrote (<run folder>/join/host<k>.json), copied here")
    ap.add_argument("--out", default=None, help="this host's run folder (default runs/<run id>-host<k>)")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit (s)")
    ap.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                    help="give up when the launching host's router admits no session within S seconds (30)")
    ap.add_argument("--quiet", action="store_true")
    ns = ap.parse_args(argv)
    try:
        jf = load_join_file(ns.credentials)
        sensing, radio = check_request(jf, ns)
        out = Path(ns.out or Path("runs") / f"{jf.run_id}-host{jf.host}")
        from commgen_swarm.world.launcher import check_writable_folder

        check_writable_folder(out, "--out")
        joiner = Joiner(jf, sensing, radio, out, quiet=ns.quiet, wall_timeout_s=ns.timeout,
                        connect_timeout_s=ns.connect_timeout)
        return joiner.run()
    except LaunchError as e:
        print(f"join: {_one_line(str(e))}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
