"""The swarm runtime's wire protocol: Zenoh key expressions and msgpack message schemas.

Every process of a run (world, agents, relay, recorder, launcher) talks only through the keys
below, all under one per-run prefix, so two runs on one host never cross-talk::

    commgen/<run_id>/world/meta          Meta        world -> all        once, after start-up (also a queryable)
    commgen/<run_id>/world/state         State       world -> recorder   every tick (the global state)
    commgen/<run_id>/world/events        Event       world -> recorder   arrival / collision / timeout / late action
    commgen/<run_id>/world/outcome       Outcome     world -> launcher   once, at the end
    commgen/<run_id>/world/end           End         world -> all        the run is over: exit
    commgen/<run_id>/world/rejoin        Rejoin      world -> agents     start-up: these agents reopen their radio session
    commgen/<run_id>/obs/<i>             Obs         world -> agent i    every tick (reliable; privileged state for experts)
    commgen/<run_id>/act/<i>             Act         agent i -> world    every tick the agent is active (reliable)
    commgen/<run_id>/telemetry/<i>       Telemetry   agent i -> recorder every tick (plan, peers heard; with no
                                                     recorder only a done agent's: the rest rides in Act)
    commgen/<run_id>/radio/<i>           Radio       agent i -> agents   every tick (RADIO PLANE: lossy UDP relay)
    commgen/<run_id>/radio_stats         LinkStats   relay -> recorder   ~5 Hz, cumulative per-link counters
    commgen/<run_id>/ctrl/radio          RadioControl operator -> relay  change the loss model while running
                                         (access control: only the run's operator credential)
    commgen/<run_id>/alive/<role>/<i>    (liveliness token, no payload)  role in agent|radio|recorder|relay|world
                                         (radio/<i>: declared on agent i's radio session, through the
                                         lossy relay: it disappears if loss ever kills that session)

Payloads are msgpack maps with string keys, except the radio message (below). Every map carries
``"v": PROTOCOL_VERSION`` and ``"t": <type tag>`` (so a message published on the wrong key is
rejected). Numeric arrays are
msgpack *bin* fields holding the raw little-endian bytes, row-major, with the dtype and shape the
schema gives (``f8`` = float64, ``f4`` = float32, ``i1`` = int8); lists of small integers are
msgpack arrays. ``N`` is the run's number of agents (from Meta), ``d`` a radio message's length.

    Meta       run_id:str n:int dt:float seed:int mode:str policies:[str]*N start:f8[N,2]
               goal:f8[N,2] radius:f8[N] pref_speed:f8[N] max_steps:int
    State      tick:int time:float position:f8[N,2] heading:f8[N] velocity:f8[N,2] goal:f8[N,2]
               radius:f8[N] pref_speed:f8[N] status:i1[N] action:f8[N,2] alive:[bool]*N
               late_actions:int (cumulative) delivered_fraction:float (of tick delivered_tick;
               -1 if no radio or no tick's reports are all in yet) [delivered_tick:int] (a past
               tick: the fraction is published only once every live agent's report of it is in)
    Event      tick:int time:float kind:str agent:int other:int (-1 if none)
    Outcome    steps:int time:float status:[str]*N success:[bool]*N collision:[bool]*N
               late_actions:int actions_expected:int reason:str
    End        tick:int reason:str
    Rejoin     agents:[int] (whose radio session's token has not reached the world)
    Obs        tick:int agent:int obs:f8[8] active:bool [state: Privileged]
               [budget:float] (s from publish to the world's action deadline of this tick)
               [deadline:float] (that deadline on the world's wall clock, time.time())
               [peers:[int]] (with network.radio_range_m: the peers in radio range this tick)
               [near:[int]] (... and the peers to subscribe to: within the listen range)
    Privileged position:f8[N,2] heading:f8[N] velocity:f8[N,2] prev_velocity:f8[N,2] goal:f8[N,2]
               radius:f8[N] pref_speed:f8[N] status:i1[N] last_action:f8[N,2] step:int time:float
    Act        tick:int agent:int action:f8[2] [report: {heard:[int] late:int rejected:int
               compute_ms:float shielded:int}] (the tick's Telemetry without its plan)
    Telemetry  tick:int agent:int plan:f4[K,2] (K = plan_len, 0..MAX_PLAN) plan_len:int
               heard:[int] (peers whose tick message arrived in the window) late:int
               rejected:int (cumulative) compute_ms:float [shielded:int] (cumulative: commands the
               agent's safety filter replaced; optional, 0 when absent)
    Radio      NOT msgpack: a fixed little-endian binary layout (it is N^2 per tick, and the relay
               reads its tick and sender from the datagram without decoding anything else):
               msg: d x f4 (or f2) | zero pad (to RADIO_MIN_PAYLOAD bytes in all) |
               trailer (20 bytes): tick:u64 sender:u32 d:u16 dtype:u8 (0 f4, 1 f2; 255: a
               tombstone: lockstep's relay passes a dropped message so, its numbers zeroed)
               version:u8 magic:b"CGrd". The trailer ends the payload, and the payload ends the
               Zenoh datagram, so ``radio_trailer(datagram)`` finds it at the datagram's end.
    LinkStats  time:float tick:int agents:[int] up_sent up_dropped down_sent down_dropped
               down_delivered exempt:[int] (one per agent link, cumulative datagram counts)
               settings:map (the NetworkSection in force) [out_of_range:[int]] (radio range drops)
               [stale:[int]] (radio datagrams that reached the relay after the world left their tick)
               [expired:[int]] (... after their lifetime, ``NetworkSection.lifetime_ms``)
    RadioControl  any subset of the NetworkSection fields (validated by the relay)
    RadioBundle  (``runtime.radio_bundle_ms``: the relay's hub to one receiver, ``radio_in/<i>``)
               k radio payloads, each ``len:u16`` then its bytes, then ``k:u16`` and
               magic:b"CGbd" (not a radio trailer: a bundle is never judged as one message)

Every ``decode_*`` validates strictly and raises :class:`WireError` (never anything else) on:
malformed msgpack (or a malformed radio layout), payloads over the type's byte limit, a missing, unknown or mistyped field, a
wrong array size, NaN/inf, an agent id out of range or different from the key's, and (with
:func:`check_tick`) a stale or far-future tick. Receivers count rejections in a
:class:`RejectCounter` and carry on. The radio payload is padded to at least
``RADIO_MIN_PAYLOAD`` bytes so its datagram is never mistaken for a handshake/keep-alive frame by
the relay's size exemption either.

Why one file of ~900 lines: it is the runtime's whole wire format, one validator per message
kind with the schema above; a reader checking what the network may carry reads one file.
"""

