"""One agent of the swarm runtime: one OS process, two Zenoh sessions.

Each tick ``t`` (driven by the world's observation on ``obs/<i>``):

1. a communicating agent encodes its message m_i(t) from its observation and publishes it on the
   radio plane (``radio/<i>``, best effort, through the lossy relay);
2. it gathers its peers' tick-``t`` messages until all have arrived or its comm window
   (``network.comm_window_ms``) closes; a message of an earlier tick is discarded (counted as
   late), one more than a tick ahead is rejected, and messages are never carried over;
3. it acts on its observation and what it heard (``act/<i>``, reliable) and publishes telemetry
   (``telemetry/<i>``: plan, peers heard).

Done agents keep messaging (they are still obstacles with an observation) but send no action.
The process exits when the world says the run is over (``world/end``), when the world's
liveliness token disappears, or on SIGINT/SIGTERM.

``python -m agents.agent_process --spec run.json --agent 3 [zenoh flags] [--radio-... flags]``
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import numpy as np
import zenoh

from agents.adapters import make_adapter
from commgen_swarm import wire
from commgen_swarm.runtime_config import RunSpec
from commgen_swarm.zenoh_config import add_zenoh_args, session_config, zenoh_args_from


class AgentProcess:
    """The tick loop of agent ``index`` (sessions opened by :meth:`run`)."""

    def __init__(self, spec: RunSpec, index: int, adapter=None,
                 sensing: dict | None = None, radio: dict | None = None) -> None:
        self.spec = spec
        self.index = index
        self.n = spec.n
        self.keys = wire.Keys(spec.run_id)
        self.adapter = adapter if adapter is not None else make_adapter(spec.policies[index], index, spec)
        self.sensing_kw = sensing or {"connect": spec.sensing_connect}
        radio_ep = spec.radio_connect[index] if spec.radio_connect else spec.sensing_connect
        self.radio_kw = radio or {"connect": radio_ep}
        self.peers = {j for j, p in enumerate(spec.policies)
                      if j != index and p in ("commgen", "echo")}
        self.window = spec.network.comm_window_ms * 1e-3
        self.rejected = wire.RejectCounter()
        self.cond = threading.Condition()
        self.latest: wire.Obs | None = None
        self.current_tick = -1
        self.closed_tick = -1
        self.inbox: dict[int, dict[int, np.ndarray]] = {}
        self.late_radio = 0
        self.stop = threading.Event()
        self.ticks = 0

    # ------------------------------------------------------------------ callbacks (zenoh threads)
    def _on_obs(self, sample) -> None:
        try:
            m = wire.decode_obs(sample.payload.to_bytes(), self.n, key_agent=self.index)
            with self.cond:
                wire.check_tick(m.tick, self.current_tick + 1, ahead=1 << 30)
                if self.latest is None or m.tick > self.latest.tick:
                    self.latest = m
                self.cond.notify_all()
        except wire.WireError as e:
            self.rejected.add("obs", e)

    def _on_radio(self, sample) -> None:
        try:
            key_agent = wire.Keys.last_index(sample.key_expr)
            m = wire.decode_radio(sample.payload.to_bytes(), self.n, key_agent=key_agent)
            if m.sender == self.index:
                return
            if m.sender not in self.peers:
                raise wire.WireError("agent", f"{m.sender} is not a communicating peer")
            with self.cond:
                if m.tick <= self.closed_tick:  # its tick's window already closed
                    self.late_radio += 1
                    raise wire.WireError("stale", f"tick {m.tick} after its window closed")
                wire.check_tick(m.tick, self.current_tick, ahead=1)
                self.inbox.setdefault(m.tick, {})[m.sender] = m.msg
                self.cond.notify_all()
        except wire.WireError as e:
            self.rejected.add("radio", e)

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
        with self.cond:
            self.cond.notify_all()

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        with zenoh.open(session_config(**self.sensing_kw)) as ses:
            radio = None
            if self.adapter.communicates:
                radio = zenoh.open(session_config(radio=True, **self.radio_kw))
            try:
                return self._loop(ses, radio)
            finally:
                if radio is not None:
                    radio.close()

    def _loop(self, ses, radio) -> int:
        k = self.keys
        subs = [ses.declare_subscriber(k.obs(self.index), self._on_obs),
                ses.declare_subscriber(k.end, self._on_end),
                ses.liveliness().declare_subscriber(k.alive("world", 0), self._on_world_alive)]
        act_pub = ses.declare_publisher(k.act(self.index), reliability=zenoh.Reliability.RELIABLE,
                                        congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        tel_pub = ses.declare_publisher(k.telemetry(self.index),
                                        congestion_control=zenoh.CongestionControl.DROP)
        radio_pub = None
        if radio is not None:
            subs.append(radio.declare_subscriber(k.radio_all, self._on_radio))
            radio_pub = radio.declare_publisher(
                k.radio(self.index), reliability=zenoh.Reliability.BEST_EFFORT,
                congestion_control=zenoh.CongestionControl.DROP, express=True)
        token = ses.liveliness().declare_token(k.alive("agent", self.index))
        try:
            while not self.stop.is_set():
                obs = self._next_obs()
                if obs is None:
                    continue
                self._tick(obs, act_pub, tel_pub, radio_pub)
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()
        return 0

    def _next_obs(self) -> wire.Obs | None:
        with self.cond:
            while not self.stop.is_set() and (self.latest is None or self.latest.tick <= self.current_tick):
                self.cond.wait(0.5)
            if self.stop.is_set():
                return None
            obs, self.latest = self.latest, None
            self.current_tick = obs.tick
            for t in [t for t in self.inbox if t < obs.tick]:
                del self.inbox[t]  # a past tick's messages are never mixed into this one
            return obs

    def _tick(self, m: wire.Obs, act_pub, tel_pub, radio_pub) -> None:
        t0 = time.perf_counter()
        a = self.adapter
        received = np.zeros((0, 1), dtype=np.float32)
        heard: list[int] = []
        if radio_pub is not None:
            msg = a.message(m.obs)
            radio_pub.put(wire.encode_radio(wire.Radio(m.tick, self.index, msg)))
            deadline = time.monotonic() + self.window
            with self.cond:
                while not self.stop.is_set():
                    box = self.inbox.get(m.tick, {})
                    left = deadline - time.monotonic()
                    if len(box) >= len(self.peers) or left <= 0:
                        break
                    self.cond.wait(left)
                box = dict(self.inbox.pop(m.tick, {}))
                self.closed_tick = m.tick  # later arrivals for this tick are late
            heard = sorted(box)
            if heard:
                received = np.stack([box[j] for j in heard]).astype(np.float32)
            else:
                received = np.zeros((0, np.asarray(msg).shape[-1]), dtype=np.float32)
        if m.active:
            state = m.state.to_world_state() if (a.privileged and m.state is not None) else None
            action = np.asarray(a.act(m.obs, received, state), dtype=np.float64).reshape(2)
            act_pub.put(wire.encode_act(wire.Act(m.tick, self.index, action)))
        plan = a.plan if m.active else None
        tel_pub.put(wire.encode_telemetry(wire.Telemetry(
            tick=m.tick, agent=self.index, plan=plan if plan is not None else np.zeros((0, 2)),
            heard=heard, late=self.late_radio, rejected=self.rejected.total,
            compute_ms=(time.perf_counter() - t0) * 1e3)))
        self.ticks += 1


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
