"""The radio plane's user-space lossy UDP relay.

The kernel here has no ``tc netem``, and Zenoh has no random loss, so agent-to-agent messages are
degraded by this relay, which sits between each agent's radio session (Zenoh over UDP, batching
off) and the router's UDP endpoint::

    agent i radio session --udp--> relay port P_i --(upstream socket per client)--> router UDP
    agent i radio session <--udp-- relay port P_i <-- loss / latency / blackout --- router UDP

Each agent gets its own relay port, so link ``i`` *is* agent ``i``: the per-link counters name the
agent. One upstream socket is kept per (port, client address), so a reconnecting client gets a
fresh Zenoh link. Exactly what "loss p" means is documented in
:mod:`commgen_swarm.runtime.config`: the loss model applies to the router -> receiver leg, one
datagram per (message, receiver), so p is the per-receiver loss.

A radio datagram is recognised by the trailer of its payload (:func:`commgen_swarm.runtime.wire.radio_trailer`:
the payload ends the datagram), which carries the message's tick and sender: blackouts are decided
by that tick (:func:`~commgen_swarm.runtime.config.blackout_schedule`, computed once per setting,
the mask model's definition), and the radio range by the sender's and receiver's positions at that
tick (from the world's state). The world publishes a tick's state before its observations, but
on the sensing plane, so a message can reach the relay first: with a radio range on, a datagram
of a tick whose positions have not arrived waits for them (and its link's later datagrams behind
it, to keep their order) up to ``STATE_WAIT_S``; only then do the latest positions decide. Every
radio datagram is subject to the loss model.

Zenoh sends keep-alives only on an *idle* link, and a router busy sending data that the relay
drops is not idle: with enough loss and little traffic a receiver hears nothing for a whole lease
and its session expires (measured: 2 agents, loss 1.0, both radio sessions lost within 25 s). So
when the relay drops a data datagram on a link that has passed nothing for ``KEEPALIVE_S`` (Zenoh's
own keep-alive interval here: lease / keep_alive = 1 s), it passes a keep-alive frame in its place,
as the sender would have sent had it been idle. The frame is Zenoh's own KeepAlive (1.x encodes
it as the single byte 0x04; the relay also adopts any KeepAlive frame it forwards): it carries no
sequence number, so it changes nothing but the lease. Messages are still lost exactly as the loss
model says.

Delivery: a receiver's datagrams that passed the loss model are sent in bursts (one per receive
round, or after ``coalesce_ms``), and the radio frames of a burst are merged into datagrams of up to
``RADIO_RX_BUFFER_BYTES`` (:func:`merge_frames`): Zenoh reads a UDP datagram as a batch of
transport messages, so back-to-back frames are read as the same messages one by one. Each message
was still kept or dropped on its own; the merge only spares the receiver a wake-up and a system
call per message, which at 32 agents all-to-all was most of what a message cost.

Other datagrams follow the facts in docs/RUNTIME.md (what the radio plane relies on): Zenoh's
open handshake (4 small datagrams, sent once) fails under loss, so none is dropped before the
relay is *armed* (the world's first tick, or ``arm_after_s`` for standalone use), and those
shorter than ``exempt_below_bytes`` (handshake
and keep-alive frames) are never dropped. Settings can change while running (a
:data:`~commgen_swarm.runtime.wire.Keys.radio_control` message, or :meth:`Relay.update`); per-link
counters are published on :data:`~commgen_swarm.runtime.wire.Keys.radio_stats`.

Why one file of ~800 lines: the radio plane's socket side (relay, router links, delivery) and
its loss decisions (:class:`LossDecider`, socket-free and tested alone) are one data path whose
counters must agree; they are kept together so one datagram's fate is read in one place.
"""

from __future__ import annotations

import argparse
import heapq
import json
import random
import selectors
import signal
import socket
import sys
import threading
import time

import numpy as np

from commgen_swarm.runtime import wire
from commgen_swarm.runtime.config import NetworkSection, blackout_schedule, in_radio_range
from commgen_swarm.seeding import mix_seed
from commgen_swarm.runtime.zenoh_config import RADIO_KEEP_ALIVE, RADIO_LEASE_MS, RADIO_RX_BUFFER_BYTES