from __future__ import annotations

import math
import re
import struct
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

import msgpack
import numpy as np

from commgen_swarm.episode import STATUS_NAMES
from commgen_swarm.observation import OBS_DIM, POSE_DIM

PROTOCOL_VERSION = 1
MAX_AGENTS = 1024
MAX_MESSAGE_DIM = 256
MAX_PLAN = 128
RADIO_MIN_PAYLOAD = 72
_RUN_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_INDEX = re.compile(r"[0-9]{1,6}")  # ASCII digits only: str.isdigit() also takes "²", which int() refuses
ROLES = ("agent", "hub", "radio", "recorder", "relay", "world")  # radio: agent i's radio session
EVENT_KINDS = ("arrival", "collision", "timeout", "late_action", "agent_lost")

# byte limits per message type (N <= MAX_AGENTS); a payload above its limit is rejected unparsed
_F8 = 8


def _state_limit(n: int = MAX_AGENTS) -> int:
    return 512 + n * (14 * _F8 + 8)


def limits(n: int = MAX_AGENTS) -> dict[str, int]:
    """The byte limit of each message type for runs of up to ``n`` agents."""
    return {
        "meta": 4096 + n * (6 * _F8 + 32),
        "state": _state_limit(n),
        "event": 256,
        "outcome": 1024 + n * 16,
        "end": 256,
        "rejoin": 64 + n * 3,
        "obs": 384 + _state_limit(n) + n * 3,  # 64 of it for the optional pose
        "act": 256 + n * 3,  # with a report (an agent's heard list) when nothing records
        "telemetry": 512 + MAX_PLAN * 8 + n * 3,
        "radio": 64 + MAX_MESSAGE_DIM * 4 + RADIO_MIN_PAYLOAD,
        "link_stats": 2048 + n * 7 * 9,
        "radio_control": 2048,
    }


LIMITS = limits()


def sensing_payload_bound(n: int) -> int:
    """The largest payload any sensing-plane message (every type but the radio's) of an N-agent
    run may have: :func:`limits` for N agents."""
    return max(v for k, v in limits(n).items() if k != "radio")


class WireError(ValueError):
    """A message that failed validation. ``reason`` is one of: malformed, oversized, version,
    type, field, shape, nonfinite, agent, stale, future, duplicate, internal (a receiver's own
    error while handling it: counted, never raised out of a callback)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


class RejectCounter:
    """Thread-safe counts of rejected messages by (message type, reason)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: Counter = Counter()

    def add(self, kind: str, error: WireError, count: int = 1) -> None:
        with self._lock:
            self.counts[(kind, error.reason)] += int(count)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return {f"{k}:{r}": c for (k, r), c in sorted(self.counts.items())}

    def guard(self, kind: str, handler):
        """``handler`` wrapped for use as a Zenoh callback: a :class:`WireError` it raises is
        counted under (``kind``, its reason), any other exception under (``kind``, "internal");
        nothing escapes into Zenoh's thread (where an exception would end the callback's
        delivery or the process)."""

        def guarded(*args):
            try:
                return handler(*args)
            except WireError as e:
                self.add(kind, e)
            except Exception as e:  # a receiver bug or a value no decoder foresaw
                self.add(kind, WireError("internal", type(e).__name__))
            return None

        return guarded


# ---------------------------------------------------------------------------------------- keys
class Keys:
    """Key expressions of one run (see the module docstring)."""

    def __init__(self, run_id: str) -> None:
        if not isinstance(run_id, str) or not _RUN_ID.match(run_id):
            raise ValueError(f"run id must match {_RUN_ID.pattern}, got {run_id!r}")
        self.run_id = run_id
        self.prefix = f"commgen/{run_id}"
        p = self.prefix
        self.meta = f"{p}/world/meta"
        self.state = f"{p}/world/state"
        self.events = f"{p}/world/events"
        self.outcome = f"{p}/world/outcome"
        self.end = f"{p}/world/end"
        self.rejoin = f"{p}/world/rejoin"
        self.radio_stats = f"{p}/radio_stats"
        self.radio_control = f"{p}/ctrl/radio"
        self.act_all = f"{p}/act/*"
        self.radio_all = f"{p}/radio/*"
        self.radio_in_all = f"{p}/radio_in/*"
        self.telemetry_all = f"{p}/telemetry/*"
        self.obs_all = f"{p}/obs/*"
        self.alive_all = f"{p}/alive/**"

    def obs(self, i: int) -> str:
        return f"{self.prefix}/obs/{int(i)}"

    def act(self, i: int) -> str:
        return f"{self.prefix}/act/{int(i)}"

    def host(self, k: int) -> str:
        """Joining host k's relay answers here where it runs (a run across hosts)."""
        return f"{self.prefix}/host/{int(k)}"

    @property
    def host_all(self) -> str:
        return f"{self.prefix}/host/*"

    def radio(self, i: int) -> str:
        return f"{self.prefix}/radio/{int(i)}"

    def radio_in(self, i: int) -> str:
        """Agent i's bundles (``runtime.radio_bundle_ms``): the messages the hub kept for it."""
        return f"{self.prefix}/radio_in/{int(i)}"

    def telemetry(self, i: int) -> str:
        return f"{self.prefix}/telemetry/{int(i)}"

    def alive(self, role: str, i: int = 0) -> str:
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        return f"{self.prefix}/alive/{role}/{int(i)}"

    @staticmethod
    def last_index(key_expr) -> int:
        """The trailing integer of a key (``.../act/3`` -> 3); WireError('agent') otherwise."""
        tail = str(key_expr).rsplit("/", 1)[-1]
        if not _INDEX.fullmatch(tail):
            raise WireError("agent", f"key {str(key_expr)[:80]!r} has no agent index")
        return int(tail)

    @staticmethod
    def alive_role(key_expr) -> tuple[str, int]:
        """(role, index) of a liveliness key; WireError otherwise."""
        parts = str(key_expr).split("/")
        if len(parts) < 2 or parts[-2] not in ROLES or not _INDEX.fullmatch(parts[-1]):
            raise WireError("field", f"bad liveliness key {str(key_expr)[:80]!r}")
        return parts[-2], int(parts[-1])


