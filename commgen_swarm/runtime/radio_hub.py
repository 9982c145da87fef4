"""The radio hub (``runtime.radio_bundle_ms``): every radio message in, one sample per receiver out.

Without the hub each receiver gets each peer's message as its own Zenoh sample, and Zenoh's cost
per sample (routing, the receive thread waking, the Python callback) is most of what a learned
agent spends on the radio at 32 agents all-to-all (docs/RUNTIME_COST.md). With it, the relay
process also runs this hub: a Zenoh session on the radio router that subscribes to every
``radio/<j>``, decides each (message, receiver) pair with the relay's own
:class:`~commgen_swarm.runtime.radio.LossDecider` (loss model, blackout, radio range, lifetime,
uplink loss: each receiver link draws from its own generator, as in the relay), and sends each
receiver the payloads it kept, byte for byte, as one sample on ``radio_in/<i>``
(:func:`~commgen_swarm.runtime.wire.encode_bundle`): as soon as they are due once every
talker's message of their tick is in, else ``radio_bundle_ms`` after the first of them. The hub
reaches the radio router over a Unix stream socket (``launcher.hub_endpoint``: on UDP its bursts
overflowed the router's receive buffer); the relay then decides nothing and passes every
datagram: the bundles still cross its UDP ports to the agents, so a socket that overflows under
load still loses real datagrams. A sender is heard once a tick and not beyond ``STATE_AHEAD``
ticks ahead of the world; no bundle holds more than a receiver takes (2n messages).

What differs from the datagram relay, stated plainly: the configured loss is drawn per message in
this process rather than per datagram on the wire (same model, same rate per receiver link); a
datagram lost to overload between the router and an agent now takes a bundle of messages with
it; a message waits up to ``radio_bundle_ms`` for its bundle. Lockstep: a dropped message reaches
its receiver as a tombstone inside the bundle, as the relay would send it. The receiver checks
each bundled payload as any radio message (:func:`~commgen_swarm.runtime.wire.radio_header`);
who sent it is vouched for by the hub, which accepts a message only on its sender's own key
(the radio router's rules let agent j put ``radio/<j>`` only, and only the relay's credential
put ``radio_in/*``).

:class:`BundleHub` holds the decisions and the bundling, without sockets or a clock of its own
(tested alone); :func:`serve_hub` runs it on a Zenoh session beside the relay's datapath.
"""

from __future__ import annotations

import collections
import threading
import time

from commgen_swarm.runtime import wire
from commgen_swarm.runtime.radio import DROP, STATE_AHEAD, STATE_WAIT_S, LossDecider
from commgen_swarm.runtime.zenoh_config import RADIO_RX_BUFFER_BYTES

# largest bundle: one Zenoh batch on the radio plane (its tx batch and the agents' rx buffer,
# RADIO_RX_BUFFER_BYTES), less room for Zenoh's own headers; a larger one goes out as several
BUNDLE_BYTES = RADIO_RX_BUFFER_BYTES - 512