_RECV = 65535
KEEPALIVE_S = RADIO_LEASE_MS / RADIO_KEEP_ALIVE / 1000.0  # Zenoh's own keep-alive interval here
_ZENOH_KEEPALIVE_ID = 0x04  # Zenoh transport message id of KeepAlive (a 1-byte datagram on UDP)
STATE_WAIT_S = 0.02  # radio range: how long a datagram may wait for its tick's positions
_ZENOH_FRAME_ID = 0x05  # ... of Frame (a Fragment, 0x06, runs to the datagram's end: never merged)
# upstream sockets: one per client (source address) of a link, at most CLIENTS_PER_LINK per link;
# a client the router never answered is forgotten after PENDING_IDLE_S, one quiet both ways for
# IDLE_S (two and a half leases: a live radio session sends a keep-alive every second)
CLIENTS_PER_LINK = 4
PENDING_IDLE_S = 3.0
IDLE_S = 2.5 * RADIO_LEASE_MS / 1000.0
REAP_EVERY_S = 0.5
STATE_AHEAD = 4  # a world state more than this many ticks past the latest is rejected (future)


class LinkModel:
    """Loss state of one receiver link: Bernoulli or Gilbert-Elliott, stepped per data datagram."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.bad = False
        self.last_due = 0.0

    def drop(self, net: NetworkSection) -> bool:
        p = net.loss
        if net.model == "bernoulli":
            return p > 0.0 and self.rng.random() < p
        if p >= 1.0:
            return True
        if p <= 0.0:
            self.bad = False
            return False
        # two-state chain with all-loss bad state: mean burst L -> r = 1/L (bad -> good);
        # stationary loss p = q / (q + r) -> q = p r / (1 - p) (good -> bad)
        r = 1.0 / net.burst_length
        q = min(1.0, p * r / (1.0 - p))
        if self.bad:
            if self.rng.random() < r:
                self.bad = False
        elif self.rng.random() < q:
            self.bad = True
        return self.bad


# verdicts of the loss decisions (LossDecider): what becomes of one datagram on one link
DELIVER = "deliver"  # passes, after ``delay``
DROP = "drop"  # lost: the loss model or a blackout (a tombstone in lockstep)
EXEMPT = "exempt"  # not a radio message and never dropped (handshake, keep-alive, before arming)
STALE = "stale"  # of a tick the world has left: no receiver can use it
EXPIRED = "expired"  # past its lifetime (realtime): every comm window closed
OUT_OF_RANGE = "out_of_range"  # the receiver is out of the sender's radio range at its tick


class LossDecider:
    """The relay's decisions, without sockets or a clock of its own (``now`` is passed in): for
    each datagram on a receiver's link (:meth:`downlink`) or a sender's (:meth:`uplink`), one
    verdict, drawn from that link's own loss model. One relay runs per host, each deciding only
    for the receivers on its host, so every (message, receiver) pair gets exactly one decision
    wherever sender and receiver run.

    ``links``: the agent of each link (link k carries agent ``links[k]``'s radio session): loss
    draws are seeded by the agent, so a relay serving agents 8-15 draws what a single-host
    relay draws for those agents. Positions, senders and receivers are agent ids."""

    def __init__(self, links: list[int], settings: NetworkSection | None = None, seed: int = 0,
                 horizon: int | None = None, max_tick: int | None = None, tombstones: bool = False,
                 arm_after_s: float | None = None, t0: float = 0.0) -> None:
        self.agents = [int(a) for a in links]
        self.tombstones = bool(tombstones)
        self.max_tick = max_tick  # the run's last tick: a state past it is not the world's
        self.horizon = horizon  # T of the blackout schedule (the episode's time limit in ticks)
        self.settings = settings or NetworkSection()
        self.blackout = self._schedule(self.settings)
        self.positions: dict[int, np.ndarray] = {}  # tick -> [N, 2], the last few ticks
        self._in_range: tuple | None = None  # (tick, [N, N] mask, range, exact tick)
        self.seed = int(self.settings.seed if self.settings.seed is not None else seed)
        self.links = [LinkModel(mix_seed(self.seed, a)) for a in self.agents]
        self.uplinks = [LinkModel(mix_seed(self.seed, 500_000 + a)) for a in self.agents]
        self.tick = -1
        self.tick_seen: dict[int, float] = {}  # tick -> when its state reached the relay (the last few)
        self.armed = False
        self.arm_after_s = arm_after_s
        self.t0 = t0

    def _schedule(self, net: NetworkSection) -> frozenset[int]:
        if net.blackout > 0 and self.horizon is None:
            raise ValueError("a blackout needs the episode horizon (Relay(horizon=T), --horizon)")
        return blackout_schedule(net.blackout_seed, net.blackout, self.horizon or 0)

    def update(self, changes: dict) -> NetworkSection:
        """Change settings (validated; raises pydantic.ValidationError or ValueError). A new
        blackout fraction or seed recomputes the schedule."""
        net = NetworkSection.model_validate({**self.settings.model_dump(), **changes})
        self.blackout = self._schedule(net)
        self.settings = net
        return self.settings

    def set_tick(self, tick: int, positions=None, now: float = 0.0) -> None:
        """The world's state of ``tick`` came at ``now`` (arms the decisions; positions [N, 2]
        feed the radio range)."""
        if positions is not None:  # copy-on-write: the datapath thread reads it without a lock
            kept = {t: p for t, p in self.positions.items() if t >= tick - 8}
            kept[tick] = np.asarray(positions, dtype=np.float64)
            self.positions = kept
        if tick not in self.tick_seen:
            seen = {t: at for t, at in self.tick_seen.items() if t >= tick - 8}
            seen[tick] = now
            self.tick_seen = seen  # copy-on-write, as positions
        self.tick = max(self.tick, tick)
        self.armed = True

    def check_state_tick(self, tick: int) -> None:
        """Reject (WireError) a world state far past the latest: the world publishes every tick,
        in order, so a jump of more than ``STATE_AHEAD`` is not the world's (a forged state with
        tick 10^6 would otherwise make every real message look stale)."""
        if self.max_tick is not None and tick > self.max_tick:
            raise wire.WireError("future", f"state tick {tick} > the run's last tick {self.max_tick}")
        if self.tick >= 0 and tick > self.tick + STATE_AHEAD:
            raise wire.WireError("future", f"state tick {tick} > latest {self.tick} + {STATE_AHEAD}")

    def is_armed(self, now: float) -> bool:
        if not self.armed and self.arm_after_s is not None and now - self.t0 >= self.arm_after_s:
            self.armed = True
        return self.armed

    def in_range(self, tick: int, receiver: int, sender: int) -> bool:
        """Whether agent ``receiver`` is in radio range of agent ``sender`` at ``tick`` (the
        positions of that tick, else of the latest tick known; in range when none is known)."""
        r = self.settings.radio_range_m
        if r is None:
            return True
        cached = self._in_range
        if (cached is None or cached[0] != tick or cached[2] != r
                or (not cached[3] and tick in self.positions)):
            known = self.positions
            pos = known.get(tick)
            exact = pos is not None
            if pos is None:
                if not known:
                    return True
                pos = known[max(known)]
            cached = self._in_range = (tick, in_radio_range(pos, r), r, exact)
        m = cached[1]
        if receiver >= m.shape[0] or sender >= m.shape[0]:
            return True
        return bool(m[receiver, sender])

    def awaits_state(self, hdr) -> bool:
        """Radio range on and this message's tick newer than every position known: the world's
        state of that tick is still on its way (published before the tick's observations, but
        on another path)."""
        return (hdr is not None and self.settings.radio_range_m is not None and bool(self.positions)
                and hdr[0] > max(self.positions))

    def uplink(self, link: int, size: int, radio: bool, now: float) -> str:
        """A datagram from link ``link``'s agent towards the router: EXEMPT, DELIVER or DROP
        (``uplink_loss``: lost for every receiver at once)."""
        net = self.settings
        if not radio and (size < net.exempt_below_bytes or not self.is_armed(now)):
            return EXEMPT
        if net.uplink_loss > 0 and self.uplinks[link].rng.random() < net.uplink_loss:
            return DROP
        return DELIVER

    def downlink(self, link: int, size: int, hdr, now: float) -> tuple[str, float]:
        """A datagram from the router to link ``link``'s agent (``hdr``: its radio trailer
        (tick, sender), or None): the verdict and, for DELIVER, the delay to add (latency and
        jitter). Draws from the link's loss model once per radio message that reaches the loss
        decision (and its jitter once per delivered one)."""
        net = self.settings
        if hdr is None and (size < net.exempt_below_bytes or not self.is_armed(now)):
            return EXEMPT, 0.0
        blacked = False
        if hdr is not None:
            tick, sender = hdr
            late = self.message_verdict(tick, now)
            if late is not None:
                return late, 0.0
            if net.radio_range_m is not None and not self.in_range(tick, self.agents[link], sender):
                return OUT_OF_RANGE, 0.0
            blacked = tick in self.blackout
        # a foreign data datagram (no trailer) meets the loss model too, with no tick to black out
        return self.link_verdict(link, blacked)

    def message_verdict(self, tick: int, now: float) -> str | None:
        """What :meth:`downlink` decides for a message of ``tick`` whatever its receiver: STALE
        (the world has left its tick: no receiver can use it), EXPIRED (past its lifetime), or
        None (each receiver's own decision follows)."""
        if tick < self.tick:
            return STALE
        if not self.tombstones and now - self.tick_seen.get(tick, now) > self.settings.lifetime_s():
            return EXPIRED
        return None

    def link_verdict(self, link: int, blacked: bool) -> tuple[str, float]:
        """The loss model's draw on receiver link ``link`` (DROP, or DELIVER and its delay), for
        a message its tick's blackout (``blacked``) does not already drop."""
        net = self.settings
        model = self.links[link]
        if blacked or model.drop(net):
            return DROP, 0.0
        delay = net.latency_ms * 1e-3
        if net.jitter_ms > 0:
            delay += max(0.0, model.rng.gauss(0.0, net.jitter_ms * 1e-3))
        return DELIVER, delay

    def range_row(self, tick: int, sender: int) -> np.ndarray | None:
        """[N] bool: which agents are in radio range of ``sender`` at ``tick`` (as
        :meth:`in_range` decides each pair), or None with no radio range (everyone)."""
        if self.settings.radio_range_m is None:
            return None
        self.in_range(tick, 0, sender)  # fills the cache for this tick
        cached = self._in_range
        if cached is None or sender >= cached[1].shape[0]:
            return None
        return cached[1][:, sender]


class _Counters:
    __slots__ = ("up_sent", "up_dropped", "down_sent", "down_dropped", "down_delivered", "exempt",
                 "out_of_range", "stale", "expired")

    def __init__(self) -> None:
        for k in self.__slots__:
            setattr(self, k, 0)


class _Client:
    """One client (source address) of a link: its upstream socket, and when it was last heard
    from either side (``last_reply`` None until the router first answers it)."""

    __slots__ = ("sock", "created", "last_in", "last_reply")

    def __init__(self, sock: socket.socket, now: float) -> None:
        self.sock = sock
        self.created = self.last_in = now
        self.last_reply: float | None = None

    def expired(self, now: float) -> bool:
        if self.last_reply is None:
            return now - self.created > PENDING_IDLE_S
        return now - max(self.last_in, self.last_reply) > IDLE_S


class Relay:
    """Lossy UDP relay with one listening port per agent link.

    upstream: (host, port) of the router's UDP endpoint; ports: the relay port of each agent
    (index = agent id; 0 = pick a free one, see :attr:`ports`).
    """

    def __init__(self, upstream: tuple[str, int], ports: list[int], settings: NetworkSection | None = None,
                 seed: int = 0, host: str = "127.0.0.1", arm_after_s: float | None = None,
                 horizon: int | None = None, merge_bytes: int = RADIO_RX_BUFFER_BYTES,
                 max_tick: int | None = None, tombstones: bool = False, agents: list[int] | None = None,
                 decides: bool = True) -> None:
        """``agents``: the agent of each port (default: port k is agent k; a joining host's
        relay serves only its own agents); ``decides`` False: pass every datagram both ways (the
        radio hub, :mod:`commgen_swarm.runtime.radio_hub`, decides each message instead)."""
        self.upstream = upstream
        self.decides = bool(decides)
        self.merge_bytes = int(merge_bytes)  # largest merged datagram (0: never merge)
        self._t0 = time.monotonic()
        # lockstep: a dropped radio message is passed as a tombstone (wire.mark_lost), so each
        # receiver knows every message's fate and waits for all of them instead of a wall-clock
        # window; no lifetime expiry then (a lockstep tick takes as long as it takes)
        self.decide = LossDecider(list(range(len(ports))) if agents is None else list(agents), settings,
                                  seed=seed, horizon=horizon, max_tick=max_tick, tombstones=tombstones,
                                  arm_after_s=arm_after_s, t0=self._t0)
        if len(self.decide.agents) != len(ports):
            raise ValueError(f"{len(ports)} relay ports for {len(self.decide.agents)} agents")
        self.sel = selectors.DefaultSelector()
        self.listen: list[socket.socket] = []
        for p in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind((host, int(p)))
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ, ("listen", len(self.listen)))
            self.listen.append(s)
        self.ports = [s.getsockname()[1] for s in self.listen]
        self.counters = [_Counters() for _ in ports]
        self.clients: dict[tuple[int, tuple], _Client] = {}  # (link, client address) -> its upstream
        self.clients_per_link = CLIENTS_PER_LINK
        self._next_reap = 0.0
        self.queue: list = []  # (due, seq, link, data, addr, radio): datagrams held for latency / jitter
        self.out: dict[int, list] = {}  # link -> datagrams to deliver in the link's next burst
        self.out_since: dict[int, float] = {}  # link -> when its oldest waiting datagram came
        # Zenoh's KeepAlive frame (1.x: one header byte, id 0x04); replaced by the frames seen
        self.keepalive: bytes | None = bytes([_ZENOH_KEEPALIVE_ID])
        self.last_down = [0.0] * len(ports)  # link -> when it last passed a datagram to its agent
        self.last_up = [0.0] * len(ports)  # link -> ... to the router
        self._seq = 0
        self.rejected = wire.RejectCounter()
        self.reaped = 0  # upstream sockets closed because their client went quiet
        self._stop = threading.Event()
        # radio range: link -> [(key, data, give up at)] held, in order, until the world's state
        # of their tick says who is in range; set_tick wakes the datapath through this pair
        self.held: dict[int, list] = {}
        self._wake_r, self._wake_w = socket.socketpair()
        for w in (self._wake_r, self._wake_w):
            w.setblocking(False)
        self.sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))

    # ---------------------------------------------------------------- control
    # the decisions' state, read as the relay's own (one object decides: self.decide)
    settings = property(lambda self: self.decide.settings)
    blackout = property(lambda self: self.decide.blackout)
    tick = property(lambda self: self.decide.tick)
    tick_seen = property(lambda self: self.decide.tick_seen)
    positions = property(lambda self: self.decide.positions)
    links = property(lambda self: self.decide.links)
    tombstones = property(lambda self: self.decide.tombstones)

    @property
    def armed(self) -> bool:
        return self.decide.armed

    @armed.setter
    def armed(self, value: bool) -> None:
        self.decide.armed = bool(value)

    def update(self, changes: dict) -> NetworkSection:
        """Change settings while running (validated; raises pydantic.ValidationError or
        ValueError). A new blackout fraction or seed recomputes the schedule."""
        return self.decide.update(changes)

    def set_tick(self, tick: int, positions=None) -> None:
        """The world's state of ``tick`` (arms the relay; positions [N, 2] feed the radio range)."""
        self.decide.set_tick(tick, positions, time.monotonic())
        if self.held:
            try:
                self._wake_w.send(b"!")
            except OSError:  # full (already woken) or closed
                pass

    def in_range(self, tick: int, receiver: int, sender: int) -> bool:
        return self.decide.in_range(tick, receiver, sender)

    def check_state_tick(self, tick: int) -> None:
        self.decide.check_state_tick(tick)

    def stop(self) -> None:
        self._stop.set()

    def stats(self) -> wire.LinkStats:
        c = self.counters
        return wire.LinkStats(
            time=time.monotonic() - self._t0, tick=self.tick, agents=list(self.decide.agents),
            up_sent=[x.up_sent for x in c], up_dropped=[x.up_dropped for x in c],
            down_sent=[x.down_sent for x in c], down_dropped=[x.down_dropped for x in c],
            down_delivered=[x.down_delivered for x in c], exempt=[x.exempt for x in c],
            settings=self.settings.model_dump(mode="json"), out_of_range=[x.out_of_range for x in c],
            stale=[x.stale for x in c], expired=[x.expired for x in c],
        )

    # ---------------------------------------------------------------- datapath
    def _adopt_keepalive(self, data: bytes) -> None:
        """Remember a KeepAlive frame passing through (the form the stand-ins then use)."""
        if len(data) == 1 and data[0] & 0x1F == _ZENOH_KEEPALIVE_ID:
            self.keepalive = data

    def _stand_in(self, last_passed: float, now: float) -> bytes | None:
        """The keep-alive to pass in place of a dropped datagram when the link has passed nothing
        for ``KEEPALIVE_S`` (it would otherwise go silent for a lease), else None."""
        if self.keepalive is None or now - last_passed < KEEPALIVE_S:
            return None
        return self.keepalive

    def _client_socket(self, link: int, addr, now: float) -> socket.socket | None:
        """The upstream socket of this client of ``link``: a new one while the link has fewer
        than ``clients_per_link``; None (the datagram is dropped, counted) when it is full."""
        key = (link, addr)
        client = self.clients.get(key)
        if client is None:
            if sum(1 for (lk, _) in self.clients if lk == link) >= self.clients_per_link:
                self._reap(now, force=True)
                if sum(1 for (lk, _) in self.clients if lk == link) >= self.clients_per_link:
                    full = wire.WireError("full", f"link {link}: {self.clients_per_link} clients")
                    self.rejected.add("datagram", full)
                    return None
            up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            up.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            up.connect(self.upstream)
            up.setblocking(False)
            self.sel.register(up, selectors.EVENT_READ, ("up", key))
            client = self.clients[key] = _Client(up, now)
        client.last_in = now
        return client.sock

    def _reap(self, now: float, force: bool = False) -> int:
        """Close the upstream sockets of clients gone quiet (:meth:`_Client.expired`); at most
        every ``REAP_EVERY_S`` unless ``force``. Returns how many were closed."""
        if not force and now < self._next_reap:
            return 0
        self._next_reap = now + REAP_EVERY_S
        gone = [key for key, c in self.clients.items() if c.expired(now)]
        for key in gone:
            c = self.clients.pop(key)
            try:
                self.sel.unregister(c.sock)
            except (KeyError, ValueError):
                pass
            c.sock.close()
        self.reaped += len(gone)
        return len(gone)

    def _uplink(self, link: int, data: bytes, addr, now: float) -> None:
        up = self._client_socket(link, addr, now)
        if up is None:
            return
        if not self.decides:
            self._send_up(up, link, data, now)
            return
        c = self.counters[link]
        radio = wire.radio_trailer(data) is not None
        verdict = self.decide.uplink(link, len(data), radio, now)
        if verdict == EXEMPT:
            c.exempt += 1
            self._adopt_keepalive(data)
        else:
            c.up_sent += 1
            if verdict == DROP:
                c.up_dropped += 1
                lost = wire.mark_lost(data) if (self.tombstones and radio) else None
                data = lost if lost is not None else self._stand_in(self.last_up[link], now)
                if data is None:
                    return
                c.exempt += 1
        self._send_up(up, link, data, now)

    def _send_up(self, up: socket.socket, link: int, data: bytes, now: float) -> None:
        self.last_up[link] = now
        try:
            up.send(data)
        except OSError:
            pass

    def _awaits_state(self, hdr) -> bool:
        return self.decide.awaits_state(hdr)

    def _release_held(self, now: float) -> float | None:
        """Pass on each link's held datagrams, in order, once their tick's positions are known
        (or they waited ``STATE_WAIT_S``: then the latest positions decide). Returns when the
        next one gives up waiting, or None."""
        next_due = None
        for link in list(self.held):
            q = self.held[link]
            while q:
                key, data, due = q[0]
                if now < due and self._awaits_state(wire.radio_trailer(data)):
                    next_due = due if next_due is None else min(next_due, due)
                    break
                q.pop(0)
                self._downlink(key, data, now, released=True)
            if not q:
                del self.held[link]
        return next_due

    def _downlink(self, key, data: bytes, now: float, released: bool = False) -> None:
        link, addr = key
        if not self.decides:  # the hub decided already: a data frame (a bundle) may share a datagram
            self._deliver(link, data, addr, now, bool(data) and data[0] & 0x1F == _ZENOH_FRAME_ID)
            return
        net, c = self.settings, self.counters[link]
        delay = 0.0
        hdr = wire.radio_trailer(data)
        if not released:
            held = self.held.get(link)
            if held is not None:  # the link waits for a tick's state: keep its datagrams in order
                held.append((key, data, now + STATE_WAIT_S))
                return
            if self._awaits_state(hdr):
                self.held[link] = [(key, data, now + STATE_WAIT_S)]
                return
        frame = bool(data) and data[0] & 0x1F == _ZENOH_FRAME_ID
        if hdr is None and wire.is_tombstone(data):  # an uplink drop's tombstone: decided already
            c.exempt += 1
            self._send_in_order(link, data, addr, now, net.latency_ms * 1e-3, frame)
            return
        verdict, delay = self.decide.downlink(link, len(data), hdr, now)
        if verdict == EXEMPT:
            c.exempt += 1
            self._adopt_keepalive(data)
        elif verdict in (STALE, EXPIRED, OUT_OF_RANGE):  # not sent to the receiver: not a loss
            setattr(c, verdict, getattr(c, verdict) + 1)
            return
        else:
            c.down_sent += 1
            if verdict == DROP:
                c.down_dropped += 1
                lost = wire.mark_lost(data) if (self.tombstones and hdr is not None) else None
                if lost is not None:  # the receiver learns the message is lost, not what it said,
                    # when it would have come (in its link's order: Zenoh drops a frame older than
                    # the last; no jitter draw, so the loss draws stay the realtime mode's)
                    self._send_in_order(link, lost, addr, now, net.latency_ms * 1e-3, frame)
                    return
                stand_in = self._stand_in(self.last_down[link], now)
                if stand_in is not None:
                    c.exempt += 1
                    self._deliver(link, stand_in, addr, now)
                return
            c.down_delivered += 1
        self._send_in_order(link, data, addr, now, delay, hdr is not None and frame)  # radio: mergeable

    def _send_in_order(self, link: int, data: bytes, addr, now: float, delay: float, radio: bool) -> None:
        """Deliver now, or after ``delay`` behind the link's earlier datagrams (order preserved)."""
        if delay <= 0.0 and not self.queue:
            self._deliver(link, data, addr, now, radio)
            return
        due = max(now + delay, self.links[link].last_due)  # order preserved per link
        self.links[link].last_due = due
        self._seq += 1
        heapq.heappush(self.queue, (due, self._seq, link, data, addr, radio))

    def _deliver(self, link: int, data: bytes, addr, now: float, radio: bool = False) -> None:
        """Queue a datagram for the receiver's next burst (see :meth:`_flush`); ``radio``: it
        carries one radio message (a Zenoh data frame), so it may share a datagram with others."""
        self.last_down[link] = now
        box = self.out.get(link)
        if box is None:
            self.out[link] = [(data, addr, radio)]
            self.out_since[link] = now
        else:
            box.append((data, addr, radio))

    def _flush(self, now: float) -> float | None:
        """Send each link's waiting datagrams back to back once the oldest has waited
        ``coalesce_ms`` (0: at the end of every receive round). A receiver then wakes once per
        burst instead of once per datagram, which is what a datagram costs most at scale.
        Returns when the next link is due, or None."""
        hold = self.settings.coalesce_ms * 1e-3
        next_due = None
        for link in list(self.out):
            since = self.out_since[link]
            if now - since >= hold:
                sock = self.listen[link]
                for data, addr in merge_frames(self.out.pop(link), self.merge_bytes):
                    try:
                        sock.sendto(data, addr)
                    except OSError:
                        pass
                del self.out_since[link]
            elif next_due is None or since + hold < next_due:
                next_due = since + hold
        return next_due

    def run(self, on_tick=None, tick_period: float = 0.2) -> None:
        """Serve until :meth:`stop`. ``on_tick(relay)`` is called every ``tick_period`` seconds
        (publishing the counters)."""
        next_report = time.monotonic() + tick_period
        flush_due = held_due = None
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = min(next_report, self.queue[0][0] if self.queue else next_report,
                          flush_due if flush_due is not None else next_report,
                          held_due if held_due is not None else next_report) - now
            for key, _ in self.sel.select(max(0.0, min(timeout, 0.05))):
                kind, ident = key.data
                sock = key.fileobj
                if kind == "wake":
                    try:
                        while sock.recv(4096):
                            pass
                    except OSError:
                        pass
                    continue
                for _ in range(64):  # drain a burst without re-polling
                    try:
                        if kind == "listen":
                            data, addr = sock.recvfrom(_RECV)
                        else:
                            data = sock.recv(_RECV)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    now = time.monotonic()
                    self._handle(kind, ident, data, addr if kind == "listen" else None, now)
            now = time.monotonic()
            self._reap(now)
            held_due = self._release_held(now) if self.held else None
            while self.queue and self.queue[0][0] <= now:
                _, _, link, data, addr, radio = heapq.heappop(self.queue)
                self._deliver(link, data, addr, now, radio)
            flush_due = self._flush(now) if self.out else None
            if now >= next_report:
                next_report = now + tick_period
                if on_tick is not None:
                    on_tick(self)

    def _handle(self, kind: str, ident, data: bytes, addr, now: float) -> None:
        """One datagram: from an agent (``listen``) or from the router for a client (``up``).
        Whatever it holds, it never stops the relay: an error is counted and the datagram dropped."""
        try:
            if kind == "listen":
                self._uplink(ident, data, addr, now)
            else:
                client = self.clients.get(ident)
                if client is None:  # reaped while its datagram was on the way
                    return
                client.last_reply = now
                self._downlink(ident, data, now)
        except Exception as e:
            self.rejected.add("datagram", wire.WireError("internal", type(e).__name__))

    def close(self) -> None:
        for s in [self._wake_r, self._wake_w] + list(self.listen) + [c.sock for c in self.clients.values()]:
            try:
                self.sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        self.sel.close()