# ------------------------------------------------------------------------------ field helpers
def _pack(kind: str, body: dict) -> bytes:
    body["v"] = PROTOCOL_VERSION
    body["t"] = kind
    return msgpack.packb(body, use_bin_type=True)


def _as_bytes(payload) -> bytes:
    """bytes of a payload given as bytes, a memoryview or a zenoh.ZBytes; WireError otherwise."""
    if isinstance(payload, memoryview):
        payload = payload.tobytes()
    elif hasattr(payload, "to_bytes") and not isinstance(payload, (bytes, bytearray)):
        payload = payload.to_bytes()  # zenoh.ZBytes
    if not isinstance(payload, (bytes, bytearray)):
        raise WireError("malformed", f"payload of type {type(payload).__name__}")
    return payload


def _unpack(payload, kind: str, required: set[str], optional: set[str] = frozenset()) -> dict:
    payload = _as_bytes(payload)
    if len(payload) > LIMITS[kind]:
        raise WireError("oversized", f"{kind} payload of {len(payload)} bytes > {LIMITS[kind]}")
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError("malformed", f"{type(exc).__name__}") from None
    if not isinstance(obj, dict):
        raise WireError("malformed", f"{kind}: not a map")
    if obj.get("v") != PROTOCOL_VERSION:
        raise WireError("version", f"{kind}: protocol version {obj.get('v')!r}")
    if obj.get("t") != kind:
        raise WireError("type", f"expected {kind}, got {str(obj.get('t'))[:32]!r}")
    keys = set(obj) - {"v", "t"}
    missing = required - keys
    if missing:
        raise WireError("field", f"{kind}: missing {sorted(missing)}")
    unknown = keys - required - set(optional)
    if unknown:
        raise WireError("field", f"{kind}: unknown {sorted(map(str, unknown))[:4]}")
    return obj


def _int(obj: dict, key: str, lo: int, hi: int) -> int:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise WireError("field", f"{key} must be an int")
    if not lo <= v <= hi:
        raise WireError("agent" if key in ("agent", "sender") else "field", f"{key}={v} outside [{lo}, {hi}]")
    return v


def _float(obj: dict, key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WireError("field", f"{key} must be a number")
    v = float(v)
    if not math.isfinite(v):
        raise WireError("nonfinite", key)
    if not lo <= v <= hi:
        raise WireError("field", f"{key}={v} outside [{lo}, {hi}]")
    return v


def _bool(obj: dict, key: str) -> bool:
    v = obj[key]
    if not isinstance(v, bool):
        raise WireError("field", f"{key} must be a bool")
    return v


def _str(obj: dict, key: str, choices=None, max_len: int = 256) -> str:
    v = obj[key]
    if not isinstance(v, str) or len(v) > max_len:
        raise WireError("field", f"{key} must be a string of at most {max_len} characters")
    if choices is not None and v not in choices:
        raise WireError("field", f"{key}={v[:32]!r} not in {choices}")
    return v


def _arr(obj: dict, key: str, dtype: str, shape: tuple[int, ...], finite: bool = True) -> np.ndarray:
    v = obj[key]
    if not isinstance(v, (bytes, bytearray)):
        raise WireError("field", f"{key} must be bin")
    dt = np.dtype(dtype).newbyteorder("<")
    count = int(np.prod(shape)) if shape else 1
    if len(v) != count * dt.itemsize:
        raise WireError("shape", f"{key}: {len(v)} bytes, expected {shape} x {dt.itemsize}")
    a = np.frombuffer(v, dtype=dt).reshape(shape).astype(dt.newbyteorder("="))
    if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise WireError("nonfinite", key)
    return a


def _int_list(obj: dict, key: str, n: int, lo: int, hi: int) -> list[int]:
    v = obj[key]
    if not isinstance(v, list) or len(v) != n:
        raise WireError("shape", f"{key} must be a list of {n}")
    for x in v:
        if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
            raise WireError("field", f"{key} entries must be ints in [{lo}, {hi}]")
    return v


def _bool_list(obj: dict, key: str, n: int) -> list[bool]:
    v = obj[key]
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, bool) for x in v):
        raise WireError("shape", f"{key} must be a list of {n} bools")
    return v


def _bin(a, dtype: str) -> bytes:
    return np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()


def _n(n: int) -> int:
    if not 1 <= int(n) <= MAX_AGENTS:
        raise WireError("field", f"n={n} outside [1, {MAX_AGENTS}]")
    return int(n)


MAX_TICK = 2**40


def check_tick(tick: int, current: int, ahead: int = 1) -> None:
    """Reject a message for a past tick (``stale``) or more than ``ahead`` ticks in the future
    (``future``) relative to the receiver's current tick."""
    if tick < current:
        raise WireError("stale", f"tick {tick} < current {current}")
    if tick > current + ahead:
        raise WireError("future", f"tick {tick} > current {current} + {ahead}")


