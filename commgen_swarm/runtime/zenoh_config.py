"""Zenoh session configs for the swarm runtime, and the usual Zenoh command-line flags.

Every runtime process takes zenoh-python's example flags (``--mode``, ``--connect/-e``,
``--listen/-l``, ``--config/-c``, ``--no-multicast-scouting``) so a run can span hosts through
routers. Defaults keep everything on loopback with scouting off, so no peer connects around the
lossy relay.

Two planes (see docs/RUNTIME.md):

* **sensing** (observations, actions, state, telemetry): TCP to a router, reliable; Zenoh's
  low-latency transport when the run allows it (:func:`sensing_transport`);
* **radio** (agent-to-agent messages): UDP through the lossy relay, with batching off (one message
  per datagram, so one drop is one message), a long lease and 10 keep-alives per lease
  (``lease=10000`` ms, ``keep_alive=10``). Keep-alive frames (1 byte) are below the relay's size
  exemption and never dropped, so at 95% loss the session lives on them; keep_alive=100 was
  measured to survive 95% loss when every frame was subject to it (docs/RUNTIME.md). Ten per
  lease (one a second) keeps a 9-second margin against a stalled relay, and costs a tenth of the
  datagrams (at 64 agents, ~1,300 datagrams/s through the relay and router at 100).
"""

from __future__ import annotations

import argparse
import json
import socket

import zenoh

RADIO_LEASE_MS = 10_000
RADIO_KEEP_ALIVE = 10
RADIO_WAIT_BEFORE_DROP_US = 5_000
# lockstep: every receiver waits for every message (or its tombstone), so the radio router's tx
# queue holds a message this long rather than drop it (measured: 3 CPU hogs, 6 agents, 1 in 4,500
# copies dropped there at 5 ms)
LOCKSTEP_WAIT_BEFORE_DROP_US = 1_000_000
# radio receive buffer and batch size (Zenoh's default 65535 is cleared for every datagram read:
# measured at 32 agents, a fifth of the agents' CPU went to it); the relay merges a receiver's
# waiting radio frames into datagrams of at most this size
RADIO_RX_BUFFER_BYTES = 8192
# Zenoh's low-latency transport does not fragment: a message must fit one batch. The sensing plane
# then uses 32 KiB batches (negotiated down on every link to the router) and the router drops any
# larger message on reassembly, so an oversized message from a client on the usual transport is
# dropped there instead of breaking the router's low-latency link onward (measured: a 200 kB
# message did, and actions were lost). A run asks for it only when its messages stay below
# LOW_LATENCY_MAX_BYTES (tests/test_runtime_sensing_transport.py checks both limits against this Zenoh).
LOW_LATENCY_BATCH_BYTES = 32 * 1024
LOW_LATENCY_MAX_BYTES = 30 * 1024


def add_zenoh_args(parser: argparse.ArgumentParser, prefix: str = "") -> argparse.ArgumentParser:
    """Add zenoh-python's usual session flags. ``prefix`` (e.g. ``"radio-"``) adds a second set
    for a second session: ``--radio-connect`` etc. (short forms only without a prefix)."""
    dest = prefix.replace("-", "_")
    short = (lambda s: [s]) if not prefix else (lambda s: [])
    parser.add_argument(*short("-m"), f"--{prefix}mode", dest=f"{dest}mode",
                        choices=["peer", "client", "router"], default=None,
                        help="Zenoh session mode (default: client)")
    parser.add_argument(*short("-e"), f"--{prefix}connect", dest=f"{dest}connect", action="append",
                        default=None, metavar="ENDPOINT", help="endpoint to connect to, e.g. tcp/127.0.0.1:7447")
    parser.add_argument(*short("-l"), f"--{prefix}listen", dest=f"{dest}listen", action="append",
                        default=None, metavar="ENDPOINT", help="endpoint to listen on")
    parser.add_argument(*short("-c"), f"--{prefix}config", dest=f"{dest}config", default=None,
                        metavar="FILE", help="a Zenoh JSON5 config file (flags override it)")
    parser.add_argument(f"--{prefix}no-multicast-scouting", dest=f"{dest}no_multicast_scouting",
                        action="store_true", default=True,
                        help="disable multicast scouting (always on here: runs stay on their routers)")
    return parser