def merge_frames(items: list, limit: int) -> list[tuple[bytes, object]]:
    """One receiver's waiting datagrams ``[(data, addr, radio)]`` as the datagrams to send: runs
    of radio datagrams to one address joined into one datagram of at most ``limit`` bytes.

    Zenoh reads a UDP datagram as a batch, a sequence of transport messages, and each radio
    datagram (batching off) is one data frame with its own sequence number; back-to-back frames
    in order are therefore a valid batch, read as the same messages one by one. The loss model
    has already decided each message's fate: merging changes how many datagrams the receiver
    wakes up for (one per burst instead of one per message), not which messages it gets.
    Anything else (handshake, keep-alive, a fragment of a large message, foreign datagrams) goes
    out alone, unchanged. Every receiver must read datagrams of ``limit`` bytes: the radio
    sessions' receive buffer is set to it (:data:`~commgen_swarm.runtime.zenoh_config.RADIO_RX_BUFFER_BYTES`);
    a receiver configured with a smaller one would cut merged datagrams short."""
    out: list[tuple[bytes, object]] = []
    run: list[bytes] = []
    run_addr = None
    size = 0
    for data, addr, radio in items:
        if run and (not radio or addr != run_addr or size + len(data) > limit):
            out.append((b"".join(run) if len(run) > 1 else run[0], run_addr))
            run, size = [], 0
        if radio and limit > 0:
            run.append(data)
            run_addr = addr
            size += len(data)
        else:
            out.append((data, addr))
    if run:
        out.append((b"".join(run) if len(run) > 1 else run[0], run_addr))
    return out


