"""The world process: steps the one simulator core (B=1) and runs the tick protocol.

Each tick ``t``:

1. publish the global state (``world/state``: what the recorder draws, and the relay's clock for
   blackouts), then each agent's observation (``obs/<i>``; experts also get the privileged state);
2. collect actions (``act/<i>``) until every live, active agent's tick-``t`` action is in, or the
   tick's deadline passed:
   * **lockstep**: ``runtime.action_deadline_s`` after the tick's start;
   * **realtime**: ticks follow a fixed wall-clock grid of period ``dt / runtime.speed``; the
     deadline is the end of the tick's period and the world steps right after it, at the start of
     the next period (whose observations go out a step's time late: ~2.5 ms at 64 agents, instead
     of every tick's deadline coming that much early); a world more than a tenth of a period
     behind its grid (a stall) restarts the grid rather than rush (:func:`next_grid_start`). A
     host stall the world sees while it collects (a timed wait that returns over
     ``STALL_TOLERANCE_S`` late: a VM pause, nothing of this process ran) moves the tick's
     deadline by as much, up to ``STALL_GRACE_MAX`` of the period (``runtime.stall_grace``): the
     agents were frozen too, and the simulator's clock pauses with the host's rather than count
     them late for time in which nothing ran (``stall_grace_s`` and ``late_without_grace`` in
     the outcome say how much it did). Each
     observation carries its ``budget`` (seconds left until the deadline) and the deadline on
     the world's wall clock, so agents close their comm window in time. The first tick waits for
     every action as in lockstep (first routes and code paths are slow in every process): the
     wall-clock grid starts when it is done;
3. a missing action holds the agent's last command and is counted (``late_actions``, an event);
   an action for a past tick is rejected as stale;
4. ``Simulator.step`` -- collision, arrival and time-out rules are the simulator's -- and publish
   arrival / collision / time-out events.

The run ends when every agent is done, after ``runtime.max_steps`` (default: the simulator's
time-out horizon), or on SIGINT/SIGTERM; the world then publishes ``world/end`` and the outcome
and writes ``outcome.json`` and the compact trajectory log ``trajectory.npz`` into ``out_dir``.

``python -m commgen_swarm.world.world_process --spec run.json [zenoh flags]``

Why one file of ~700 lines: the world's tick (collect actions, step, publish) and its
supervision of agents (liveliness, lost agents, the outcome) share the tick's state.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from commgen_swarm.runtime import wire
from commgen_swarm.runtime.foreign_threads import kept
from commgen_swarm.observation import shared_pose
from commgen_swarm.policies.registry import COMMUNICATING_POLICIES, PRIVILEGED_POLICIES
from commgen_swarm.runtime.config import STARTED_FILE, RunSpec, in_radio_range, radio_listen_range
from commgen_swarm.simulator import ACTIVE, ARRIVED, COLLIDED, STATUS_NAMES, TIMED_OUT, Simulator
from commgen_swarm.runtime.zenoh_config import add_zenoh_args, session_config, zenoh_args_from

_DEBUG = bool(os.environ.get("COMMGEN_DEBUG_TIMING"))  # per-tick timing lines in the world's log
RADIO_REJOIN_S = 3.0  # start-up: a radio session unseen this long after the last arrival is reopened
GRID_SLACK = 0.1  # realtime: how far (in periods) the world may run behind its grid before it restarts it
STALL_PROBE_S = 0.01  # realtime: the longest timed wait while collecting actions (a stall shows within it)
STALL_TOLERANCE_S = 0.003  # a wait returning later than this past its timeout is a host stall
STALL_GRACE_MAX = 0.3  # ... which moves the tick's deadline by as much, up to this fraction of the period
TELEMETRY_KEEP_TICKS = 32  # a telemetry report of a tick older than this is rejected as stale


def next_grid_start(start: float, now: float, period: float, slack: float = GRID_SLACK) -> float:
    """Realtime mode: when the tick after the one that started (on the grid) at ``start`` starts:
    one period later, or ``now`` if that is over ``slack`` periods past (the world stalled: the
    grid restarts from now, so the next ticks are not rushed to catch up). Times in seconds."""
    nxt = start + period
    return now if now - nxt > slack * period else nxt


class WorldProcess:
    def __init__(self, spec: RunSpec, zenoh_kwargs: dict | None = None) -> None:
        self.spec = spec
        self.n = spec.n
        self.keys = wire.Keys(spec.run_id)
        self.zenoh_kwargs = zenoh_kwargs or spec.session_kwargs("world")
        self.sim = Simulator(spec.cases(), spec.sim_config())
        self.expert = np.array([p in PRIVILEGED_POLICIES for p in spec.policies])
        self.talker = np.array([p in COMMUNICATING_POLICIES for p in spec.policies])
        self.rejected = wire.RejectCounter()
        self.cond = threading.Condition()
        self.tick = 0
        self.actions: dict[int, np.ndarray] = {}
        self.alive = np.zeros(self.n, dtype=bool)
        self.ever_alive = np.zeros(self.n, dtype=bool)
        self.radio_alive = np.zeros(self.n, dtype=bool)  # agent i's radio session's token
        self.radio_lost = np.zeros(self.n, dtype=np.int64)  # ... disappeared while running
        self.lost_at: dict[int, float] = {}  # agent -> when its liveliness token left, mid-run (time.time())
        self.lost_tick: dict[int, int] = {}  # agent -> the tick the world retired its body
        self.running = False
        self.late_per_agent = np.zeros(self.n, dtype=np.int64)
        self.late_per_tick: list[int] = []
        self.recorder_up = False
        self.hub_up = False  # runtime.radio_bundle_ms: the relay's hub hears the radio router
        self.stop = threading.Event()
        self.stop_reason = ""
        self.late_actions = 0
        self.stall_ticks = 0  # realtime ticks whose deadline a host stall moved (stall_grace)
        self.stall_grace_s = 0.0  # ... by this much in all
        self.late_without_grace = 0  # actions those ticks took that came after the unmoved deadline
        self.actions_expected = 0
        self.stale_actions = 0
        self.radio_rejoins = 0  # start-up: radio sessions the world asked to reopen
        self.awaited = 0  # how many actions the tick waits for (0: not waiting yet)
        self._arrived: dict[int, float] = {}  # agent -> when its action for this tick came
        # telemetry samples, decoded by the main thread between ticks (bounded: a flood drops the
        # oldest): off the action path, whose callbacks share the GIL with them
        self._telemetry: collections.deque = collections.deque(maxlen=max(1024, 8 * self.n))
        self._want_reports = False  # the run's end waits for the last tick's reports
        self.telemetry_dropped = 0  # reports lost to a full queue (the delivered fraction misses them)
        self.heard_by_tick: dict[int, int] = {}
        self.expected_by_tick: dict[int, int] = {}
        self.reports_by_tick: dict[int, int] = {}
        self.reporters_by_tick: dict[int, set[int]] = {}  # recent ticks: who reported (duplicates rejected)
        self._hears_by_tick: dict[int, np.ndarray] = {}  # recent ticks: [N, N] pairs expected
        self._talkers_at: dict[int, set[int]] = {}  # recent ticks: communicating agents live then
        self._live_pending: set[int] = set()  # ticks whose delivered fraction is not published yet
        self.delivered_live: list[tuple[int, float]] = []  # (tick, fraction) as the states carried them
        self.t_started = self.t_agents_up = None
        self.loop_wall_s = None
        self.heard_total = 0
        self.heard_expected = 0
        self.startup_missing: str | None = None  # who the world still waited for at a start-up timeout
        self.host_names: dict[int, str] = {}  # joining host k -> the host name its relay reported

    # ------------------------------------------------------------------ callbacks
    def _on_act(self, sample) -> None:
        try:
            t_cb = time.monotonic()
            m = wire.decode_act(sample.payload.to_bytes(), self.n,
                                key_agent=wire.Keys.last_index(sample.key_expr))
            if _DEBUG:  # every action's arrival, on time or not (benchmarks/late_actions.py)
                print(f"act {m.tick} {m.agent} {t_cb:.5f}", flush=True)
            if m.report is not None:  # the tick's report rode in the action (late or not): read
                self._on_telemetry(m.report)  # with the telemetry, which checks its tick
            with self.cond:
                try:
                    wire.check_tick(m.tick, self.tick, ahead=0)
                except wire.WireError as e:
                    if e.reason == "stale":
                        self.stale_actions += 1
                    raise
                self.actions[m.agent] = m.action
                self._arrived[m.agent] = t_cb
                if len(self.actions) >= self.awaited:  # maybe the last one: wake the tick loop
                    self.cond.notify_all()
        except wire.WireError as e:
            self.rejected.add("act", e)

    def _on_telemetry(self, sample) -> None:
        """Zenoh thread: queue only (see :meth:`_read_telemetry`); ``sample`` a telemetry sample or
        the report an action carried (:class:`wire.Telemetry`, checked already)."""
        if len(self._telemetry) == self._telemetry.maxlen:
            self.telemetry_dropped += 1  # the oldest goes: counted, so the delivered fraction says so
        self._telemetry.append(sample)
        if self._want_reports:
            with self.cond:
                self.cond.notify_all()

    def _read_telemetry(self) -> None:
        """Main thread, between ticks: check the queued telemetry reports and count the radio
        messages each agent heard (the delivered fraction). A report is taken once per (tick,
        agent), for a tick the world has started and not left more than
        ``TELEMETRY_KEEP_TICKS`` ago, and counts only the peers that agent was expected to hear
        that tick: so the delivered fraction never exceeds 1, whatever a report says."""
        q = self._telemetry
        while q:
            try:
                self._take_report(q.popleft())
            except wire.WireError as e:
                self.rejected.add("telemetry", e)
            except Exception as e:  # never let one report end the run
                self.rejected.add("telemetry", wire.WireError("internal", type(e).__name__))

    def _take_report(self, sample) -> None:
        """One queued report: a telemetry sample, or the decoded report an action carried."""
        m = sample if isinstance(sample, wire.Telemetry) else wire.decode_telemetry(
            sample.payload.to_bytes(), self.n, key_agent=wire.Keys.last_index(sample.key_expr))
        if m.tick > self.tick:
            raise wire.WireError("future", f"telemetry tick {m.tick} > {self.tick}")
        hears = self._hears_by_tick.get(m.tick)
        if hears is None:
            raise wire.WireError("stale", f"telemetry tick {m.tick}: not a recent tick")
        if not self.talker[m.agent] and m.heard:
            raise wire.WireError("agent", "a silent agent reports messages")
        reporters = self.reporters_by_tick.setdefault(m.tick, set())
        if m.agent in reporters:
            raise wire.WireError("duplicate", f"agent {m.agent} already reported tick {m.tick}")
        reporters.add(m.agent)
        heard = len(set(m.heard) & set(np.flatnonzero(hears[m.agent]).tolist()))
        self.heard_by_tick[m.tick] = self.heard_by_tick.get(m.tick, 0) + heard
        self.reports_by_tick[m.tick] = self.reports_by_tick.get(m.tick, 0) + 1
        self.heard_total += heard

    def _live_delivered(self) -> tuple[float, int | None]:
        """The delivered fraction for the live series: of the oldest tick not yet published
        whose reports are all in (every communicating agent live then and now reported), or
        (-1, None). Ticks older than ``TELEMETRY_KEEP_TICKS`` are given up on (the outcome still
        counts what came of them)."""
        for t in sorted(self._live_pending):
            hears = self._hears_by_tick.get(t)
            if hears is None or t < self.tick - TELEMETRY_KEEP_TICKS:
                self._live_pending.discard(t)
                continue
            owed = self._talkers_at[t] & set(np.flatnonzero(self.talker & self.alive).tolist())
            if owed <= self.reporters_by_tick.get(t, set()):
                self._live_pending.discard(t)
                expected = self.expected_by_tick.get(t, 0)
                if expected > 0:
                    return min(self.heard_by_tick.get(t, 0) / expected, 1.0), t
        return -1.0, None

    def _remember_tick(self, t: int, hears: np.ndarray) -> None:
        """Keep tick ``t``'s expected (receiver, sender) pairs for its reports; forget old ticks."""
        self._hears_by_tick[t] = hears
        self._talkers_at[t] = set(np.flatnonzero(self.talker & self.alive).tolist())
        if hears.any():
            self._live_pending.add(t)
        for old in [k for k in self._hears_by_tick if k < t - TELEMETRY_KEEP_TICKS]:
            del self._hears_by_tick[old]
            self._talkers_at.pop(old, None)
            self.reporters_by_tick.pop(old, None)

    def _on_alive(self, sample) -> None:
        try:
            role, i = wire.Keys.alive_role(sample.key_expr)
        except wire.WireError as e:
            self.rejected.add("alive", e)
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self.cond:
            if role == "agent" and 0 <= i < self.n:
                if self.alive[i] and not up and self.running:
                    self.lost_at[i] = time.time()  # its process (or session) is gone: see _retire_lost
                self.alive[i] = up
                self.ever_alive[i] |= up
            elif role == "radio" and 0 <= i < self.n:
                if self.radio_alive[i] and not up and self.running and self.alive[i]:
                    self.radio_lost[i] += 1  # the radio session died while its agent lived
                self.radio_alive[i] = up
            elif role == "recorder":
                self.recorder_up = up
            elif role == "hub":
                self.hub_up = up
            self.cond.notify_all()

    def shutdown(self, reason: str = "interrupted") -> None:
        if not self.stop.is_set():
            self.stop_reason = reason
        self.stop.set()
        with self.cond:
            self.cond.notify_all()

    # ------------------------------------------------------------------ run
    def run(self) -> wire.Outcome:
        with zenoh.open(session_config(**self.zenoh_kwargs, low_latency=self.spec.sensing_low_latency())) as ses:
            return self._run(ses)

    def _publisher(self, ses, key, express: bool = True):
        return ses.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE,
                                     congestion_control=zenoh.CongestionControl.BLOCK, express=express)

    def _run(self, ses) -> wire.Outcome:
        k, spec, sim = self.keys, self.spec, self.sim
        # actions and telemetry: called on Zenoh's thread (no hop to a Python thread per message)
        guard = self.rejected.guard
        # direct callbacks on Zenoh's receive thread, whose Python state is kept (foreign_threads)
        subs = [ses.declare_subscriber(k.act_all, zenoh.handlers.Callback(kept(guard("act", self._on_act)), indirect=False)),
                ses.declare_subscriber(k.telemetry_all, zenoh.handlers.Callback(
                    kept(guard("telemetry", self._on_telemetry)), indirect=False)),
                ses.liveliness().declare_subscriber(k.alive_all, guard("alive", self._on_alive), history=True)]
        # observations go out as one burst that the session may pack into few TCP writes (not
        # express); each wakes its agent, so they are encoded first and put back to back
        obs_pubs = [self._publisher(ses, k.obs(i), express=False) for i in range(self.n)]
        state_pub, event_pub = self._publisher(ses, k.state), self._publisher(ses, k.events)
        rejoin_pub = self._publisher(ses, k.rejoin)
        max_steps = spec.runtime.max_steps or sim.max_steps()
        meta = wire.encode_meta(wire.Meta(
            run_id=spec.run_id, n=self.n, dt=sim.config.dt, seed=spec.seed, mode=spec.runtime.mode,
            policies=spec.policies, start=sim.cases.start[0], goal=sim.cases.goal[0],
            radius=sim.cases.radius[0], pref_speed=sim.cases.pref_speed[0], max_steps=max_steps))
        queryable = ses.declare_queryable(k.meta, self.rejected.guard("meta_query", lambda q: q.reply(k.meta, meta)))
        token = ses.liveliness().declare_token(k.alive("world", 0))
        traj = {"position": [sim.state.position[0].copy()], "heading": [sim.state.heading[0].copy()],
                "velocity": [sim.state.velocity[0].copy()], "status": [sim.state.status[0].copy()],
                "action": []}
        reason = "done"
        try:
            self.t_started = time.time()
            if not self._wait_for_agents(rejoin_pub):
                reason = "startup" if not self.stop.is_set() else self.stop_reason
                if reason == "startup":
                    self.startup_missing = self._missing_at_startup()
                    print(f"world: start-up timed out after {spec.runtime.startup_timeout_s:g} s: "
                          f"{self.startup_missing}", file=sys.stderr, flush=True)
            else:
                self.t_agents_up = time.time()
                self._ask_hosts(ses)
                self._mark_started()
                time.sleep(spec.runtime.settle_s)
                ses.put(k.meta, meta)
                t_loop = time.monotonic()
                self.running = True
                reason = self._loop(obs_pubs, state_pub, event_pub, max_steps, traj)
                self.running = False
                self.loop_wall_s = time.monotonic() - t_loop
                self._await_last_telemetry()
            self._publish_state(state_pub)
        finally:
            outcome = self._outcome(reason)
            try:
                ses.put(k.outcome, wire.encode_outcome(outcome))
                ses.put(k.end, wire.encode_end(self.sim.state.step, reason))
            finally:
                self._save(outcome, traj)
                token.undeclare()
                queryable.undeclare()
                for s in subs:
                    s.undeclare()
        return outcome

    def _wait_for_agents(self, rejoin_pub=None) -> bool:
        """Every agent up (its sensing token), every communicating agent's radio session up (its
        radio token: declared after its radio subscriptions, through the relay and the radio
        router, so tick 0's messages have their routes), and the recorder if expected.

        A radio session's declarations travel Zenoh's UDP link, which does not resend them: one
        lost to an overflowing socket buffer in the start-up burst would leave its agent deaf or
        unseen for good. So an agent whose sensing token is here but whose radio token is not,
        ``RADIO_REJOIN_S`` after the last change, is told to reopen its radio session
        (``world/rejoin``; counted as ``radio_rejoins``)."""
        deadline = time.monotonic() + self.spec.runtime.startup_timeout_s
        last_change, seen = time.monotonic(), -1
        with self.cond:
            while not self.stop.is_set():
                ready = (self.alive.all() and self.radio_alive[self.talker].all()
                         and (self.recorder_up or not self.spec.expect_recorder)
                         and (self.hub_up or self.spec.runtime.radio_bundle_ms is None or not self.talker.any()))
                if ready:
                    return True
                now = time.monotonic()
                up = int(self.alive.sum() + self.radio_alive.sum())
                if up != seen:
                    last_change, seen = now, up
                deaf = np.flatnonzero(self.talker & self.alive & ~self.radio_alive)
                if rejoin_pub is not None and len(deaf) and now - last_change > RADIO_REJOIN_S:
                    rejoin_pub.put(wire.encode_rejoin(deaf.tolist()))
                    self.radio_rejoins += len(deaf)
                    print(f"world: radio sessions of agents {deaf.tolist()} not seen: asked to reopen",
                          file=sys.stderr, flush=True)
                    last_change = now
                left = deadline - now
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.2))
        return False

    def _ask_hosts(self, ses, timeout: float = 1.0) -> None:
        """A run across hosts: ask each joining host's relay where it runs (``host/<k>``), for
        the outcome's ``hosts``; a host that does not answer keeps its label ``host<k>``."""
        if not self.spec.remote_hosts():
            return
        # one query per host: the access rules match a query's key against each host's own
        replies = [ses.get(self.keys.host(k), timeout=timeout) for k in range(self.spec.remote_hosts())]
        try:
            for reply in (r for handler in replies for r in handler):
                try:
                    about = json.loads(reply.ok.payload.to_bytes())
                    k, name = int(about["host"]), str(about["hostname"])[:64]
                except Exception as e:  # an error reply, or not what a relay sends
                    self.rejected.add("host_reply", wire.WireError("malformed", type(e).__name__))
                    continue
                if 0 <= k < self.spec.remote_hosts():
                    self.host_names[k] = name
        except zenoh.ZError as e:
            print(f"world: could not ask the joining hosts where they run: {e}", file=sys.stderr, flush=True)

    def host_labels(self) -> list[str] | None:
        """Where each agent ran (a run across hosts; None on one host): ``local (name)`` for the
        launching host, ``host<k> (name)`` for joining host k."""
        if not self.spec.remote_hosts():
            return None
        import socket

        here = socket.gethostname()
        out = []
        for i in range(self.n):
            k = self.spec.host_of(i)
            label, name = ("local", here) if k < 0 else (f"host{k}", self.host_names.get(k))
            out.append(f"{label} ({name})" if name else label)
        return out

    def _mark_started(self) -> None:
        """Tell the launcher (a file in the run folder) that every process is up, so it can lower
        the radio plane's priority now that the start-up handshakes are done."""
        try:
            (Path(self.spec.out_dir) / STARTED_FILE).write_text(f"{self.t_agents_up}\n")
        except OSError:
            pass

    def _missing_at_startup(self) -> str:
        """Who the world was still waiting for (the start-up timeout's message)."""
        with self.cond:
            no_sensing = [int(i) for i in np.flatnonzero(~self.alive)]
            no_radio = [int(i) for i in np.flatnonzero(self.talker & ~self.radio_alive)]
            recorder = self.spec.expect_recorder and not self.recorder_up
            hub = self.spec.runtime.radio_bundle_ms is not None and self.talker.any() and not self.hub_up
        parts = [f"agents without a sensing session {self._where(no_sensing)}" if no_sensing else "",
                 f"agents without a radio session {self._where(no_radio)}" if no_radio else "",
                 "the recorder" if recorder else "", "the relay's radio hub" if hub else ""]
        return "; ".join(p for p in parts if p) or "nobody (it came up just now)"

    def _where(self, agents: list[int]) -> str:
        """``[8, 9] (host0: 8-9)``: agents, and which joining host each belongs to."""
        if not self.spec.remote_hosts():
            return str(agents)
        from commgen_swarm.runtime.multihost import format_agents

        by: dict[str, list[int]] = {}
        for i in agents:
            k = self.spec.host_of(i)
            by.setdefault("local" if k < 0 else f"host{k}", []).append(i)
        return f"{agents} ({', '.join(f'{h}: {format_agents(v)}' for h, v in by.items())})"

    def _await_last_telemetry(self, timeout: float = 0.5) -> None:
        """The last tick's telemetry is sent after its action: wait for it, so the delivered
        fraction counts every tick."""
        if not self.talker.any():
            return
        last = self.sim.state.step - 1
        deadline = time.monotonic() + timeout
        self._want_reports = True
        with self.cond:
            while not self.stop.is_set():
                self._read_telemetry()
                left = deadline - time.monotonic()
                if self.reports_by_tick.get(last, 0) >= int(self.alive.sum()) or left <= 0:
                    break
                self.cond.wait(min(left, 0.05))
        self._read_telemetry()

    def _collect(self, waiting: np.ndarray, deadline: float, grace_cap: float) -> float:
        """With ``self.cond`` held: wait until every agent in ``waiting`` has acted or the deadline
        passed, plus the host stalls seen meanwhile (each wait's lateness past its timeout beyond
        ``STALL_TOLERANCE_S``), up to ``grace_cap`` seconds. Returns the grace used."""
        grace = 0.0
        while True:  # an interrupted run still finishes its tick (no action is cut off)
            # an agent whose liveliness token left is not waited for: dead processes do not act
            if all(self.actions.get(i) is not None or not self.alive[i] for i in waiting):
                break
            now = time.monotonic()
            left = deadline + grace - now
            if left <= 0:
                break
            timeout = min(left, STALL_PROBE_S) if grace_cap > 0.0 else left
            self.cond.wait(timeout)
            late = time.monotonic() - (now + timeout) - STALL_TOLERANCE_S
            if late > 0.0 and grace_cap > 0.0:
                grace = min(grace + late, grace_cap)
        return grace

    def _publish_state(self, state_pub) -> None:
        self._read_telemetry()  # the reports that came while the world waited for this tick
        s = self.sim.state
        t = s.step
        frac, frac_tick = self._live_delivered()
        if frac_tick is not None:
            self.delivered_live.append((frac_tick, frac))
        state_pub.put(wire.encode_state(wire.State(
            tick=t, time=s.time, position=s.position[0], heading=s.heading[0],
            velocity=s.velocity[0], goal=s.goal[0], radius=s.radius[0], pref_speed=s.pref_speed[0],
            status=s.status[0], action=s.last_action[0], alive=self.alive.tolist(),
            late_actions=self.late_actions, delivered_fraction=frac, delivered_tick=frac_tick)))

    def _loop(self, obs_pubs, state_pub, event_pub, max_steps: int, traj) -> str:
        spec, sim = self.spec, self.sim
        lockstep = spec.runtime.mode == "lockstep"
        period = sim.config.dt / spec.runtime.speed
        held = np.zeros((self.n, 2))
        next_start = time.monotonic()
        lost_reported = np.zeros(self.n, dtype=bool)
        first_tick = sim.state.step
        while not sim.done and sim.state.step < max_steps:
            if self.stop.is_set():
                return self.stop_reason
            t = sim.state.step
            tick_start = time.monotonic()
            self._retire_lost()
            if sim.done:
                break
            with self.cond:
                self.tick = t
                self.actions = {}
                self.awaited = 0
            self._publish_state(state_pub)
            obs = sim.observations()[0]
            pose = shared_pose(sim.state.position[0], sim.state.heading[0], sim.state.velocity[0])  # talkers' own
            active = sim.state.active[0]
            priv = wire.Privileged.from_world_state(sim.state) if self.expert.any() else None
            on_grid = not lockstep and t != first_tick  # realtime: the grid starts once everyone acted once
            # on the grid: the end of this tick's period (the world steps after it)
            deadline = next_start + period if on_grid else tick_start + spec.runtime.action_deadline_s
            hears = self._radio_pairs(sim.state.position[0])  # [i, j]: i is expected to hear j
            self.expected_by_tick[t] = int(hears.sum())
            self._remember_tick(t, hears)
            self.heard_expected += self.expected_by_tick[t]
            near = self._near(sim.state.position[0])
            budget = deadline - time.monotonic()  # at the put, less the encoding time (small)
            wall_deadline = time.time() + budget
            msgs = []
            # with a radio range, or once a communicating agent (or its radio session) is gone, each
            # observation lists the peers to wait for (nobody waits out its window for a dead one)
            gone = self.talker & self.ever_alive & ~(self.alive & self.radio_alive)
            listed = near is not None or bool(gone.any())
            for i in range(self.n):
                if self.alive[i]:
                    ranged = listed and self.talker[i]
                    msgs.append((i, wire.encode_obs(wire.Obs(
                        t, i, obs[i], bool(active[i]), priv if (self.expert[i] and active[i]) else None,
                        budget=budget, deadline=wall_deadline,
                        peers=np.flatnonzero(hears[i]).tolist() if ranged else None,
                        near=np.flatnonzero(near[i]).tolist() if (ranged and near is not None) else None,
                        pose=pose[i] if self.talker[i] else None))))
            for i, payload in msgs:
                obs_pubs[i].put(payload)
            t_obs_done = time.monotonic()
            waiting = np.flatnonzero(active & self.alive)
            grace_cap = STALL_GRACE_MAX * period if (on_grid and spec.runtime.stall_grace) else 0.0
            with self.cond:
                self.awaited = len(waiting)
                grace = self._collect(waiting, deadline, grace_cap)
                got, arrived = dict(self.actions), self._arrived
                self._arrived = {}
                self.tick = t + 1  # anything for tick t arriving from now on is stale
            if grace > 0.0:
                self.stall_ticks += 1
                self.stall_grace_s += grace
                self.late_without_grace += sum(1 for a in arrived.values() if a > deadline)
            late_now = 0
            for i in np.flatnonzero(active):
                self.actions_expected += 1
                if i in got:
                    held[i] = got[i]
                    continue
                late_now += 1
                self.late_per_agent[i] += 1
                if self.alive[i]:
                    event_pub.put(wire.encode_event(wire.Event(t, sim.state.time, "late_action", int(i))))
                elif not lost_reported[i]:
                    lost_reported[i] = True
                    event_pub.put(wire.encode_event(wire.Event(t, sim.state.time, "agent_lost", int(i))))
            self.late_actions += late_now
            self.late_per_tick.append(late_now)
            if _DEBUG:
                print(f"tick {t} start {tick_start:.4f} obs_sent {t_obs_done - tick_start:.4f} got "
                      f"{len(got)}/{len(waiting)} at {time.monotonic() - tick_start:.4f} deadline "
                      f"{deadline - tick_start:.4f} late_start {tick_start - next_start:.4f} "
                      f"grace {grace:.4f} missing {[int(i) for i in waiting if i not in got]} "
                      f"arrived {sorted(round((a - tick_start) * 1e3, 1) for a in arrived.values())[-5:]}",
                      flush=True)
            before = sim.state.status[0].copy()
            sim.step(held[None])
            traj["action"].append(sim.state.last_action[0].copy())
            for key in ("position", "heading", "velocity", "status"):
                traj[key].append(getattr(sim.state, key)[0].copy())
            self._events(before, event_pub)
            self._read_telemetry()
            if not lockstep:
                now = time.monotonic()
                next_start = now + period if t == first_tick else next_grid_start(next_start, now, period)
                if next_start > now:
                    self.stop.wait(next_start - now)
        return "done" if sim.done else "max_steps"

    def _retire_lost(self) -> None:
        """An active agent whose liveliness token left mid-run (its process died) is done: its
        body stops where it is and stays there, an obstacle to the others, and it is no longer
        waited for (outcome: status timed_out, ``lost_agents``); the run goes on without it."""
        with self.cond:
            lost = [i for i in self.lost_at if i not in self.lost_tick and not self.alive[i]]
        s = self.sim.state
        for i in lost:
            self.lost_tick[i] = int(s.step)
            if s.status[0, i] == ACTIVE:
                s.status[0, i] = TIMED_OUT
                s.velocity[0, i] = 0.0
                self.sim.end_step[0, i] = s.step
            print(f"world: agent {i}'s process is gone (liveliness token left); its body stops at "
                  f"tick {s.step} and stays an obstacle", file=sys.stderr, flush=True)
        if lost:
            self._write_lost()

    def _write_lost(self) -> None:
        """``lost_agents.json`` in the run folder: the agents retired so far (the launcher
        reports remote ones as they go: their processes are not its children)."""
        lost = {str(i): {"tick": self.lost_tick.get(i), "token_left_at": self.lost_at.get(i)}
                for i in sorted(self.lost_tick)}
        try:
            tmp = Path(self.spec.out_dir) / "lost_agents.json.tmp"
            tmp.write_text(json.dumps(lost))
            os.replace(tmp, tmp.with_suffix(""))
        except OSError:
            pass

    def _radio_pairs(self, positions) -> np.ndarray:
        """[N, N] bool: the (receiver, sender) messages expected this tick: both communicate and
        are alive, i != j, and (with a radio range) within range -- the relay's own test."""
        talk = self.talker & self.alive & self.radio_alive  # a lost radio session neither sends nor hears
        pairs = talk[:, None] & talk[None, :]
        np.fill_diagonal(pairs, False)
        if self.spec.network.radio_range_m is not None:
            pairs &= in_radio_range(positions, self.spec.network.radio_range_m)
        return pairs

    def _near(self, positions) -> np.ndarray | None:
        """[N, N] bool: whom each agent should subscribe to (radio range on; else None)."""
        r = self.spec.network.radio_range_m
        if r is None:
            return None
        near = in_radio_range(positions, radio_listen_range(r, float(np.max(self.spec.pref_speed)), self.spec.dt))
        near &= self.talker[None, :]
        np.fill_diagonal(near, False)
        return near

    def _events(self, before, event_pub) -> None:
        s = self.sim.state
        after = s.status[0]
        kinds = {ARRIVED: "arrival", COLLIDED: "collision", TIMED_OUT: "timeout"}
        for i in np.flatnonzero((before == ACTIVE) & (after != ACTIVE)):
            other = -1
            if after[i] == COLLIDED:
                d = np.linalg.norm(s.position[0] - s.position[0, i], axis=-1) - s.radius[0] - s.radius[0, i]
                d[i] = np.inf
                other = int(np.argmin(d))
            event_pub.put(wire.encode_event(wire.Event(s.step, s.time, kinds[int(after[i])], int(i), other)))

    def _outcome(self, reason: str) -> wire.Outcome:
        m = self.sim.agent_metrics()
        return wire.Outcome(
            steps=self.sim.state.step, time=self.sim.state.time,
            status=[STATUS_NAMES[int(x)] for x in self.sim.state.status[0]],
            success=m["success"][0].tolist(), collision=m["collision"][0].tolist(),
            late_actions=self.late_actions, actions_expected=self.actions_expected, reason=reason)

    def _save(self, outcome: wire.Outcome, traj) -> None:
        os.makedirs(self.spec.out_dir, exist_ok=True)
        talkers = int(self.talker.sum())
        summary = {
            "run_id": self.spec.run_id, "reason": outcome.reason, "steps": outcome.steps,
            "time": outcome.time, "status": outcome.status, "success": outcome.success,
            "collision": outcome.collision, "late_actions": outcome.late_actions,
            "actions_expected": outcome.actions_expected, "stale_actions": self.stale_actions,
            "radio_rejoins": self.radio_rejoins, "telemetry_dropped": self.telemetry_dropped,
            "stall_ticks": self.stall_ticks, "stall_grace_s": self.stall_grace_s,
            "late_without_grace": self.late_without_grace,
            "policies": self.spec.policies,
            "heard": self.heard_total, "heard_expected": self.heard_expected,
            "heard_per_tick": [self.heard_by_tick.get(t, 0) for t in range(outcome.steps)],
            "expected_per_tick": [self.expected_by_tick.get(t, 0) for t in range(outcome.steps)],
            "late_per_agent": self.late_per_agent.tolist(), "late_per_tick": self.late_per_tick,
            "radio_sessions_lost": self.radio_lost.tolist(),
            "lost_agents": {str(i): {"tick": self.lost_tick.get(i), "token_left_at": at}
                            for i, at in sorted(self.lost_at.items())},
            "delivered_live": [[t, f] for t, f in self.delivered_live],
            "hosts": self.host_labels(), "startup_missing": self.startup_missing,
            "delivered_fraction": (self.heard_total / self.heard_expected) if self.heard_expected else None,
            "communicating_agents": talkers, "rejected": self.rejected.as_dict(),
            "agents_up_at": self.t_agents_up, "loop_wall_s": self.loop_wall_s,
            "tick_rate_hz": (outcome.steps / self.loop_wall_s) if self.loop_wall_s else None,
            "metrics": {k: np.asarray(v[0]).tolist() for k, v in self.sim.agent_metrics().items()},
        }
        tmp = os.path.join(self.spec.out_dir, "outcome.json.tmp")
        with open(tmp, "w") as f:
            json.dump(summary, f, indent=1, default=float)
        os.replace(tmp, os.path.join(self.spec.out_dir, "outcome.json"))
        arrays = {k: np.asarray(v) for k, v in traj.items() if v}
        np.savez_compressed(os.path.join(self.spec.out_dir, "trajectory.npz"), **arrays)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="commgen-swarm-world", description="the swarm's world process")
    ap.add_argument("--spec", required=True, help="run spec JSON (written by the launcher)")
    add_zenoh_args(ap)
    ns = ap.parse_args(argv)
    with open(ns.spec) as f:
        spec = RunSpec.model_validate_json(f.read())
    world = WorldProcess(spec, zenoh_args_from(ns) if (ns.connect or ns.config or ns.listen) else None)
    signal.signal(signal.SIGTERM, lambda *_: world.shutdown("terminated"))
    signal.signal(signal.SIGINT, lambda *_: world.shutdown("interrupted"))
    outcome = world.run()
    return 0 if outcome.reason == "done" and all(outcome.success) else 1


if __name__ == "__main__":
    sys.exit(main())