class BundleHub:
    """Per-(message, receiver) decisions and per-receiver bundles.

    ``decide``: the loss decisions (link k = agent ``decide.agents[k]``); ``counters``: one
    counter set per link (the relay's, so its published link stats report the hub's
    decisions); ``talkers``: the agents that send and hear messages; ``n``: the run's agents;
    ``rejected``: where refused messages are counted (the relay's counter)."""

    def __init__(self, decide: LossDecider, counters: list, talkers, n: int, bundle_s: float,
                 max_bytes: int = BUNDLE_BYTES, rejected: wire.RejectCounter | None = None) -> None:
        self.decide = decide
        self.counters = counters
        self.n = int(n)
        self.bundle_s = float(bundle_s)
        self.max_bytes = int(max_bytes)
        talkers = set(int(a) for a in talkers)
        self.link_of = {a: k for k, a in enumerate(decide.agents)}
        self.receivers = [k for k, a in enumerate(decide.agents) if a in talkers]
        self.n_talkers = len(talkers)
        self.pending: dict[int, collections.deque] = {}  # link -> (due, tick, item), due ascending
        self.last_due = [0.0] * len(decide.agents)  # link -> latest due queued (order kept)
        self.held: list[tuple[float, int, bytes]] = []  # (give up at, sender, payload): radio range
        self.taken: dict[int, set[int]] = {}  # tick -> senders taken (one message each a tick)
        self.heard: dict[int, set[int]] = {}  # tick -> senders decided (the tick completes at all)
        self.complete_tick = -1  # the latest tick every talker's message was decided for: its
        # messages go out once due, without waiting bundle_s
        self.max_items = 2 * self.n  # what a receiver takes in one bundle (wire.decode_bundle)
        self.rejected = rejected if rejected is not None else wire.RejectCounter()
        self.wake: threading.Event | None = None  # set by serve_hub: wakes its thread
        self.bundles = 0  # samples sent
        self.bundled = 0  # payloads in them

    def take(self, sender: int, payload: bytes, now: float) -> None:
        """One message as it arrived on ``radio/<sender>``: checked (WireError, counted by the
        caller's guard), then decided for every receiver or, with a radio range, held until its
        tick's positions are known (at most ``STATE_WAIT_S``)."""
        h = wire.radio_header(payload, self.n, key_agent=sender)
        if h.lost:
            raise wire.WireError("field", "radio: a sender does not send tombstones")
        latest = self.decide.tick
        if latest >= 0 and h.tick > latest + STATE_AHEAD:  # not a tick the world has begun
            raise wire.WireError("future", f"radio tick {h.tick} > latest {latest} + {STATE_AHEAD}")
        taken = self.taken.setdefault(h.tick, set())
        if h.sender in taken:  # a sender speaks once a tick: a repeat would crowd the bundles
            raise wire.WireError("duplicate", f"a second message of tick {h.tick} from {h.sender}")
        taken.add(h.sender)
        if len(self.taken) > 2 * STATE_AHEAD + 8:
            for t in sorted(self.taken)[:-(2 * STATE_AHEAD + 8)]:
                del self.taken[t]
        if self.decide.awaits_state((h.tick, h.sender)):
            self.held.append((now + STATE_WAIT_S, h.sender, payload))
            return
        self._decide(h.tick, h.sender, payload, now)

    def release_held(self, now: float) -> None:
        """Decide the held messages whose tick's positions came, or that waited long enough
        (then the latest positions decide), in their order of arrival."""
        while self.held:
            due, sender, payload = self.held[0]
            tick = wire.radio_trailer(payload)[0]
            if now < due and self.decide.awaits_state((tick, sender)):
                return
            self.held.pop(0)
            self._decide(tick, sender, payload, now)

    def _decide(self, tick: int, sender: int, payload: bytes, now: float) -> None:
        """The verdict of each receiver link, as the relay's :meth:`LossDecider.downlink` gives
        it per datagram: the message's own (stale, expired) once, then per receiver the radio
        range and that link's loss draw (in the order of the links, one draw per receiver the
        message reaches). With nothing to draw (no loss, jitter or blackout) every receiver in
        range gets it, the loss models untouched as a draw would leave them."""
        d = self.decide
        net = d.settings
        latency = net.latency_ms * 1e-3
        item = wire.bundle_item(payload)
        up = self.link_of.get(sender)
        lost_for_all = False
        if up is not None:  # a sender's uplink loss: the message is lost for every receiver
            self.counters[up].up_sent += 1
            if d.uplink(up, len(payload), True, now) == DROP:
                self.counters[up].up_dropped += 1
                self.counters[up].exempt += int(d.tombstones)  # as the relay counts the tombstone it sends up
                lost_for_all = True
        late = None if lost_for_all else d.message_verdict(tick, now)
        near = d.range_row(tick, sender)
        blacked = tick in d.blackout
        certain = net.loss <= 0.0 and net.jitter_ms <= 0.0 and not blacked  # DELIVER, no draw
        agents = d.agents
        tombstone = None
        for k in self.receivers:
            a = agents[k]
            if a == sender:
                continue
            c = self.counters[k]
            if lost_for_all:
                if d.tombstones:
                    tombstone = tombstone or wire.bundle_item(wire.mark_lost(payload))
                    c.exempt += 1
                    self._queue(k, now + latency, tick, tombstone)
                continue
            if late is not None:  # not sent to the receiver: not a loss
                setattr(c, late, getattr(c, late) + 1)
                continue
            if near is not None and a < near.shape[0] and not near[a]:
                c.out_of_range += 1
                continue
            c.down_sent += 1
            if certain:
                d.links[k].bad = False  # what a draw at loss 0 leaves a Gilbert-Elliott link in
                c.down_delivered += 1
                self._queue(k, now + latency, tick, item)
                continue
            verdict, delay = d.link_verdict(k, blacked)
            if verdict == DROP:
                c.down_dropped += 1
                if d.tombstones:  # lockstep: the receiver learns the message's fate
                    tombstone = tombstone or wire.bundle_item(wire.mark_lost(payload))
                    self._queue(k, now + latency, tick, tombstone)
                continue
            c.down_delivered += 1
            self._queue(k, now + delay, tick, item)
        heard = self.heard.setdefault(tick, set())
        heard.add(sender)
        if len(heard) >= self.n_talkers:
            self.complete_tick = max(self.complete_tick, tick)
        if len(self.heard) > 8:
            for t in sorted(self.heard)[:-8]:
                del self.heard[t]

    def _queue(self, link: int, due: float, tick: int, item: bytes) -> None:
        due = max(due, self.last_due[link])  # a link's messages keep their order under jitter
        self.last_due[link] = due
        q = self.pending.get(link)
        if q is None:
            q = self.pending[link] = collections.deque()
        q.append((due, tick, item))

    def _send_at(self, q) -> float:
        """When a link's queue goes out: its first message's due time, plus ``bundle_s`` unless
        that message's tick is complete (every talker's message of it decided)."""
        due, tick, _ = q[0]
        return due if tick <= self.complete_tick else due + self.bundle_s

    def flush(self, now: float) -> list[tuple[int, bytes]]:
        """The bundles to send now, ``[(link, bundle)]``: each link's messages that are due, once
        the first of them belongs to a complete tick or has waited ``bundle_s``."""
        out: list[tuple[int, bytes]] = []
        for link in list(self.pending):
            q = self.pending[link]
            if now < self._send_at(q):
                continue
            items = []
            while q and q[0][0] <= now:
                items.append(q.popleft()[2])
            if not q:
                del self.pending[link]
            out += [(link, b) for b in self._pack(items)]
        return out

    def _pack(self, items: list[bytes]) -> list[bytes]:
        """``items`` (:func:`~commgen_swarm.runtime.wire.bundle_item`) as bundles of at most
        ``max_bytes`` (in order)."""
        if len(items) <= self.max_items and sum(map(len, items)) + wire.BUNDLE_OVERHEAD <= self.max_bytes:
            bundles = [wire.join_bundle(items)]  # the common case: one
            self.bundles += 1
            self.bundled += len(items)
            return bundles
        bundles, part, size = [], [], wire.BUNDLE_OVERHEAD
        for p in items:
            if part and (size + len(p) > self.max_bytes or len(part) >= self.max_items):
                bundles.append(wire.join_bundle(part))
                part, size = [], wire.BUNDLE_OVERHEAD
            part.append(p)
            size += len(p)
        if part:
            bundles.append(wire.join_bundle(part))
        self.bundles += len(bundles)
        self.bundled += len(items)
        return bundles

    def next_due(self) -> float | None:
        """When :meth:`flush` or :meth:`release_held` next has something to do (monotonic), or None."""
        due = [self._send_at(q) for q in self.pending.values()]
        if self.held:
            due.append(self.held[0][0])
        return min(due) if due else None