# -------------------------------------------------------------------- process entry point
def serve(relay: Relay, run_id: str | None, n_agents: int, zenoh_kwargs: dict | None,
          host: int | None = None, on_armed=None, hub=None, hub_kwargs: dict | None = None,
          lockstep: bool = False) -> None:
    """Run the relay with its Zenoh control session (ticks in, control in, counters out).
    ``host``: the relay of joining host k: it publishes no counters (the launching host's relay
    does, for the recorder) and answers the world's ``host/<k>`` query with where it runs;
    ``on_armed()``: called once, when the world's first state arrives (its first tick);
    ``hub``: a :class:`~commgen_swarm.runtime.radio_hub.BundleHub` on this relay's decisions and
    counters, run on its own radio session (``hub_kwargs``) beside the datapath."""
    session = None
    report = None
    hub_thread = None
    if hub is not None and run_id is None:
        raise ValueError("the radio hub needs the run's keys (run_id)")
    if run_id is not None:
        import zenoh

        from commgen_swarm.runtime.zenoh_config import session_config

        keys = wire.Keys(run_id)
        session = zenoh.open(session_config(**(zenoh_kwargs or {})))

        def on_state(sample):
            st = wire.decode_state(sample.payload.to_bytes(), n_agents)
            relay.check_state_tick(st.tick)
            first = not relay.armed
            relay.set_tick(st.tick, st.position)
            if hub is not None and hub.held and hub.wake is not None:  # messages wait for these positions
                hub.wake.set()
            if first and on_armed is not None:
                on_armed()

        def on_control(sample):
            try:
                relay.update(wire.decode_radio_control(sample.payload.to_bytes()))
            except wire.WireError:
                raise
            except ValueError as e:  # pydantic.ValidationError
                raise wire.WireError("field", str(e)[:200]) from None

        guard = relay.rejected.guard
        subs = [session.declare_subscriber(keys.state, guard("state", on_state)),
                session.declare_subscriber(keys.radio_control, guard("radio_control", on_control))]
        if host is None:
            pub = session.declare_publisher(keys.radio_stats)
            subs.append(session.liveliness().declare_token(keys.alive("relay", 0)))

            def report(r: Relay) -> None:
                pub.put(wire.encode_link_stats(r.stats()))
        else:
            about = json.dumps({"host": host, "hostname": socket.gethostname(), "agents": relay.decide.agents})
            subs.append(session.declare_queryable(
                keys.host(host), guard("host_query", lambda q: q.reply(keys.host(host), about))))
    try:
        if hub is not None:
            from commgen_swarm.runtime.radio_hub import serve_hub

            hub_thread = serve_hub(hub, keys, hub_kwargs or {}, relay._stop, lockstep)
        relay.run(on_tick=report)
    finally:
        if hub_thread is not None:
            hub_thread.join(timeout=5.0)
        if session is not None:
            try:
                if report is not None:
                    report(relay)
                for s in subs:
                    s.undeclare()
            finally:
                session.close()
        relay.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m commgen_swarm.runtime.radio --upstream 127.0.0.1:7448 --ports 9000,9001 ...``"""
    from commgen_swarm.runtime.zenoh_config import add_zenoh_args, zenoh_args_from

    ap = argparse.ArgumentParser(prog="commgen-swarm-relay", description=__doc__.split("\n")[0])
    ap.add_argument("--upstream", required=True, help="router UDP endpoint host:port")
    ap.add_argument("--ports", required=True, help="comma-separated relay ports, one per agent (0 = any)")
    ap.add_argument("--network", default="{}", help="NetworkSection as JSON")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--run-id", default=None, help="subscribe to this run's ticks and control key")
    ap.add_argument("--arm-after", type=float, default=None, help="arm loss after this many seconds")
    ap.add_argument("--horizon", type=int, default=None,
                    help="episode horizon T in ticks (needed for a blackout schedule)")
    add_zenoh_args(ap)
    ns = ap.parse_args(argv)
    host, _, port = ns.upstream.rpartition(":")
    try:
        net = NetworkSection.model_validate(json.loads(ns.network))
        ports = [int(p) for p in ns.ports.split(",")]
    except (ValueError, json.JSONDecodeError) as e:
        ap.error(f"bad --network or --ports: {e}")
    try:
        relay = Relay((host or "127.0.0.1", int(port)), ports, net, seed=ns.seed, arm_after_s=ns.arm_after,
                      horizon=ns.horizon)
    except ValueError as e:
        ap.error(str(e))
    signal.signal(signal.SIGTERM, lambda *_: relay.stop())
    signal.signal(signal.SIGINT, lambda *_: relay.stop())
    print(json.dumps({"ports": relay.ports}), flush=True)
    serve(relay, ns.run_id, len(ports), zenoh_args_from(ns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