def _agent_matches(agent: int, key_agent: int | None) -> None:
    if key_agent is not None and agent != key_agent:
        raise WireError("agent", f"payload agent {agent} on the key of agent {key_agent}")


# ------------------------------------------------------------------------------------ messages
@dataclass
class Meta:
    run_id: str
    n: int
    dt: float
    seed: int
    mode: str
    policies: list[str]
    start: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    pref_speed: np.ndarray
    max_steps: int


def encode_meta(m: Meta) -> bytes:
    return _pack("meta", {
        "run_id": m.run_id, "n": int(m.n), "dt": float(m.dt), "seed": int(m.seed), "mode": m.mode,
        "policies": list(m.policies), "start": _bin(m.start, "f8"), "goal": _bin(m.goal, "f8"),
        "radius": _bin(m.radius, "f8"), "pref_speed": _bin(m.pref_speed, "f8"),
        "max_steps": int(m.max_steps),
    })


def decode_meta(payload) -> Meta:
    o = _unpack(payload, "meta", {"run_id", "n", "dt", "seed", "mode", "policies", "start", "goal",
                                  "radius", "pref_speed", "max_steps"})
    n = _n(_int(o, "n", 1, MAX_AGENTS))
    pol = o["policies"]
    if not isinstance(pol, list) or len(pol) != n or not all(isinstance(p, str) and len(p) < 64 for p in pol):
        raise WireError("shape", f"policies must be {n} strings")
    return Meta(
        run_id=_str(o, "run_id", max_len=64), n=n, dt=_float(o, "dt", 1e-6, 3600.0),
        seed=_int(o, "seed", -(2**63), 2**63 - 1), mode=_str(o, "mode", ("lockstep", "realtime")),
        policies=pol, start=_arr(o, "start", "f8", (n, 2)), goal=_arr(o, "goal", "f8", (n, 2)),
        radius=_arr(o, "radius", "f8", (n,)), pref_speed=_arr(o, "pref_speed", "f8", (n,)),
        max_steps=_int(o, "max_steps", 0, MAX_TICK),
    )


@dataclass
class State:
    tick: int
    time: float
    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    pref_speed: np.ndarray
    status: np.ndarray
    action: np.ndarray
    alive: list[bool]
    late_actions: int = 0
    delivered_fraction: float = -1.0
    delivered_tick: int | None = None  # the tick delivered_fraction tells of (its reports all in)


_STATE_F8 = {"position": 2, "heading": 0, "velocity": 2, "goal": 2, "radius": 0, "pref_speed": 0,
             "action": 2}


def encode_state(s: State) -> bytes:
    body = {k: _bin(getattr(s, k), "f8") for k in _STATE_F8}
    body.update(tick=int(s.tick), time=float(s.time), status=_bin(s.status, "i1"),
                alive=[bool(a) for a in s.alive], late_actions=int(s.late_actions),
                delivered_fraction=float(s.delivered_fraction))
    if s.delivered_tick is not None:
        body["delivered_tick"] = int(s.delivered_tick)
    return _pack("state", body)


def decode_state(payload, n: int) -> State:
    n = _n(n)
    o = _unpack(payload, "state", set(_STATE_F8) | {"tick", "time", "status", "alive",
                                                     "late_actions", "delivered_fraction"},
                {"delivered_tick"})
    arrays = {k: _arr(o, k, "f8", (n, 2) if d else (n,)) for k, d in _STATE_F8.items()}
    status = _arr(o, "status", "i1", (n,))
    if np.any((status < 0) | (status > 3)):
        raise WireError("field", "status outside 0..3")
    return State(tick=_int(o, "tick", 0, MAX_TICK), time=_float(o, "time", 0.0), status=status,
                 alive=_bool_list(o, "alive", n), late_actions=_int(o, "late_actions", 0, MAX_TICK),
                 delivered_fraction=_float(o, "delivered_fraction", -1.0, 1.0),
                 delivered_tick=_int(o, "delivered_tick", 0, MAX_TICK) if "delivered_tick" in o else None,
                 **arrays)


@dataclass
class Event:
    tick: int
    time: float
    kind: str
    agent: int
    other: int = -1


def encode_event(e: Event) -> bytes:
    return _pack("event", {"tick": int(e.tick), "time": float(e.time), "kind": e.kind,
                           "agent": int(e.agent), "other": int(e.other)})


def decode_event(payload, n: int) -> Event:
    o = _unpack(payload, "event", {"tick", "time", "kind", "agent", "other"})
    return Event(tick=_int(o, "tick", 0, MAX_TICK), time=_float(o, "time", 0.0),
                 kind=_str(o, "kind", EVENT_KINDS), agent=_int(o, "agent", 0, _n(n) - 1),
                 other=_int(o, "other", -1, n - 1))


@dataclass
class Outcome:
    steps: int
    time: float
    status: list[str]
    success: list[bool]
    collision: list[bool]
    late_actions: int
    actions_expected: int
    reason: str


def encode_outcome(o: Outcome) -> bytes:
    return _pack("outcome", {"steps": int(o.steps), "time": float(o.time), "status": list(o.status),
                             "success": [bool(x) for x in o.success],
                             "collision": [bool(x) for x in o.collision],
                             "late_actions": int(o.late_actions),
                             "actions_expected": int(o.actions_expected), "reason": o.reason})


def decode_outcome(payload, n: int) -> Outcome:
    n = _n(n)
    o = _unpack(payload, "outcome", {"steps", "time", "status", "success", "collision",
                                     "late_actions", "actions_expected", "reason"})
    st = o["status"]
    if not isinstance(st, list) or len(st) != n or not all(s in STATUS_NAMES for s in st):
        raise WireError("shape", f"status must be {n} of {STATUS_NAMES}")
    return Outcome(steps=_int(o, "steps", 0, MAX_TICK), time=_float(o, "time", 0.0), status=st,
                   success=_bool_list(o, "success", n), collision=_bool_list(o, "collision", n),
                   late_actions=_int(o, "late_actions", 0, MAX_TICK),
                   actions_expected=_int(o, "actions_expected", 0, MAX_TICK),
                   reason=_str(o, "reason", max_len=128))


