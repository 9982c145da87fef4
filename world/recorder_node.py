"""The recorder's node: turns the runtime's wire messages (key, payload) into :class:`Recorder`
calls, validating each with :mod:`commgen_swarm.runtime.wire` and counting what it rejects; no Zenoh in here.
"""

from __future__ import annotations

import numpy as np

from commgen_swarm.simulator import ACTIVE
from commgen_swarm.world.rerun_sink import Recorder


class RecorderNode:
    """Turns the runtime's wire messages into :class:`Recorder` calls (no Zenoh in here).

    ``handle_sample(key, payload)`` takes one sample of the keys in :class:`commgen_swarm.runtime.wire.Keys`
    and returns True if it was recorded. Invalid messages (every ``WireError``, an agent id that
    differs from the key's, a tick far from the world's) are counted in :attr:`rejected` and
    dropped. Until the world's Meta has arrived (it gives N, dt, goals), other samples are held
    (up to ``max_pending``) and replayed after it.

    Timing assumption: the State of tick t is the state the agents observe at tick t, so agent i's
    tick-t plan is drawn from State(t)'s position and heading of agent i (the latest State if
    State(t) has not arrived yet). Telemetry ``heard`` lists the peers whose tick-t message
    reached agent i; ``world/links`` at tick t shows all of them.
    """

    #: telemetry or events this many ticks past the newest State are rejected as ``future``
    MAX_AHEAD = 16
    #: per-tick caches (states, links) keep this many recent ticks
    KEEP_TICKS = 64

    def __init__(self, recorder: Recorder, keys, max_pending: int = 20000) -> None:
        from commgen_swarm.runtime import wire

        self.wire = wire
        self.recorder = recorder
        self.keys = keys
        self.rejected = wire.RejectCounter()
        self.meta = None
        self.ended: tuple[int, str] | None = None
        self.outcome = None
        self.max_pending = max_pending
        self._pending: list[tuple[str, bytes]] = []
        self._states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._latest_tick = -1
        # tick -> (links heard, agents that reported, their compute_ms)
        self._links: dict[int, tuple[set[tuple[int, int]], set[int], list[float]]] = {}
        self._links_logged: set[int] = set()
        self._shielded: dict[int, int] = {}  # agent -> commands its safety filter replaced so far
        self.counts: dict[str, int] = {}
        k = keys
        self._exact = {k.meta: "meta", k.state: "state", k.events: "event", k.outcome: "outcome",
                       k.end: "end", k.radio_stats: "link_stats"}
        self._telemetry_prefix = f"{k.prefix}/telemetry/"

    def kind_of(self, key: str) -> str | None:
        key = str(key)
        if key in self._exact:
            return self._exact[key]
        if key.startswith(self._telemetry_prefix):
            return "telemetry"
        return None

    def handle_sample(self, key: str, payload: bytes) -> bool:
        kind = self.kind_of(key)
        if kind is None:
            self.rejected.add("unknown", self.wire.WireError("field", f"key {str(key)[:80]}"))
            return False
        try:
            if kind == "meta":
                return self._on_meta(payload)
            if self.meta is None:
                if len(self._pending) < self.max_pending:
                    self._pending.append((str(key), bytes(payload)))
                return False
            return getattr(self, f"_on_{kind}")(key, payload)
        except self.wire.WireError as err:
            self.rejected.add(kind, err)
            return False
        except ValueError as err:  # a decoded message the Recorder still refuses
            self.rejected.add(kind, self.wire.WireError("field", str(err)[:200]))
            return False

    # ---- handlers ----
    def _count(self, kind: str) -> bool:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        return True

    def _check_tick(self, tick: int) -> None:
        if self._latest_tick >= 0 and tick > self._latest_tick + self.MAX_AHEAD:
            raise self.wire.WireError("future", f"tick {tick} > newest state {self._latest_tick} + {self.MAX_AHEAD}")

    def _on_meta(self, payload) -> bool:
        meta = self.wire.decode_meta(payload)
        if self.meta is not None:  # the queryable and the publication may both answer
            return False
        if meta.run_id != self.keys.run_id:
            raise self.wire.WireError("field", f"meta of run {meta.run_id!r}, expected {self.keys.run_id!r}")
        self.meta = meta
        self.recorder.log_static_scene(meta.goal, meta.radius, names=[str(i) for i in range(meta.n)],
                                       policies=meta.policies, dt=meta.dt)
        self._count("meta")
        pending, self._pending = self._pending, []
        for key, data in pending:
            self.handle_sample(key, data)
        return True

    def _on_state(self, key, payload) -> bool:
        st = self.wire.decode_state(payload, self.meta.n)
        if st.tick < self._latest_tick - self.KEEP_TICKS:
            raise self.wire.WireError("stale", f"state tick {st.tick} < newest {self._latest_tick}")
        # the world publishes every tick in order: a far jump (a forged tick 10^6) is not its
        # own, and taken it would make every real state after it look stale
        if st.tick > self.meta.max_steps + 1:
            raise self.wire.WireError("future", f"state tick {st.tick} > the run's last {self.meta.max_steps + 1}")
        self._check_tick(st.tick)
        self._states[st.tick] = (st.position, st.heading)
        self._latest_tick = max(self._latest_tick, st.tick)
        self.flush_links(before=st.tick)
        self._trim(self._states)
        self.recorder.log_tick(st.tick, st.time, st.position, st.heading, st.velocity, st.radius, st.status)
        self.recorder.log_scalars(
            st.tick, agents_done=int(np.count_nonzero(st.status != ACTIVE)), late_actions=st.late_actions,
            delivered_fraction=(st.delivered_fraction if st.delivered_fraction >= 0 and st.delivered_tick is None
                                else None))
        if st.delivered_fraction >= 0 and st.delivered_tick is not None:
            # the fraction of a past tick whose reports are all in: drawn at that tick
            self.recorder.log_scalars(st.delivered_tick, delivered_fraction=st.delivered_fraction)
        return self._count("state")

    def _on_telemetry(self, key, payload) -> bool:
        agent = self.wire.Keys.last_index(key)
        tm = self.wire.decode_telemetry(payload, self.meta.n, key_agent=agent)
        self._check_tick(tm.tick)
        if tm.tick < self._latest_tick - self.KEEP_TICKS // 2:
            raise self.wire.WireError("stale", f"telemetry tick {tm.tick} < newest state {self._latest_tick}")
        state = self._states.get(tm.tick) or self._states.get(self._latest_tick)
        if tm.plan.shape[0] > 0 and state is not None:
            position, heading = state
            self.recorder.log_plan(tm.tick, tm.agent, tm.plan, position[tm.agent], heading[tm.agent], self.meta.dt)
        links, reporters, compute = self._links.setdefault(tm.tick, (set(), set(), []))
        links.update((int(h), tm.agent) for h in tm.heard if int(h) != tm.agent)
        reporters.add(tm.agent)
        compute.append(tm.compute_ms)
        self._shielded[tm.agent] = max(self._shielded.get(tm.agent, 0), tm.shielded)
        if tm.tick in self._links_logged or len(reporters) >= self.meta.n:
            self._log_links(tm.tick)  # complete (or a late report for a tick already drawn)
        return self._count("telemetry")

    def _log_links(self, tick: int) -> None:
        links, _, compute = self._links.get(tick, (set(), set(), []))
        state = self._states.get(tick)
        self.recorder.log_links(tick, sorted(links), positions=None if state is None else state[0])
        if compute:
            self.recorder.log_metric(tick, "compute_ms/max", max(compute))
            self.recorder.log_metric(tick, "compute_ms/mean", sum(compute) / len(compute))
        if self._shielded:
            self.recorder.log_metric(tick, "shield_interventions", sum(self._shielded.values()))
        self._links_logged.add(tick)

    def flush_links(self, before: int | None = None) -> None:
        """Draw the links of every tick (before ``before``) not drawn yet: agents that are done send
        no telemetry, so a tick's links are drawn once the next State shows the tick is over."""
        for tick in sorted(self._links):
            if (before is None or tick < before) and tick not in self._links_logged:
                self._log_links(tick)
        self._trim(self._links)
        if len(self._links_logged) > 4 * self.KEEP_TICKS:
            self._links_logged = {t for t in self._links_logged if t in self._links}

    def _on_event(self, key, payload) -> bool:
        ev = self.wire.decode_event(payload, self.meta.n)
        self._check_tick(ev.tick)
        other = f" with agent {ev.other}" if ev.other >= 0 else ""
        self.recorder.log_event(ev.tick, ev.kind, ev.agent,
                                f"agent {ev.agent} {ev.kind.replace('_', ' ')}{other} at t={ev.time:.2f}s")
        return self._count("event")

    def _on_link_stats(self, key, payload) -> bool:
        ls = self.wire.decode_link_stats(payload, self.meta.n)
        tick = ls.tick if ls.tick >= 0 else max(self._latest_tick, 0)
        self._check_tick(tick)
        # link i is agent i's receiver link: the per-receiver loss p applies there
        self.recorder.log_link_counters(
            tick, sent=ls.down_sent, delivered=ls.down_delivered, dropped=ls.down_dropped, links=ls.agents,
            extra={"uplink_sent": sum(ls.up_sent), "uplink_dropped": sum(ls.up_dropped)},
        )
        return self._count("link_stats")

    def _on_outcome(self, key, payload) -> bool:
        oc = self.wire.decode_outcome(payload, self.meta.n)
        self.outcome = oc
        summary = {"steps": oc.steps, "time": oc.time, "status": oc.status, "success": oc.success,
                   "collision": oc.collision, "late_actions": oc.late_actions,
                   "actions_expected": oc.actions_expected, "reason": oc.reason}
        text = (f"{sum(oc.success)}/{len(oc.success)} arrived, {sum(oc.collision)} collided, "
                f"{oc.steps} steps, {oc.late_actions} late actions ({oc.reason})")
        self.recorder.log_outcome(oc.steps, summary, text)
        return self._count("outcome")

    def _on_end(self, key, payload) -> bool:
        self.ended = self.wire.decode_end(payload)
        return self._count("end")

    def close(self) -> None:
        """Draw what is still buffered (links of the last ticks); the Recorder is closed by its owner."""
        self.flush_links()

    def _trim(self, cache: dict) -> None:
        if len(cache) > self.KEEP_TICKS:
            for old in sorted(cache)[: len(cache) - self.KEEP_TICKS]:
                del cache[old]


