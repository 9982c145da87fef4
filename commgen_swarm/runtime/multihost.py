"""A run across hosts: the launching host's listen endpoints, agent ranges, and join files.

On host A, ``launch SCENARIO --listen tls/ADDR:PORT --remote-agents 8-15`` makes its sensing
router listen on ``tls/ADDR:PORT`` and its radio router on ``tls/ADDR:PORT+1`` (beside their
loopback endpoints), and writes ``<run folder>/join/host<k>.json`` for each ``--remote-agents``
group k: everything host k needs to run those agents (:class:`JoinFile`). On host B, ``join
tls/ADDR:PORT --agents 8-15 --credentials host0.json`` (:mod:`world.join`) starts them.

A join file is a secret (0600): it holds host k's TLS key and its processes' passwords. It holds
no other host's: host k's credentials admit only its own agents' keys on the routers of host A.
"""

from __future__ import annotations

import ipaddress
import json
import os
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from commgen_swarm.runtime.config import RunSpec

JOIN_DIR = "join"
JOIN_VERSION = 1
RADIO_PORT_OFFSET = 1  # the radio router listens on the sensing port + 1


class EndpointError(ValueError):
    """A bad ``--listen`` or ``join`` endpoint, or a bad agent range: one line."""


def parse_endpoint(text: str, insecure: bool, flag: str = "--listen") -> tuple[str, str, int]:
    """``[tls/|tcp/]HOST:PORT`` -> (protocol, host, port). TLS unless written ``tcp/``, which
    only ``--insecure`` allows (plaintext between hosts, asked for by name)."""
    proto, sep, rest = text.partition("/")
    if not sep:
        proto, rest = "tls", text
    if proto not in ("tls", "tcp"):
        raise EndpointError(f"{flag} {text!r}: protocol must be tls/ or tcp/")
    host, _, port_text = rest.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise EndpointError(f"{flag} {text!r}: expected HOST:PORT, e.g. tls/10.0.0.1:7447") from None
    if not host or not 1 <= port <= 65535 - RADIO_PORT_OFFSET:
        raise EndpointError(f"{flag} {text!r}: expected HOST:PORT with PORT in 1..{65535 - RADIO_PORT_OFFSET}")
    if _unspecified(host):
        raise EndpointError(f"{flag} {text!r}: give the address the other hosts dial (the TLS "
                            "certificate names it), not a wildcard")
    if proto == "tcp" and not insecure:
        raise EndpointError(f"{flag} {text!r}: plaintext between hosts needs --insecure by name "
                            f"(or use tls/{host}:{port})")
    return proto, host, port


def _unspecified(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


def endpoint(proto: str, host: str, port: int) -> str:
    h = f"[{host}]" if ":" in host else host
    return f"{proto}/{h}:{port}"


def parse_agents(text: str, n: int | None = None, flag: str = "--remote-agents") -> list[int]:
    """``8-15``, ``0,2,5-7`` -> sorted agent indices (each in ``[0, n)`` when ``n`` is given)."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        lo, dash, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi) if dash else int(lo)
        except ValueError:
            raise EndpointError(f"{flag} {text!r}: expected agent indices like 8-15 or 0,2,5-7") from None
        if a < 0 or b < a:
            raise EndpointError(f"{flag} {text!r}: {part!r} is not a range of agent indices")
        out.update(range(a, b + 1))
    if n is not None and out and max(out) >= n:
        raise EndpointError(f"{flag} {text!r}: the scenario has agents 0-{n - 1}")
    return sorted(out)


def format_agents(agents: list[int]) -> str:
    """[8, 9, 10, 12] -> '8-10,12' (the form :func:`parse_agents` reads)."""
    runs, start, prev = [], None, None
    for a in sorted(agents):
        if start is None:
            start = prev = a
        elif a == prev + 1:
            prev = a
        else:
            runs.append((start, prev))
            start = prev = a
    if start is not None:
        runs.append((start, prev))
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def agent_hosts(n: int, groups: list[list[int]]) -> list[int]:
    """[N] host of each agent (-1 local, k the k-th group); groups must not overlap."""
    hosts = [-1] * n
    for k, group in enumerate(groups):
        for i in group:
            if hosts[i] != -1:
                raise EndpointError(f"--remote-agents: agent {i} is given to two hosts")
            hosts[i] = k
    return hosts


class JoinFile(BaseModel):
    """What host k needs to run its agents of a run (written by the launcher, read by ``join``)."""

    model_config = ConfigDict(extra="forbid")

    version: int = Field(JOIN_VERSION, description="join file format")
    run_id: str
    host: int = Field(ge=0, description="k: this host's index")
    agents: list[int] = Field(description="the agents this host runs")
    sensing: str = Field(description="the launching host's sensing router endpoint")
    radio: str = Field(description="the launching host's radio router endpoint")
    spec: dict = Field(description="the run's RunSpec (the launching host's paths removed)")
    credentials: dict[str, str] = Field(default_factory=dict,
                                        description="user -> password of this host's processes (security on)")
    tls: dict[str, str] | None = Field(None, description="PEM texts: ca, cert, key (TLS on)")

    def run_spec(self) -> RunSpec:
        return RunSpec.model_validate(self.spec)


def join_spec(spec: RunSpec, sensing: str) -> dict:
    """The RunSpec a joining host starts from: the launching host's local paths and loopback
    endpoints removed (``join`` fills in its own)."""
    return spec.model_copy(update={
        "sensing_connect": [sensing], "radio_connect": [], "credentials_dir": None, "tls": None,
        "zenoh_config": None, "out_dir": ".", "expect_recorder": False,
    }).model_dump(mode="json")


def write_join_files(spec: RunSpec, out_dir: str | Path, sensing: str, radio: str,
                     host_tls: list | None, ca_pem: bytes | None) -> list[Path]:
    """One join file per remote host in ``out_dir/join`` (0700 folder, 0600 files)."""
    folder = Path(out_dir) / JOIN_DIR
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    base = join_spec(spec, sensing)
    paths = []
    for k in range(spec.remote_hosts()):
        agents = spec.agents_on(k)
        creds = {}
        if spec.security:
            from commgen_swarm.runtime import security

            for name in [*(f"agent{i}" for i in agents), *security.host_names(k)]:
                creds[name] = spec.credential(name)[1]
        tls = None
        if host_tls is not None:
            issued = host_tls[k]
            tls = {"ca": ca_pem.decode(), "cert": issued.cert_pem.decode(), "key": issued.key_pem.decode()}
        jf = JoinFile(run_id=spec.run_id, host=k, agents=agents, sensing=sensing, radio=radio, spec=base,
                      credentials=creds, tls=tls)
        path = folder / f"host{k}.json"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(jf.model_dump(mode="json"), indent=1))
        os.chmod(path, 0o600)
        paths.append(path)
    return paths