def encode_end(tick: int, reason: str) -> bytes:
    return _pack("end", {"tick": int(tick), "reason": str(reason)[:128]})


def decode_end(payload) -> tuple[int, str]:
    o = _unpack(payload, "end", {"tick", "reason"})
    return _int(o, "tick", 0, MAX_TICK), _str(o, "reason", max_len=128)


def encode_rejoin(agents) -> bytes:
    return _pack("rejoin", {"agents": [int(a) for a in agents]})


def decode_rejoin(payload, n: int) -> list[int]:
    n = _n(n)
    o = _unpack(payload, "rejoin", {"agents"})
    if not isinstance(o["agents"], list) or len(o["agents"]) > n:
        raise WireError("shape", "agents must be a list of at most n ids")
    return _int_list(o, "agents", len(o["agents"]), 0, n - 1)


@dataclass
class Privileged:
    """The full world state of one episode (B=1 rows), for expert agents only."""

    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    prev_velocity: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    pref_speed: np.ndarray
    status: np.ndarray
    last_action: np.ndarray
    step: int
    time: float

    @classmethod
    def from_world_state(cls, ws, b: int = 0) -> "Privileged":
        return cls(ws.position[b], ws.heading[b], ws.velocity[b], ws.prev_velocity[b], ws.goal[b],
                   ws.radius[b], ws.pref_speed[b], ws.status[b], ws.last_action[b], int(ws.step),
                   float(ws.time))

    def to_world_state(self):
        """A B=1 :class:`~commgen_swarm.simulator.WorldState` (arrays copied)."""
        from commgen_swarm.simulator import WorldState

        return WorldState(
            position=self.position[None].copy(), heading=self.heading[None].copy(),
            velocity=self.velocity[None].copy(), prev_velocity=self.prev_velocity[None].copy(),
            goal=self.goal[None].copy(), radius=self.radius[None].copy(),
            pref_speed=self.pref_speed[None].copy(), status=self.status[None].astype(np.int8),
            step=self.step, time=self.time, last_action=self.last_action[None].copy(),
        )


_PRIV_F8 = {"position": 2, "heading": 0, "velocity": 2, "prev_velocity": 2, "goal": 2,
            "radius": 0, "pref_speed": 0, "last_action": 2}


def _encode_priv(p: Privileged) -> dict:
    body = {k: _bin(getattr(p, k), "f8") for k in _PRIV_F8}
    body.update(status=_bin(p.status, "i1"), step=int(p.step), time=float(p.time))
    return body


def _decode_priv(o, n: int) -> Privileged:
    if not isinstance(o, dict):
        raise WireError("field", "state must be a map")
    expected = set(_PRIV_F8) | {"status", "step", "time"}
    if set(o) != expected:
        raise WireError("field", f"state fields {sorted(map(str, set(o) ^ expected))[:4]}")
    arrays = {k: _arr(o, k, "f8", (n, 2) if d else (n,)) for k, d in _PRIV_F8.items()}
    status = _arr(o, "status", "i1", (n,))
    if np.any((status < 0) | (status > 3)):
        raise WireError("field", "status outside 0..3")
    return Privileged(status=status, step=_int(o, "step", 0, MAX_TICK), time=_float(o, "time", 0.0),
                      **arrays)


@dataclass
class Obs:
    tick: int
    agent: int
    obs: np.ndarray
    active: bool
    state: Privileged | None = None
    budget: float | None = None  # seconds from publish to the world's action deadline
    deadline: float | None = None  # that deadline on the world's wall clock (time.time())
    peers: list[int] | None = None  # radio range on: the peers in range this tick
    near: list[int] | None = None  # radio range on: the peers to subscribe to (listen range)
    pose: np.ndarray | None = None  # [5] the agent's own shared-frame pose (observation.shared_pose)


def encode_obs(m: Obs) -> bytes:
    body = {"tick": int(m.tick), "agent": int(m.agent), "obs": _bin(m.obs, "f8"),
            "active": bool(m.active)}
    if m.state is not None:
        body["state"] = _encode_priv(m.state)
    if m.budget is not None:
        body["budget"] = float(m.budget)
    if m.deadline is not None:
        body["deadline"] = float(m.deadline)
    for name in ("peers", "near"):
        if getattr(m, name) is not None:
            body[name] = [int(j) for j in getattr(m, name)]
    if m.pose is not None:
        body["pose"] = _bin(m.pose, "f8")
    return _pack("obs", body)


def decode_obs(payload, n: int, key_agent: int | None = None) -> Obs:
    n = _n(n)
    o = _unpack(payload, "obs", {"tick", "agent", "obs", "active"},
                {"state", "budget", "deadline", "peers", "near", "pose"})
    agent = _int(o, "agent", 0, n - 1)
    _agent_matches(agent, key_agent)
    lists = {}
    for name in ("peers", "near"):
        if name in o:
            p = o[name]
            if not isinstance(p, list) or len(p) > n:
                raise WireError("shape", f"{name} must be a list of at most n ids")
            lists[name] = _int_list(o, name, len(p), 0, n - 1)
    return Obs(tick=_int(o, "tick", 0, MAX_TICK), agent=agent, obs=_arr(o, "obs", "f8", (OBS_DIM,)),
               active=_bool(o, "active"),
               state=_decode_priv(o["state"], n) if "state" in o else None,
               budget=_float(o, "budget", -3600.0, 3600.0) if "budget" in o else None,
               deadline=_float(o, "deadline", 0.0) if "deadline" in o else None,
               pose=_arr(o, "pose", "f8", (POSE_DIM,)) if "pose" in o else None, **lists)


@dataclass
class Act:
    tick: int
    agent: int
    action: np.ndarray
    report: "Telemetry | None" = None  # the tick's report without a plan, when nothing records