def serve_hub(hub: BundleHub, keys: wire.Keys, session_kwargs: dict, stop: threading.Event,
              lockstep: bool) -> threading.Thread:
    """Run ``hub`` on its own Zenoh session (the radio router, ``session_kwargs``) in a thread
    until ``stop``: messages in through a callback that only queues, decisions and bundles on
    the thread; its liveliness token (``alive/hub/0``) tells the world the hub hears. Returns
    the started thread (it closes the session when it ends)."""
    import zenoh

    from commgen_swarm.runtime.foreign_threads import kept
    from commgen_swarm.runtime.zenoh_config import session_config

    session = zenoh.open(session_config(radio=True, **session_kwargs))
    inbox: collections.deque = collections.deque(maxlen=max(4096, 16 * hub.n))
    overflow = [0]  # messages the full inbox pushed out (written by the callback only)
    hub.wake = wake = threading.Event()  # also set when a tick's positions come (held messages)

    def on_radio(sample) -> None:  # Zenoh's thread: queue only
        if len(inbox) == inbox.maxlen:
            overflow[0] += 1
        inbox.append((str(sample.key_expr), sample.payload.to_bytes()))
        wake.set()

    declared = []
    try:
        cc = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        pubs = {}
        for k in hub.receivers:
            pubs[k] = session.declare_publisher(
                keys.radio_in(hub.decide.agents[k]), reliability=zenoh.Reliability.BEST_EFFORT,
                congestion_control=cc, express=True, allowed_destination=zenoh.Locality.REMOTE)
            declared.append(pubs[k])
        declared.append(session.declare_subscriber(
            keys.radio_all, zenoh.handlers.Callback(kept(on_radio), indirect=False),
            allowed_origin=zenoh.Locality.REMOTE))
        declared.append(session.liveliness().declare_token(keys.alive("hub", 0)))
    except BaseException:
        _close(session, declared)
        raise

    def one_round(counted: int) -> int:
        due = hub.next_due()
        wait = 0.05 if due is None else max(0.0, min(0.05, due - time.monotonic()))
        if wait > 0 and not inbox:
            wake.wait(wait)
        wake.clear()
        now = time.monotonic()
        while inbox:
            key, data = inbox.popleft()
            try:
                hub.take(wire.Keys.last_index(key), data, now)
            except wire.WireError as e:
                hub.rejected.add("radio", e)
        hub.release_held(now)
        for link, bundle in hub.flush(time.monotonic()):
            pubs[link].put(bundle)
        lost = overflow[0]
        if lost > counted:
            hub.rejected.add("radio", wire.WireError("overflow", "the hub's inbox was full"), lost - counted)
        return lost

    def loop() -> None:
        counted = 0
        try:
            while not stop.is_set():
                try:
                    counted = one_round(counted)
                except Exception as e:  # never let one message or one put end the hub
                    hub.rejected.add("hub", wire.WireError("internal", type(e).__name__))
        finally:
            _close(session, declared)

    thread = threading.Thread(target=loop, name="radio-hub", daemon=True)
    thread.start()
    return thread


def _close(session, declared) -> None:
    for d in reversed(declared):
        try:
            d.undeclare()
        except Exception:
            pass
    session.close()