def add_zenoh_config_arg(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Only Zenoh's ``--config/-c`` (for ``launch``, which makes its own routers and endpoints):
    the file every router and session of the run starts from (docs/SECURITY.md says what the
    runtime overrides)."""
    parser.add_argument("-c", "--config", default=None, metavar="FILE",
                        help="a Zenoh JSON5 config file every router and session of the run starts from "
                        "(the runtime overrides mode, endpoints, scouting, authentication and access control)")
    return parser


def zenoh_args_from(ns: argparse.Namespace, prefix: str = "") -> dict:
    """The keyword arguments of :func:`session_config` from parsed flags."""
    dest = prefix.replace("-", "_")
    return {
        "mode": getattr(ns, f"{dest}mode", None) or "client",
        "connect": getattr(ns, f"{dest}connect", None) or [],
        "listen": getattr(ns, f"{dest}listen", None) or [],
        "config_file": getattr(ns, f"{dest}config", None),
    }


def zenoh_argv(mode: str = "client", connect=(), listen=(), config_file=None, prefix: str = "") -> list[str]:
    """The inverse of :func:`zenoh_args_from`: flags for a child process."""
    out = [f"--{prefix}mode", mode]
    for e in connect:
        out += [f"--{prefix}connect", e]
    for e in listen:
        out += [f"--{prefix}listen", e]
    if config_file:
        out += [f"--{prefix}config", config_file]
    return out


def session_config(
    mode: str = "client",
    connect=(),
    listen=(),
    config_file: str | None = None,
    radio: bool = False,
    low_latency: bool = False,
    credential: tuple[str, str] | None = None,
    tls: dict | None = None,
) -> zenoh.Config:
    """A Zenoh config: loopback-friendly, no scouting, no shared memory, no timestamps.
    ``credential``: (user, password) this session authenticates with (a run's, see
    :mod:`commgen_swarm.runtime.security`); ``tls``: the run's CA and this host's certificate and key
    (``{"ca", "cert", "key"}`` paths, :mod:`commgen_swarm.runtime.tls`) for its ``tls/`` links.

    radio=True adds the radio-plane transport settings (batching off, lease 10 s, 10 keep-alives
    per lease); low_latency=True (sensing sessions only) Zenoh's low-latency transport
    (:func:`sensing_transport`). ``connect``/``listen`` are endpoint strings
    (``tcp/127.0.0.1:7447``, ``udp/127.0.0.1:7448``).
    """
    if radio and low_latency:
        raise ValueError("the radio plane does not use the low-latency transport (the relay merges frames)")
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"Zenoh mode must be peer, client or router, got {mode!r}")
    _set(conf, "mode", mode)
    _set(conf, "scouting/multicast/enabled", False)
    _set(conf, "scouting/gossip/enabled", False)
    _set(conf, "timestamping/enabled", {"router": False, "peer": False, "client": False})
    _set(conf, "transport/shared_memory/enabled", False)
    _set(conf, "adminspace/enabled", False)
    if connect:
        _set(conf, "connect/endpoints", list(connect))
    if listen:
        _set(conf, "listen/endpoints", list(listen))
    elif mode != "router":
        _set(conf, "listen/endpoints", [])
    if mode == "client":
        # a client that loses its router keeps retrying instead of giving up
        _set(conf, "connect/timeout_ms", -1)
        _set(conf, "connect/exit_on_failure", False)
    if radio:
        radio_transport(conf)
    if low_latency:
        sensing_transport(conf)
    if credential is not None:
        _set(conf, "transport/auth/usrpwd/user", credential[0])
        _set(conf, "transport/auth/usrpwd/password", credential[1])
    if tls is not None:
        tls_settings(conf, tls, listen=(mode == "router"))
    return conf


def tls_settings(conf: zenoh.Config, tls: dict, listen: bool = False) -> zenoh.Config:
    """Mutual TLS with a run's own CA on every ``tls/`` link of this config: the other end must
    show a certificate that CA signed (a router: its clients too), and a connecting end checks
    that the router's certificate names the address it dialled. ``listen``: this is a router
    that serves ``tls/`` endpoints with the same certificate."""
    _set(conf, "transport/link/tls/root_ca_certificate", str(tls["ca"]))
    _set(conf, "transport/link/tls/enable_mtls", True)
    _set(conf, "transport/link/tls/verify_name_on_connect", True)
    _set(conf, "transport/link/tls/connect_certificate", str(tls["cert"]))
    _set(conf, "transport/link/tls/connect_private_key", str(tls["key"]))
    if listen:
        _set(conf, "transport/link/tls/listen_certificate", str(tls["cert"]))
        _set(conf, "transport/link/tls/listen_private_key", str(tls["key"]))
    return conf


def sensing_transport(conf: zenoh.Config) -> zenoh.Config:
    """Zenoh's low-latency transport (QoS off, which it requires): a message is written to the
    link by the thread that puts it, with no transmission queue and no tx thread to wake. On two
    busy cores that thread hop was most of an action's trip: at 64 agents, from an agent's put to
    the world's callback, p50 7.5 -> 0.6 ms, p99 28 -> 12 ms; at 16 agents p50 1.4 -> 0.3 ms.
    It does not fragment: batches of :data:`LOW_LATENCY_BATCH_BYTES`, every message of a run below
    :data:`LOW_LATENCY_MAX_BYTES` (:meth:`commgen_swarm.runtime.config.RunSpec.sensing_low_latency`
    checks a run's). A link whose other end does not ask for it uses Zenoh's usual transport."""
    _set(conf, "transport/unicast/lowlatency", True)
    _set(conf, "transport/unicast/qos/enabled", False)
    _set(conf, "transport/link/tx/batch_size", LOW_LATENCY_BATCH_BYTES)
    return conf


def radio_transport(conf: zenoh.Config, buffers: bool = True, lockstep: bool = False) -> zenoh.Config:
    """Transport settings for the lossy radio plane (also needed on the router that serves it);
    ``buffers``: also its small receive buffer and batch size (not for the sensing router,
    which carries whole-swarm observations and states)."""
    _set(conf, "transport/link/tx/lease", RADIO_LEASE_MS)
    _set(conf, "transport/link/tx/keep_alive", RADIO_KEEP_ALIVE)
    _set(conf, "transport/link/tx/queue/batching/enabled", False)
    if buffers:
        _set(conf, "transport/link/rx/buffer_size", RADIO_RX_BUFFER_BYTES)
        _set(conf, "transport/link/tx/batch_size", RADIO_RX_BUFFER_BYTES)
    # a best-effort message is dropped when the tx queue has no room for this long (default 1 ms:
    # on two busy cores a scheduling hiccup, not a congested radio, then lost a message)
    _set(conf, "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
         LOCKSTEP_WAIT_BEFORE_DROP_US if lockstep else RADIO_WAIT_BEFORE_DROP_US)
    return conf


def router_config(listen, radio: bool = True, config_file: str | None = None, connect=(),
                  radio_buffers: bool = True, low_latency: bool = False, dictionary_file: str | None = None,
                  access_control: dict | None = None, credential: tuple[str, str] | None = None,
                  lockstep: bool = False, tls: dict | None = None) -> zenoh.Config:
    """A router listening on ``listen`` (TCP for sensing, UDP for the radio plane), optionally
    joined to other routers (``connect``); ``radio_buffers=False`` keeps Zenoh's own buffer and
    batch sizes (the sensing router); ``low_latency`` (the sensing router only): the low-latency
    transport's 32 KiB batches instead, and larger messages dropped on arrival
    (:func:`sensing_transport`); ``dictionary_file``, ``access_control``: the run's user/password
    table and role rules; ``credential``: what this router presents to the routers it connects to;
    ``lockstep``: the radio plane holds a message in a full queue rather than drop it; ``tls``:
    :func:`tls_settings` (a router serving or dialling ``tls/`` endpoints of a run across hosts)."""
    if low_latency and radio_buffers:
        raise ValueError("only the sensing router (radio_buffers=False) may use the low-latency transport")
    conf = session_config("router", listen=listen, connect=connect, config_file=config_file,
                          low_latency=low_latency, credential=credential, tls=tls)
    # authentication and access control (a run's: commgen_swarm.runtime.security); a session without a
    # credential in the dictionary is refused, every message filtered by its sender's role
    if dictionary_file is not None:
        _set(conf, "transport/auth/usrpwd/dictionary_file", str(dictionary_file))
    if access_control is not None:
        _set(conf, "access_control", access_control)
    if low_latency:  # what could not be forwarded on a low-latency link is dropped on arrival
        _set(conf, "transport/link/rx/max_message_size", LOW_LATENCY_BATCH_BYTES)
    if radio:
        radio_transport(conf, buffers=radio_buffers, lockstep=lockstep)
    return conf


def _set(conf: zenoh.Config, key: str, value) -> None:
    conf.insert_json5(key, json.dumps(value))


def free_ports(count: int, kind: int = socket.SOCK_STREAM) -> list[int]:
    """``count`` distinct free loopback ports (TCP and UDP both free), held open together while
    chosen so they differ. A port can in principle be taken again before use; callers bind soon."""
    socks, ports = [], []
    try:
        while len(ports) < count:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
            u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                u.bind(("127.0.0.1", port))
            except OSError:
                s.close()
                u.close()
                continue
            socks += [s, u]
            ports.append(port)
    finally:
        for s in socks:
            s.close()
    return ports