def encode_act(m: Act) -> bytes:
    body = {"tick": int(m.tick), "agent": int(m.agent), "action": _bin(m.action, "f8")}
    if m.report is not None:  # one message per agent-tick instead of two (telemetry then only for a recorder)
        r = m.report
        body["report"] = {"heard": [int(h) for h in r.heard], "late": int(r.late), "rejected": int(r.rejected),
                          "compute_ms": float(r.compute_ms), "shielded": int(r.shielded)}
    return _pack("act", body)


def decode_act(payload, n: int, key_agent: int | None = None) -> Act:
    o = _unpack(payload, "act", {"tick", "agent", "action"}, optional={"report"})
    agent = _int(o, "agent", 0, _n(n) - 1)
    _agent_matches(agent, key_agent)
    tick = _int(o, "tick", 0, MAX_TICK)
    report = _decode_report(o["report"], tick, agent, _n(n)) if "report" in o else None
    return Act(tick=tick, agent=agent, action=_arr(o, "action", "f8", (2,)), report=report)


def _decode_report(r, tick: int, agent: int, n: int) -> "Telemetry":
    """An action's report: a plan-less :class:`Telemetry` of the action's tick and agent."""
    if not isinstance(r, dict):
        raise WireError("field", "report must be a map")
    required = {"heard", "late", "rejected", "compute_ms", "shielded"}
    if set(r) != required:
        raise WireError("field", f"report: fields {sorted(map(str, r))[:6]}, expected {sorted(required)}")
    return Telemetry(tick=tick, agent=agent, plan=np.zeros((0, 2), np.float32), heard=_heard(r, n),
                     late=_int(r, "late", 0, MAX_TICK), rejected=_int(r, "rejected", 0, MAX_TICK),
                     compute_ms=_float(r, "compute_ms", 0.0), shielded=_int(r, "shielded", 0, MAX_TICK))


def _heard(o: dict, n: int) -> list[int]:
    heard = o["heard"]
    if not isinstance(heard, list) or len(heard) > n:
        raise WireError("shape", "heard must be a list of at most n ids")
    _int_list(o, "heard", len(heard), 0, n - 1)
    return heard


@dataclass
class Telemetry:
    tick: int
    agent: int
    plan: np.ndarray  # [K, 2] float32, K may be 0
    heard: list[int]
    late: int = 0
    rejected: int = 0
    compute_ms: float = 0.0
    shielded: int = 0  # commands this agent's safety filter replaced so far (commgen_swarm.shield)


def encode_telemetry(m: Telemetry) -> bytes:
    plan = np.asarray(m.plan if m.plan is not None else np.zeros((0, 2)), dtype=np.float32)
    plan = plan.reshape(-1, 2)[:MAX_PLAN]
    return _pack("telemetry", {
        "tick": int(m.tick), "agent": int(m.agent), "plan": _bin(plan, "f4"),
        "plan_len": int(plan.shape[0]), "heard": [int(h) for h in m.heard], "late": int(m.late),
        "rejected": int(m.rejected), "compute_ms": float(m.compute_ms), "shielded": int(m.shielded),
    })


def decode_telemetry(payload, n: int, key_agent: int | None = None) -> Telemetry:
    n = _n(n)
    o = _unpack(payload, "telemetry", {"tick", "agent", "plan", "plan_len", "heard", "late",
                                       "rejected", "compute_ms"}, optional={"shielded"})
    agent = _int(o, "agent", 0, n - 1)
    _agent_matches(agent, key_agent)
    k = _int(o, "plan_len", 0, MAX_PLAN)
    return Telemetry(tick=_int(o, "tick", 0, MAX_TICK), agent=agent,
                     plan=_arr(o, "plan", "f4", (k, 2)), heard=_heard(o, n),
                     late=_int(o, "late", 0, MAX_TICK), rejected=_int(o, "rejected", 0, MAX_TICK),
                     compute_ms=_float(o, "compute_ms", 0.0),
                     shielded=_int(o, "shielded", 0, MAX_TICK) if "shielded" in o else 0)


@dataclass
class Radio:
    tick: int
    sender: int
    msg: np.ndarray  # [d] float32


RADIO_MAGIC = b"CGrd"
RADIO_VERSION = 1
RADIO_DTYPES = {"f4": 0, "f2": 1}
_RADIO_CODES = {0: np.dtype("<f4"), 1: np.dtype("<f2")}
_TRAILER = struct.Struct("<QIHBB4s")  # tick, sender, d, dtype code, version, magic
RADIO_TRAILER_BYTES = _TRAILER.size  # 20
RADIO_LOST = 0xFF  # dtype code of a tombstone: the relay's loss model dropped this message
_CODE_OFFSET = 6  # the dtype code's byte, counted from the end of the payload (or datagram)


def encode_radio(m: Radio, dtype: str = "f4") -> bytes:
    """The radio payload: message numbers, zero pad, then the 20-byte trailer (module docstring).
    ``dtype`` "f2" halves the message bytes (float16: ~3 significant digits)."""
    msg = np.asarray(m.msg, dtype=np.float32).reshape(-1)
    if not 1 <= msg.shape[0] <= MAX_MESSAGE_DIM:
        raise ValueError(f"radio message length must be 1..{MAX_MESSAGE_DIM}, got {msg.shape[0]}")
    if dtype not in RADIO_DTYPES:
        raise ValueError(f"radio dtype must be one of {sorted(RADIO_DTYPES)}, got {dtype!r}")
    body = msg.astype(_RADIO_CODES[RADIO_DTYPES[dtype]]).tobytes()
    trailer = _TRAILER.pack(int(m.tick), int(m.sender), msg.shape[0], RADIO_DTYPES[dtype],
                            RADIO_VERSION, RADIO_MAGIC)
    pad = RADIO_MIN_PAYLOAD - len(body) - len(trailer)
    return body + (b"\0" * pad if pad > 0 else b"") + trailer


