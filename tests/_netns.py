"""Network-namespace "hosts" for the multi-host tests and benchmarks (root; Linux ``ip netns``).

:class:`Hosts` makes namespaces A, B (and C) joined by veth pairs, with addresses private to
them: A 10.0.0.1 and B 10.0.0.2 on one link, A 10.0.1.1 and C 10.0.1.2 on another (C routes to
10.0.0.0/24 through A). Each has its own loopback; nothing reaches the host's own interfaces.
Names are unique per use, and :meth:`Hosts.close` deletes the namespaces (their veths go with
them).

``python tests/_netns.py launch OUT --echo 4 --remote 2-3 --listen tls/10.0.0.1:7447 ...`` runs
the launcher on a spec of echo agents on lanes (no scenario file has echo agents): what the tests
and ``benchmarks/multihost.py`` run in namespace A.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
A_ADDR, B_ADDR, A_C_ADDR, C_ADDR = "10.0.0.1", "10.0.0.2", "10.0.1.1", "10.0.1.2"
_CLONE_NEWNET = 0x40000000


def why_not() -> str | None:
    """Why namespace hosts cannot be made here (None: they can)."""
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"cgprobe{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"ip netns add is not allowed here: {r.stderr.strip()[:120]}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = (["ip", "netns", "exec", ns, "ip"] if ns else ["ip"]) + list(args)
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")


class Hosts:
    """Namespaces A, B and (``third``) C; ``exec(host, argv)`` is the argv run in one of them."""

    def __init__(self, third: bool = True) -> None:
        tag = uuid.uuid4().hex[:6]
        self.ns = {"A": f"cgA{tag}", "B": f"cgB{tag}"}
        if third:
            self.ns["C"] = f"cgC{tag}"
        self.addr = {"A": A_ADDR, "B": B_ADDR, "C": C_ADDR}
        try:
            for name in self.ns.values():
                _ip("netns", "add", name)
                _ip("link", "set", "lo", "up", ns=name)
            self._link(f"vab{tag}", f"vba{tag}", "A", "B", A_ADDR, B_ADDR)
            if third:
                self._link(f"vac{tag}", f"vca{tag}", "A", "C", A_C_ADDR, C_ADDR)
                _ip("route", "add", "10.0.0.0/24", "via", A_C_ADDR, ns=self.ns["C"])
        except Exception:
            self.close()
            raise

    def _link(self, a_if: str, b_if: str, a: str, b: str, a_addr: str, b_addr: str) -> None:
        _ip("link", "add", a_if, "type", "veth", "peer", "name", b_if)
        for ifname, host, addr in ((a_if, a, a_addr), (b_if, b, b_addr)):
            _ip("link", "set", ifname, "netns", self.ns[host])
            _ip("addr", "add", f"{addr}/24", "dev", ifname, ns=self.ns[host])
            _ip("link", "set", ifname, "up", ns=self.ns[host])

    def exec(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def enter(self, host: str) -> None:
        """Move the calling process (a forked child) into ``host``'s network namespace."""
        fd = os.open(f"/var/run/netns/{self.ns[host]}", os.O_RDONLY)
        try:
            if ctypes.CDLL("libc.so.6", use_errno=True).setns(fd, _CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), "setns")
        finally:
            os.close(fd)

    def close(self) -> None:
        for name in self.ns.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)

    def __enter__(self) -> "Hosts":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def echo_spec(n: int, out: str, remote: list[str], network: dict, runtime: dict, security: bool = True,
              length: float = 3000.0):
    """A spec of ``n`` echo agents on far-apart lanes, ``remote`` agent ranges left to joining hosts."""
    sys.path.insert(0, str(REPO / "tests"))
    from _runtime_helpers import lanes, make_spec

    from commgen_swarm.runtime.multihost import agent_hosts, parse_agents

    spec = make_spec(lanes(n, length=length), ["echo"] * n, out, network=network, runtime=runtime,
                     security=security)
    groups = [parse_agents(r, n) for r in remote]
    return spec.model_copy(update={"agent_hosts": agent_hosts(n, groups) if groups else []})


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    from commgen_swarm.runtime.multihost import parse_endpoint
    from commgen_swarm.world.launcher import Launcher

    ap = argparse.ArgumentParser(description="launch echo agents on lanes (namespace host A)")
    ap.add_argument("command", choices=["launch"])
    ap.add_argument("out")
    ap.add_argument("--echo", type=int, required=True, help="number of agents")
    ap.add_argument("--remote", action="append", default=[], help="agent range left to a joining host")
    ap.add_argument("--listen", default=None)
    ap.add_argument("--network", default="{}", help="NetworkSection JSON")
    ap.add_argument("--runtime", default="{}", help="RuntimeSection JSON")
    ap.add_argument("--insecure", action="store_true")
    ap.add_argument("--timeout", type=float, default=300.0)
    ns = ap.parse_args(argv)
    spec = echo_spec(ns.echo, ns.out, ns.remote, json.loads(ns.network), json.loads(ns.runtime),
                     security=not ns.insecure)
    listen = parse_endpoint(ns.listen, ns.insecure) if ns.listen else None
    result = Launcher(spec, record=False, quiet=False, wall_timeout_s=ns.timeout, listen=listen).launch()
    return result.exit_code


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
