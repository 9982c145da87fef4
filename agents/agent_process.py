"""One agent of the swarm runtime: one OS process, two Zenoh sessions.

Each tick ``t`` (driven by the world's observation on ``obs/<i>``):

1. a communicating agent encodes its message m_i(t) from its observation and publishes it on the
   radio plane (``radio/<i>``, best effort, through the lossy relay);
2. it gathers its peers' tick-``t`` messages until all have arrived (all peers, or the peers the
   world lists: in radio range, alive) or its comm window closes: realtime, after
   ``network.comm_window_ms``; lockstep, once every peer's message or its tombstone (the relay's
   notice that the loss model dropped it) is in, so the window is counted in messages and a
   loaded machine changes nothing; both never later than the world's action deadline for the
   tick (the observation's ``budget``) less the time the agent needs to act; a message of an
   earlier tick is discarded (counted as late), one more than a tick ahead is rejected, and
   messages are never carried over;
3. it acts on its observation and what it heard (``act/<i>``, reliable) and publishes telemetry
   (``telemetry/<i>``: plan, peers heard); when nothing records (``RunSpec.telemetry_plans``
   off), the plan-less report rides inside the action instead, one message per tick.

The radio callback (a Zenoh thread) only queues the sample and wakes the main thread once enough
have arrived to complete the tick; decoding and validation happen on the main thread, lazily (a
stale message is counted from its trailer, its numbers never decoded). This keeps the per-message
cost low: at 64 agents all-to-all each agent hears ~630 messages a second.

Done agents keep messaging (they are still obstacles with an observation) but send no action.
The process exits when the world says the run is over (``world/end``), when the world's
liveliness token disappears, or on SIGINT/SIGTERM.

``python -m commgen_swarm.agents.agent_process --spec run.json --agent 3 [zenoh flags] [--radio-... flags]``
"""

from __future__ import annotations

import argparse
import collections
import os
import signal
import sys
import threading
import time

import numpy as np
import zenoh

from commgen_swarm.agents.adapters import make_adapter
from commgen_swarm.policies.registry import COMMUNICATING_POLICIES
from commgen_swarm.runtime import wire
from commgen_swarm.compute import one_thread_per_process
from commgen_swarm.runtime.foreign_threads import kept
from commgen_swarm.runtime.priority import lower_other_threads
from commgen_swarm.runtime.config import RunSpec, in_radio_range, radio_listen_range
from commgen_swarm.runtime.zenoh_config import add_zenoh_args, session_config, zenoh_args_from

_DEBUG = bool(os.environ.get("COMMGEN_DEBUG_TIMING"))  # per-tick timing lines in the agent's log