def radio_trailer(data) -> tuple[int, int] | None:
    """(tick, sender) from the trailer at the end of ``data`` -- a radio payload, or a whole
    Zenoh datagram carrying one (the payload is its last bytes) -- or None if there is none
    (a tombstone, :func:`mark_lost`, has none: it is never judged again)."""
    if len(data) < RADIO_TRAILER_BYTES or data[-4:] != RADIO_MAGIC:
        return None
    tick, sender, _, code, version, _ = _TRAILER.unpack_from(data, len(data) - RADIO_TRAILER_BYTES)
    if version != RADIO_VERSION or code not in _RADIO_CODES:
        return None
    return tick, sender


def is_tombstone(data) -> bool:
    """Whether ``data`` (a payload or a datagram) ends in a tombstone's trailer (:func:`mark_lost`)."""
    return (len(data) >= RADIO_TRAILER_BYTES and data[-4:] == RADIO_MAGIC
            and data[-_CODE_OFFSET] == RADIO_LOST and data[-_CODE_OFFSET + 1] == RADIO_VERSION)


def mark_lost(datagram: bytes) -> bytes | None:
    """The tombstone of a radio datagram the loss model dropped (lockstep: the receiver then
    knows the message's fate instead of waiting for it): the same datagram, its message numbers
    zeroed and its dtype code :data:`RADIO_LOST`; None if ``datagram`` carries no radio payload.
    The payload ends the datagram and is ``max(d x itemsize + 20, RADIO_MIN_PAYLOAD)`` bytes."""
    if len(datagram) < RADIO_MIN_PAYLOAD or datagram[-4:] != RADIO_MAGIC:
        return None
    _, _, d, code, version, _ = _TRAILER.unpack_from(datagram, len(datagram) - RADIO_TRAILER_BYTES)
    dt = _RADIO_CODES.get(code)
    if version != RADIO_VERSION or dt is None:
        return None
    width = d * dt.itemsize
    start = len(datagram) - max(width + RADIO_TRAILER_BYTES, RADIO_MIN_PAYLOAD)
    if start < 0:
        return None
    out = bytearray(datagram)
    out[start:start + width] = bytes(width)
    out[-_CODE_OFFSET] = RADIO_LOST
    return bytes(out)


class RadioHeader(NamedTuple):
    """A radio payload's checked trailer: its numbers are ``payload[:dim * itemsize]``."""
    tick: int
    sender: int
    dim: int
    code: int  # dtype code (see RADIO_DTYPES), or RADIO_LOST: a tombstone (no numbers)

    @property
    def lost(self) -> bool:
        return self.code == RADIO_LOST


def radio_header(payload, n: int, key_agent: int | None = None, dim: int | None = None) -> RadioHeader:
    """Check everything about a radio payload but its numbers' finiteness (see
    :func:`radio_numbers`, which checks many messages at once); raises WireError."""
    payload = _as_bytes(payload)
    size = len(payload)
    if size > LIMITS["radio"]:
        raise WireError("oversized", f"radio payload of {size} bytes > {LIMITS['radio']}")
    if size < RADIO_TRAILER_BYTES or payload[-4:] != RADIO_MAGIC:
        raise WireError("malformed", "radio: no trailer")
    tick, sender, d, code, version, _ = _TRAILER.unpack_from(payload, size - RADIO_TRAILER_BYTES)
    if version != RADIO_VERSION:
        raise WireError("version", f"radio: version {version}")
    dt = _RADIO_CODES.get(code)
    if dt is None and code != RADIO_LOST:
        raise WireError("field", f"radio: dtype code {code}")
    width = 0 if dt is None else d * dt.itemsize  # a tombstone's numbers are not read
    if not 1 <= d <= MAX_MESSAGE_DIM or width + RADIO_TRAILER_BYTES > size:
        raise WireError("shape", f"radio: {d} numbers do not fit {size} bytes")
    if dim is not None and d != dim:
        raise WireError("shape", f"msg has {d} numbers, expected {dim}")
    if tick > MAX_TICK:
        raise WireError("field", f"tick={tick} outside [0, {MAX_TICK}]")
    if sender > _n(n) - 1:
        raise WireError("agent", f"sender={sender} outside [0, {n - 1}]")
    _agent_matches(sender, key_agent)
    return RadioHeader(tick, sender, d, code)


def radio_numbers(payloads: list[bytes], dim: int, code: int) -> tuple[np.ndarray, np.ndarray]:
    """The numbers of ``k`` radio payloads whose headers (:func:`radio_header`) all said ``dim``
    and ``code``, in one step: ``(msgs [k, dim] float32, finite [k] bool)``; a row that is not
    all finite must be rejected."""
    dt = _RADIO_CODES[code]
    width = dim * dt.itemsize
    if not payloads:
        return np.zeros((0, dim), dtype=np.float32), np.zeros(0, dtype=bool)
    raw = b"".join(p[:width] for p in payloads)
    msgs = np.frombuffer(raw, dtype=dt).reshape(len(payloads), dim).astype(np.float32)
    return msgs, np.isfinite(msgs).all(axis=1)


def decode_radio(payload, n: int, key_agent: int | None = None, dim: int | None = None) -> Radio:
    """One radio payload, fully checked (numbers finite too)."""
    payload = _as_bytes(payload)
    h = radio_header(payload, n, key_agent=key_agent, dim=dim)
    if h.lost:
        raise WireError("field", "radio: a tombstone carries no message")
    msgs, finite = radio_numbers([payload], h.dim, h.code)
    if not finite[0]:
        raise WireError("nonfinite", "msg")
    return Radio(tick=h.tick, sender=h.sender, msg=msgs[0])


BUNDLE_MAGIC = b"CGbd"
_BUNDLE_LEN = struct.Struct("<H")
BUNDLE_OVERHEAD = _BUNDLE_LEN.size + len(BUNDLE_MAGIC)  # a bundle's bytes beyond its items'
BUNDLE_ITEM_OVERHEAD = _BUNDLE_LEN.size