class AgentProcess:
    """The tick loop of agent ``index`` (sessions opened by :meth:`run`)."""

    def __init__(self, spec: RunSpec, index: int, adapter=None,
                 sensing: dict | None = None, radio: dict | None = None) -> None:
        self.spec = spec
        self.index = index
        self.n = spec.n
        self.keys = wire.Keys(spec.run_id)
        self.adapter = adapter if adapter is not None else make_adapter(spec.policies[index], index, spec)
        self.sensing_kw = sensing or spec.session_kwargs(f"agent{index}")
        self.radio_kw = radio or spec.session_kwargs(f"agent{index}", radio_agent=index)
        self.peers = {j for j, p in enumerate(spec.policies)
                      if j != index and p in COMMUNICATING_POLICIES}
        self.window = spec.network.comm_window_ms * 1e-3
        self.rejected = wire.RejectCounter()
        self.cond = threading.Condition()
        self.latest: wire.Obs | None = None
        self.current_tick = -1
        self.closed_tick = -1
        # tick -> sender -> (header, payload): checked but for the numbers' finiteness, which
        # _take checks for all of a tick's messages at once
        self.inbox: dict[int, dict[int, tuple[wire.RadioHeader, bytes]]] = {}
        self.late_radio = 0
        self.stop = threading.Event()
        self.ticks = 0
        self.t_obs = 0.0  # when the latest observation arrived (monotonic)
        self._t_recv = 0.0  # ... and when the one being handled did
        self._t_last_obs = time.monotonic()  # when the main thread last took one (or start-up)
        # radio samples not yet decoded (bounded: a flood drops the oldest, never grows memory)
        self._rx: collections.deque = collections.deque(maxlen=max(4096, 16 * self.n))
        self._want = 1 << 30  # wake the main thread once this many samples are queued
        self._rx_ready = threading.Event()
        self._n_rx = 0
        self._act_s = 0.0  # running estimate of the time from window close to action sent
        self._act_cpu_s = 0.0  # ... and of the CPU time that takes (this thread's)
        # the agents deciding on this host's cores at once, should every window close together
        self._host_share = len(spec.agents_on(spec.host_of(index))) / max(1, len(os.sched_getaffinity(0)))
        self._radio_keys = [self.keys.radio(j) for j in range(self.n)]
        # runtime.radio_bundle_ms: the relay's hub sends this agent's messages as bundles, one
        # sample carrying many (commgen_swarm.runtime.radio_hub); it vouches for their senders
        self._bundled = spec.runtime.radio_bundle_ms is not None
        self._bundle_key = self.keys.radio_in(index)
        self._items_in = 0  # messages the queued bundles hold (written by the callback only)
        self._items_out = 0  # ... of those, taken by the main thread (written by it only)
        self._radio = None  # the radio session, and what is declared on it
        self._radio_pub = self._radio_token = self._radio_all = None
        self._radio_subs: dict[int, object] = {}  # radio range on: one subscriber per nearby peer
        # a direct callback on Zenoh's receive thread: keep that thread's Python state (see
        # commgen_swarm.runtime.foreign_threads: otherwise every message makes and frees one)
        self._radio_cb = kept(self.rejected.guard("radio", self._on_radio))
        self._bundle_cb = kept(self.rejected.guard("radio", self._on_bundle))
        poll_ms = spec.runtime.radio_poll_ms
        self._poll_s = None if poll_ms is None else poll_ms * 1e-3  # None: a callback per message
        self._rejoin = threading.Event()  # start-up: the world asks for a new radio session
        self._reopened_at = -1e9
        self.rejoins = 0
        self._away: dict[int, int] = {}  # peer -> ticks it has been out of the listen range

    # ------------------------------------------------------------------ callbacks (zenoh threads)
    def obs_ahead(self, now: float) -> int:
        """How many ticks past the one after its current tick an observation may be: 1, plus the
        ticks the world could have started since the last observation taken (wall time over
        the realtime period, rounded up, plus one). A forged observation far in the future
        is rejected (``future``) instead of making every later real one look stale."""
        period = self.spec.dt / self.spec.runtime.speed
        return 2 + int((now - self._t_last_obs) / period)

    def _on_obs(self, sample) -> None:
        try:
            m = wire.decode_obs(sample.payload.to_bytes(), self.n, key_agent=self.index)
            with self.cond:
                now = time.monotonic()
                wire.check_tick(m.tick, self.current_tick + 1, ahead=self.obs_ahead(now))
                if self.latest is None or m.tick > self.latest.tick:
                    self.latest = m
                    self.t_obs = now
                self.cond.notify_all()
        except wire.WireError as e:
            self.rejected.add("obs", e)

    def _on_radio(self, sample) -> None:
        """Zenoh thread: queue only (deque.append is atomic); wake the main thread when enough
        samples are waiting to possibly complete the tick it gathers."""
        rx = self._rx
        rx.append(sample)
        self._n_rx += 1
        if len(rx) >= self._want:
            self._rx_ready.set()

    def _on_bundle(self, sample) -> None:
        """Zenoh thread, bundles: queue its bytes; wake the main thread once the queued bundles
        hold enough messages to possibly complete its tick (each says how many it holds)."""
        raw = sample.payload.to_bytes()
        self._rx.append(raw)
        self._n_rx += 1
        self._items_in += min(wire.bundle_count(raw), 2 * self.n)
        if self._items_in - self._items_out >= self._want:
            self._rx_ready.set()

    def _radio_handler(self):
        """What a radio subscription delivers to: the queueing callback (:meth:`_on_radio`), or
        with ``runtime.radio_poll_ms`` a bounded ring inside Zenoh (a flood drops the oldest),
        read by the main thread (:meth:`_waiting_samples`): no Python, no GIL, on Zenoh's receive
        thread per message."""
        if self._poll_s is None:
            return zenoh.handlers.Callback(self._bundle_cb if self._bundled else self._radio_cb, indirect=False)
        return zenoh.handlers.RingChannel(self._rx.maxlen)

    def _waiting_samples(self):
        """Main thread: the radio samples waiting, oldest first (per subscription)."""
        rx = self._rx
        while rx:
            yield rx.popleft()
        if self._poll_s is None:
            return
        subs = [self._radio_all] if self._radio_all is not None else list(self._radio_subs.values())
        for sub in subs:
            if sub is None:
                continue
            while (sample := sub.try_recv()) is not None:
                self._n_rx += 1
                yield sample

    def _drain(self, tick: int) -> None:
        """Main thread: check the queued radio samples' headers into ``inbox`` (this tick and
        the next); count late ones (their tick's window closed), reject the rest. A bundle
        (``runtime.radio_bundle_ms``) is checked as a bundle, then each message in it as one."""
        for sample in self._waiting_samples():
            try:
                if not self._bundled:
                    self._file(sample.payload.to_bytes(), str(sample.key_expr), tick)
                    continue
                # a bundle, as bytes from _on_bundle, or a sample from the ring (radio_poll_ms);
                # either came on this agent's own bundle key (the one key subscribed)
                raw = sample if isinstance(sample, bytes) else sample.payload.to_bytes()
                if not isinstance(sample, bytes):
                    self._items_in += min(wire.bundle_count(raw), 2 * self.n)
                self._items_out += min(wire.bundle_count(raw), 2 * self.n)
                for item in wire.decode_bundle(raw, self.n):
                    try:
                        self._file(item, None, tick)
                    except wire.WireError as e:
                        self.rejected.add("radio", e)
            except wire.WireError as e:
                self.rejected.add("radio", e)
            except Exception as e:  # never let one sample end the agent
                self.rejected.add("radio", wire.WireError("internal", type(e).__name__))

    def _file(self, raw: bytes, key: str | None, tick: int) -> None:
        """One radio payload into ``inbox``, its header checked (raises WireError). ``key``: the
        key it came on, whose agent must be its sender; None: it came in a bundle, whose hub
        checked that."""
        n = self.n
        hdr = wire.radio_trailer(raw)
        if hdr is not None and hdr[0] <= self.closed_tick:  # lazily: no need to decode it
            self.late_radio += 1
            raise wire.WireError("stale", f"tick {hdr[0]} after its window closed")
        if key is None:
            key_agent = None
        else:
            key_agent = hdr[1] if (hdr is not None and hdr[1] < n and key == self._radio_keys[hdr[1]]) \
                else wire.Keys.last_index(key)
        h = wire.radio_header(raw, n, key_agent=key_agent)
        if h.sender == self.index:
            return
        if h.lost and h.tick <= self.closed_tick:  # a tombstone has no trailer radio_trailer reads
            self.late_radio += 1
            raise wire.WireError("stale", f"tick {h.tick} after its window closed")
        if h.sender not in self.peers:
            raise wire.WireError("agent", f"{h.sender} is not a communicating peer")
        wire.check_tick(h.tick, tick, ahead=1)
        self.inbox.setdefault(h.tick, {})[h.sender] = (h, raw)

    def _gather(self, tick: int, expected: set[int], deadline: float) -> dict[int, tuple]:
        """This tick's checked headers and payloads (sender -> (header, payload)): until every
        expected peer is heard or ``deadline``."""
        while True:
            self._drain(tick)
            box = self.inbox.get(tick, {})
            missing = len(expected) - len(expected & box.keys())
            left = deadline - time.monotonic()
            if missing <= 0 or left <= 0 or self.stop.is_set():
                break
            if self._poll_s is not None:  # the ring: look again in a moment
                self.stop.wait(min(left, self._poll_s))
                continue
            self._want = missing
            self._rx_ready.clear()
            # (a bundle the full queue pushed out stays counted in _items_in: an empty queue says 0)
            waiting = ((self._items_in - self._items_out) if self._rx else 0) if self._bundled else len(self._rx)
            if waiting >= missing:
                continue
            self._rx_ready.wait(left)
        self._want = 1 << 30
        self.closed_tick = tick  # later arrivals for this tick are late
        return self.inbox.pop(tick, {})

    def _take(self, box: dict[int, tuple], dim: int) -> tuple[list[int], np.ndarray]:
        """The heard peers (sorted) and their messages ``[k, dim]``, decoded in one numpy step
        per number format; a message of another size than the agent's own, or not all finite,
        is rejected (and its sender not heard). A message arrives in ``inbox`` before its
        numbers are checked, so a non-finite one counts as arrived while the window is open,
        as any message forged on a peer's key would."""
        by_code: dict[int, list[int]] = {}
        for j in sorted(box):
            h = box[j][0]
            if h.lost:  # lockstep: the relay's tombstone of a dropped message: decided, not heard
                continue
            if h.dim != dim:
                self.rejected.add("radio", wire.WireError("shape", f"msg has {h.dim} numbers, expected {dim}"))
            else:
                by_code.setdefault(h.code, []).append(j)
        if len(by_code) == 1:  # the common case: one number format, the senders already in order
            (code, senders), = by_code.items()
            msgs, finite = wire.radio_numbers([box[j][1] for j in senders], dim, code)
            if finite.all():
                return senders, msgs
        rows: dict[int, np.ndarray] = {}
        for code, senders in by_code.items():
            msgs, finite = wire.radio_numbers([box[j][1] for j in senders], dim, code)
            for j, m, ok in zip(senders, msgs, finite):
                if ok:
                    rows[j] = m
                else:
                    self.rejected.add("radio", wire.WireError("nonfinite", "msg"))
        heard = sorted(rows)
        if not heard:
            return [], np.zeros((0, dim), dtype=np.float32)
        return heard, np.stack([rows[j] for j in heard])

    def _on_end(self, sample) -> None:
        try:
            wire.decode_end(sample.payload.to_bytes())
        except wire.WireError as e:
            self.rejected.add("end", e)
            return
        self.shutdown()

    def _on_world_alive(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.shutdown()

    def shutdown(self) -> None:
        self.stop.set()
        self._rx_ready.set()
        with self.cond:
            self.cond.notify_all()

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        one_thread_per_process()
        with zenoh.open(session_config(**self.sensing_kw, low_latency=self.spec.sensing_low_latency())) as ses:
            try:
                return self._loop(ses)
            finally:
                self._close_radio()

    def _open_radio(self) -> None:
        """Open the radio session and declare on it: the subscriptions (all peers, or the ones
        near the start positions with a radio range: each observation updates the set), the
        publisher and, last, the token that tells the world the routes are in place."""
        k = self.keys
        radio = self._radio = zenoh.open(session_config(radio=True, **self.radio_kw))
        if self._bundled:  # the hub applies the radio range: one subscription, whatever the range
            self._radio_all = radio.declare_subscriber(
                self._bundle_key, self._radio_handler(), allowed_origin=zenoh.Locality.REMOTE)
        elif self.spec.network.radio_range_m is None:
            self._radio_all = radio.declare_subscriber(
                k.radio_all, self._radio_handler(), allowed_origin=zenoh.Locality.REMOTE)
        else:
            s0 = np.asarray(self.spec.start, dtype=np.float64)
            near = in_radio_range(s0, radio_listen_range(
                self.spec.network.radio_range_m, float(np.max(self.spec.pref_speed)), self.spec.dt))
            self._sync_radio_subs(np.flatnonzero(near[self.index]).tolist())
        # lockstep: a full queue blocks rather than drops (only the loss model may lose a message
        # there: every receiver waits for it or its tombstone); realtime: a late message is useless
        lockstep = self.spec.runtime.mode == "lockstep"
        self._radio_pub = radio.declare_publisher(
            k.radio(self.index), reliability=zenoh.Reliability.BEST_EFFORT,
            congestion_control=zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP,
            express=True, allowed_destination=zenoh.Locality.REMOTE)
        self._radio_token = radio.liveliness().declare_token(k.alive("radio", self.index))

    def _close_radio(self) -> None:
        if self._radio is None:
            return
        for d in [self._radio_token, self._radio_all, *self._radio_subs.values()]:
            if d is not None:
                d.undeclare()
        self._radio_subs.clear()
        self._away.clear()
        self._radio_token = self._radio_all = self._radio_pub = None
        self._radio.close()
        self._radio = None

    def _on_rejoin(self, sample) -> None:
        """Zenoh thread, start-up: the world has not seen this agent's radio session; the main
        thread reopens it (:meth:`_reopen_radio`). A request soon after a reopen is ignored: the
        new session may still be on its way."""
        try:
            agents = wire.decode_rejoin(sample.payload.to_bytes(), self.n)
        except wire.WireError as e:
            self.rejected.add("rejoin", e)
            return
        if self.index not in agents or not self.adapter.communicates:
            return
        with self.cond:
            if self.current_tick < 0 and time.monotonic() - self._reopened_at > 2.0:
                self._rejoin.set()
                self.cond.notify_all()

    def _reopen_radio(self) -> None:
        """Main thread: close the radio session and open a new one, before the first tick only."""
        self._rejoin.clear()
        with self.cond:
            if self.current_tick >= 0:
                return
        self._close_radio()
        try:
            self._open_radio()
        except zenoh.ZError as e:  # stays deaf; the world may ask again
            print(f"agent {self.index}: could not reopen the radio session: {e}", flush=True)
            return
        finally:
            self._reopened_at = time.monotonic()
        self.rejoins += 1
        print(f"agent {self.index}: radio session reopened (the world did not see it)", flush=True)
        lower_other_threads(self.spec.runtime.agent_io_nice)

    def _loop(self, ses) -> int:
        k, guard = self.keys, self.rejected.guard
        subs = [ses.declare_subscriber(k.obs(self.index), guard("obs", self._on_obs)),
                ses.declare_subscriber(k.end, guard("end", self._on_end)),
                ses.declare_subscriber(k.rejoin, guard("rejoin", self._on_rejoin)),
                ses.liveliness().declare_subscriber(k.alive("world", 0), guard("alive", self._on_world_alive))]
        act_pub = ses.declare_publisher(k.act(self.index), reliability=zenoh.Reliability.RELIABLE,
                                        congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        tel_pub = ses.declare_publisher(k.telemetry(self.index),
                                        congestion_control=zenoh.CongestionControl.DROP)
        if self.adapter.communicates:
            self._open_radio()
        token = ses.liveliness().declare_token(k.alive("agent", self.index))
        lower_other_threads(self.spec.runtime.agent_io_nice)
        try:
            while not self.stop.is_set():
                if self._rejoin.is_set():
                    self._reopen_radio()
                    continue
                obs = self._next_obs()
                if obs is None:
                    continue
                self._tick(obs, act_pub, tel_pub, self._radio_pub)
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()
        return 0

    def _sync_radio_subs(self, near, keep_ticks: int = 20) -> None:
        """Radio range on: subscribe to every communicating peer in ``near`` (the listen range);
        drop a subscription once its peer has been out of it for ``keep_ticks`` ticks. Direct
        callbacks (no Python thread per subscriber): the callback only queues."""
        want = set(near) & self.peers
        for j in want - self._radio_subs.keys():
            self._radio_subs[j] = self._radio.declare_subscriber(
                self._radio_keys[j], self._radio_handler(), allowed_origin=zenoh.Locality.REMOTE)
        for j in list(self._radio_subs):
            if j in want:
                self._away.pop(j, None)
                continue
            self._away[j] = self._away.get(j, 0) + 1
            if self._away[j] > keep_ticks:
                self._radio_subs.pop(j).undeclare()
                del self._away[j]

    def _next_obs(self) -> wire.Obs | None:
        with self.cond:
            while not self.stop.is_set() and (self.latest is None or self.latest.tick <= self.current_tick):
                if self._rejoin.is_set():
                    return None
                self.cond.wait(0.5)
            if self.stop.is_set():
                return None
            obs, self.latest = self.latest, None
            self.current_tick = obs.tick
            self._t_recv = self._t_last_obs = self.t_obs
        for t in [t for t in self.inbox if t < obs.tick]:
            del self.inbox[t]  # a past tick's messages are never mixed into this one
        return obs

    def window_deadline(self, m: wire.Obs, t_recv: float) -> float:
        """When the comm window of this tick closes (monotonic): ``comm_window_ms`` after the
        observation arrived, but early enough to act before the world's deadline, less a guard
        (5 ms + a tenth of the budget) and the larger of 1.5 x the time acting takes (a running
        estimate) and :meth:`host_decisions_s` (every agent of the host deciding at once). The
        deadline is the world's wall-clock one (exact on one host: it counts the observation's
        time in transit), never later than the budget from arrival (a skewed clock only shortens
        the window). Also subtracting how late timed waits wake up on a loaded machine was tried:
        it cost delivered messages and did not reduce late actions."""
        # lockstep: the window is counted in messages (every peer's message or its tombstone,
        # see commgen_swarm.runtime.radio), so only the world's deadline bounds it, never the wall clock
        end = t_recv + self.window if self.spec.runtime.mode != "lockstep" else float("inf")
        if m.budget is not None:
            left = m.budget
            if m.deadline is not None:
                left = min(left, m.deadline - time.time() + (time.monotonic() - t_recv))
            guard = 0.005 + 0.1 * max(m.budget, 0.0)
            end = min(end, t_recv + left - guard - max(1.5 * self._act_s, self.host_decisions_s()))
        return end

    def host_decisions_s(self) -> float:
        """How long this host's cores take to decide for all its agents if their windows close at
        once (agents on the host / cores x this agent's CPU time per decision): the window leaves
        that much before the deadline, so a long window cannot make a crowd late (realtime,
        ``network.comm_window_ms``; 1.5 x this left 64 agents with a 10 m range .83-.87 delivered,
        1.0 x .92-.96 with no late action, docs/RUNTIME_COST.md)."""
        return self._host_share * self._act_cpu_s

    def _policy_inputs(self, m: wire.Obs) -> np.ndarray:
        """What the adapter reads: the observation [8], and the agent's own shared-frame pose [5]
        after it for a policy that sends its pose (``ModelConfig.message_pose``)."""
        if not getattr(self.adapter, "needs_pose", False):
            return m.obs
        if m.pose is None:
            raise RuntimeError("this checkpoint sends its pose (message_pose) but the world's "
                               "observation carries none")
        return np.concatenate([m.obs, m.pose])

    def _tick(self, m: wire.Obs, act_pub, tel_pub, radio_pub) -> None:
        t0 = time.perf_counter()
        t_recv = self._t_recv
        a = self.adapter
        received = np.zeros((0, 1), dtype=np.float32)
        heard: list[int] = []
        inputs = self._policy_inputs(m)
        if radio_pub is not None:
            msg = a.message(inputs)
            radio_pub.put(wire.encode_radio(wire.Radio(m.tick, self.index, msg), self.spec.network.radio_dtype))
            if (m.near is not None and self._radio is not None and not self._bundled
                    and self.spec.network.radio_range_m is not None):
                self._sync_radio_subs(m.near)
            expected = self.peers if m.peers is None else (self.peers & set(m.peers))
            box = self._gather(m.tick, expected, self.window_deadline(m, t_recv))
            heard, received = self._take(box, int(np.asarray(msg).size))
        t_act, cpu_act = time.monotonic(), time.thread_time()
        report_in_act = m.active and not self.spec.telemetry_plans  # nothing records: one message, not two
        if m.active:
            state = m.state.to_world_state() if (a.privileged and m.state is not None) else None
            action = np.asarray(a.act(inputs, received, state, heard), dtype=np.float64).reshape(2)
            report = self._report(m, a, heard, t0, None) if report_in_act else None
            act_pub.put(wire.encode_act(wire.Act(m.tick, self.index, action, report=report)))
            took, cpu = time.monotonic() - t_act, time.thread_time() - cpu_act
            self._act_s = took if self.ticks == 0 else max(took, 0.8 * self._act_s + 0.2 * took)
            self._act_cpu_s = cpu if self.ticks == 0 else 0.8 * self._act_cpu_s + 0.2 * cpu
        if _DEBUG:  # monotonic clock: comparable with the world's lines on one host
            print(f"tick {m.tick} obs_at {t_recv:.4f} budget {m.budget or 0.0:.4f} window {t_act - t_recv:.4f} "
                  f"deadline_in {self.window_deadline(m, t_recv) - t_recv:.4f} heard {len(heard)} "
                  f"radio_in {self._n_rx} late {self.late_radio} sent {time.monotonic() - t_recv:.4f}", flush=True)
        if not report_in_act:  # a recorder reads the plan, or a done agent reports what it heard
            plan = a.plan if (m.active and self.spec.telemetry_plans) else None
            tel_pub.put(wire.encode_telemetry(self._report(m, a, heard, t0, plan)))
        self.ticks += 1

    def _report(self, m: wire.Obs, a, heard: list[int], t0: float, plan) -> wire.Telemetry:
        """This tick's report (telemetry): what was heard, the agent's counters, the tick's compute
        time so far, and ``plan`` (None: none)."""
        return wire.Telemetry(
            tick=m.tick, agent=self.index, plan=plan if plan is not None else np.zeros((0, 2)),
            heard=heard, late=self.late_radio, rejected=self.rejected.total,
            compute_ms=(time.perf_counter() - t0) * 1e3, shielded=getattr(a, "shield_interventions", 0))


def main(argv: list[str] | None = None, adapter=None) -> int:
    ap = argparse.ArgumentParser(prog="commgen-swarm-agent", description="one swarm agent process")
    ap.add_argument("--spec", required=True, help="run spec JSON (written by the launcher)")
    ap.add_argument("--agent", type=int, required=True, help="agent index")
    add_zenoh_args(ap)
    add_zenoh_args(ap, prefix="radio-")
    ns = ap.parse_args(argv)
    with open(ns.spec) as f:
        spec = RunSpec.model_validate_json(f.read())
    if not 0 <= ns.agent < spec.n:
        ap.error(f"--agent must be in [0, {spec.n - 1}], got {ns.agent}")
    sensing = zenoh_args_from(ns) if (ns.connect or ns.config or ns.listen) else None
    radio = zenoh_args_from(ns, "radio-") if (ns.radio_connect or ns.radio_config) else None
    proc = AgentProcess(spec, ns.agent, adapter=adapter, sensing=sensing, radio=radio)
    signal.signal(signal.SIGTERM, lambda *_: proc.shutdown())
    signal.signal(signal.SIGINT, lambda *_: proc.shutdown())
    return proc.run()


if __name__ == "__main__":
    sys.exit(main())