def bundle_item(payload: bytes) -> bytes:
    """One radio payload as it sits in a bundle (its length, then its bytes): made once per
    message, joined into each of its receivers' bundles by :func:`join_bundle`."""
    if not 0 < len(payload) <= LIMITS["radio"]:
        raise ValueError(f"a bundled radio payload must be 1..{LIMITS['radio']} bytes, got {len(payload)}")
    return _BUNDLE_LEN.pack(len(payload)) + payload


def join_bundle(items: list[bytes]) -> bytes:
    """A bundle of ``items`` made by :func:`bundle_item`, in order."""
    if len(items) > 0xFFFF:
        raise ValueError(f"a bundle holds at most 65535 payloads, got {len(items)}")
    return b"".join(items) + _BUNDLE_LEN.pack(len(items)) + BUNDLE_MAGIC


def encode_bundle(payloads: list[bytes]) -> bytes:
    """Radio payloads for one receiver as one sample (see the module docstring)."""
    return join_bundle([bundle_item(p) for p in payloads])


def bundle_count(payload: bytes) -> int:
    """How many payloads a bundle says it holds (0 if it is not one): cheap, unchecked (a
    receiver's wake-up count; :func:`decode_bundle` checks)."""
    if len(payload) < BUNDLE_OVERHEAD or payload[-4:] != BUNDLE_MAGIC:
        return 0
    return _BUNDLE_LEN.unpack_from(payload, len(payload) - BUNDLE_OVERHEAD)[0]


def decode_bundle(payload, n: int) -> list[bytes]:
    """The radio payloads of a bundle, each still to be checked as any radio payload
    (:func:`radio_header`); raises WireError on a bundle that is not exactly ``k`` length-prefixed
    payloads of 1..``LIMITS['radio']`` bytes with ``k <= 2 n`` (a receiver hears each peer once
    a tick, twice when a late one rides with the next tick's)."""
    payload = _as_bytes(payload)
    size = len(payload)
    if size > 2 * _n(n) * (LIMITS["radio"] + BUNDLE_ITEM_OVERHEAD) + BUNDLE_OVERHEAD:
        raise WireError("oversized", f"radio bundle of {size} bytes for n={n}")
    if size < BUNDLE_OVERHEAD or payload[-4:] != BUNDLE_MAGIC:
        raise WireError("malformed", "radio bundle: no magic")
    (k,) = _BUNDLE_LEN.unpack_from(payload, size - BUNDLE_OVERHEAD)
    if k > 2 * n:
        raise WireError("shape", f"radio bundle of {k} payloads for n={n}")
    out, at, end = [], 0, size - BUNDLE_OVERHEAD
    for _ in range(k):
        if at + BUNDLE_ITEM_OVERHEAD > end:
            raise WireError("malformed", "radio bundle: truncated")
        (length,) = _BUNDLE_LEN.unpack_from(payload, at)
        at += BUNDLE_ITEM_OVERHEAD
        if not 0 < length <= LIMITS["radio"] or at + length > end:
            raise WireError("malformed", f"radio bundle: an item of {length} bytes does not fit")
        out.append(payload[at:at + length])
        at += length
    if at != end:
        raise WireError("malformed", f"radio bundle: {end - at} bytes after its {k} payloads")
    return out


@dataclass
class LinkStats:
    time: float
    tick: int
    agents: list[int]
    up_sent: list[int]
    up_dropped: list[int]
    down_sent: list[int]
    down_dropped: list[int]
    down_delivered: list[int]
    exempt: list[int]
    settings: dict = field(default_factory=dict)
    out_of_range: list[int] | None = None  # datagrams not delivered: sender out of radio range
    stale: list[int] | None = None  # datagrams not delivered: their tick was over when they came
    expired: list[int] | None = None  # ... their lifetime ran out (NetworkSection.lifetime_ms)


_LINK_FIELDS = ("up_sent", "up_dropped", "down_sent", "down_dropped", "down_delivered", "exempt")
_LINK_OPTIONAL = ("out_of_range", "stale", "expired")


def encode_link_stats(m: LinkStats) -> bytes:
    body = {k: [int(x) for x in getattr(m, k)] for k in _LINK_FIELDS}
    body.update(time=float(m.time), tick=int(m.tick), agents=[int(a) for a in m.agents],
                settings=dict(m.settings))
    for opt in _LINK_OPTIONAL:
        if getattr(m, opt) is not None:
            body[opt] = [int(x) for x in getattr(m, opt)]
    return _pack("link_stats", body)


def decode_link_stats(payload, n: int) -> LinkStats:
    n = _n(n)
    o = _unpack(payload, "link_stats", set(_LINK_FIELDS) | {"time", "tick", "agents", "settings"},
                set(_LINK_OPTIONAL))
    agents = o["agents"]
    if not isinstance(agents, list) or len(agents) > n:
        raise WireError("shape", "agents must be a list of at most n ids")
    k = len(_int_list(o, "agents", len(agents), 0, n - 1))
    lists = {f: _int_list(o, f, k, 0, 2**62) for f in _LINK_FIELDS}
    if not isinstance(o["settings"], dict):
        raise WireError("field", "settings must be a map")
    opt = {f: _int_list(o, f, k, 0, 2**62) for f in _LINK_OPTIONAL if f in o}
    return LinkStats(time=_float(o, "time", 0.0), tick=_int(o, "tick", -1, MAX_TICK), agents=agents,
                     settings=o["settings"], **opt, **lists)


def encode_radio_control(settings: dict) -> bytes:
    return _pack("radio_control", {"settings": dict(settings)})


def decode_radio_control(payload) -> dict:
    """The raw settings map; the relay validates it against NetworkSection."""
    o = _unpack(payload, "radio_control", {"settings"})
    s = o["settings"]
    if not isinstance(s, dict) or not all(isinstance(k, str) for k in s):
        raise WireError("field", "settings must be a map with string keys")
    for k, v in s.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise WireError("nonfinite", k)
    return s
