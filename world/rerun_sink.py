"""The recorder's Rerun sink: :class:`Recorder` logs already-decoded records (NumPy arrays, ints,
strings) of one run to a Rerun recording (a ``.rrd`` file always; a spawned viewer and/or a gRPC
server on request) and to the trajectory log; the scene's colours, the default blueprint and the
plans drawn through the dynamics. The scene graph and timing are described in
:mod:`commgen_swarm.world.recorder`.
"""

from __future__ import annotations

import atexit
import json
import logging
import math
import shutil
import sys
import threading
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from commgen_swarm.agent_model import unicycle_step, wrap_angle
from commgen_swarm.simulator import ACTIVE, ARRIVED, COLLIDED, STATUS_NAMES, TIMED_OUT
from commgen_swarm.world.trajectory_log import TrajectoryLog

log = logging.getLogger("commgen_swarm.world.recorder")  # one logger for the recorder process

APPLICATION_ID = "commgen-swarm"

# -- colours ---------------------------------------------------------------------------------------
# One hue per agent (so disc, goal, trail and plan of an agent match), status overrides the disc.
_PALETTE = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [148, 103, 189], [140, 86, 75],
        [227, 119, 194], [23, 190, 207], [188, 189, 34], [174, 199, 232], [255, 187, 120],
        [152, 223, 138], [197, 176, 213], [196, 156, 148], [247, 182, 210], [158, 218, 229],
        [219, 219, 141],
    ],
    dtype=np.uint8,
)
STATUS_COLORS = {
    ARRIVED: (46, 204, 64, 255),     # green
    COLLIDED: (230, 30, 30, 255),    # red
    TIMED_OUT: (128, 128, 128, 255),  # grey
}
_EVENT_LEVEL = {
    "arrival": rr.TextLogLevel.INFO,
    "collision": rr.TextLogLevel.ERROR,
    "timeout": rr.TextLogLevel.WARN,
    "late_action": rr.TextLogLevel.WARN,
    "agent_lost": rr.TextLogLevel.ERROR,
}
_STATUS_EVENT = {ARRIVED: "arrival", COLLIDED: "collision", TIMED_OUT: "timeout"}
_EVENT_ALIASES = {"arrived": "arrival", "collided": "collision", "timed_out": "timeout"}


def agent_color(i: int, alpha: int = 255) -> tuple[int, int, int, int]:
    r, g, b = (int(c) for c in _PALETTE[i % len(_PALETTE)])
    return (r, g, b, alpha)


def recording_id_for_run(run_id: str) -> str:
    """The Rerun recording id every process of run ``run_id`` shares (deterministic UUID5)."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"commgen-swarm/run/{run_id}"))


# -- the planned trajectory --------------------------------------------------------------------------
def propagate_plan(
    position: Sequence[float], heading: float, plan: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Roll an action plan out through the unicycle dynamics (paper Eq. 1, turn then move).

    For k = 0..K-1 with ``plan[k] = [v_k, dtheta_k]``::

        theta_{k+1} = wrap(theta_k + dtheta_k)
        p_{k+1}     = p_k + v_k [cos theta_{k+1}, sin theta_{k+1}] dt

    position: [2]; heading: rad; plan: [K, 2] (speed m/s, heading change rad); dt: s.
    Returns (points [K+1, 2] starting at ``position``, headings [K+1]).
    The plan is drawn as commanded: the simulator's limits are not applied here (a plan outside
    them is worth seeing as such); non-finite entries become "stop, keep heading".
    """
    plan = np.asarray(plan, dtype=np.float64).reshape(-1, 2)
    plan = np.where(np.isfinite(plan), plan, 0.0)
    points = [np.asarray(position, dtype=np.float64).reshape(2)]
    headings = [float(wrap_angle(float(heading)))]
    for speed, turn in plan:
        p, th, _ = unicycle_step(points[-1], headings[-1], speed, turn, float(dt))
        points.append(p)
        headings.append(float(th))
    return np.stack(points), np.array(headings)


# -- the default blueprint ---------------------------------------------------------------------------
def default_blueprint() -> rrb.Blueprint:
    """2D swarm view on the left; fractions, counts, radio counters and the event log on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/world", name="swarm"),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    origin="/metrics",
                    contents=["+ /metrics/delivered_fraction", "+ /metrics/radio/delivered_fraction"],
                    name="delivered fraction",
                ),
                rrb.TimeSeriesView(
                    origin="/metrics",
                    contents=["+ /metrics/agents_done", "+ /metrics/late_actions",
                              "+ /metrics/shield_interventions"],
                    name="agents done / late actions / filter interventions",
                ),
                rrb.TimeSeriesView(
                    origin="/metrics/radio",
                    contents=["+ $origin/**", "- /metrics/radio/delivered_fraction"],
                    name="radio counters",
                ),
                rrb.TimeSeriesView(origin="/metrics/compute_ms", name="agent decision time (ms)"),
                rrb.TextLogView(origin="/events", name="events"),
                row_shares=[1, 1, 1, 1, 1.5],
            ),
            column_shares=[2, 1],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


# -- the recorder ------------------------------------------------------------------------------------
def _as_array(name: str, value: Any, shape: tuple[int | None, ...], dtype=np.float64) -> np.ndarray:
    arr = np.array(value, dtype=dtype)  # a copy: callers may reuse their buffers
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise ValueError(f"{name} must have shape [{want}], got {list(arr.shape)}")
    return arr


def _link_label(link: Any) -> str:
    if isinstance(link, str):
        return link
    if isinstance(link, (tuple, list)):
        s, r = (int(x) for x in link)
        return f"{s}-{r}"
    return str(int(link))


def _link_counts(name: str, value: Any, links: Sequence[Any] | None = None) -> dict[str, float]:
    """Per-link counters as ``{label: count}``. value: a ``{link: count}`` mapping (link an agent
    radio link id, a (sender, receiver) pair or a label), a sequence [L] (links named by ``links``,
    default 0..L-1) or an [N, N] array indexed [sender, receiver] (the diagonal is skipped)."""
    if isinstance(value, Mapping):
        return {_link_label(k): float(v) for k, v in value.items()}
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1:
        names = list(links) if links is not None else list(range(arr.shape[0]))
        if len(names) != arr.shape[0]:
            raise ValueError(f"{name} has {arr.shape[0]} links but {len(names)} link names")
        return {_link_label(k): float(v) for k, v in zip(names, arr)}
    if arr.ndim == 2 and arr.shape[0] == arr.shape[1]:
        n = arr.shape[0]
        return {f"{s}-{r}": float(arr[s, r]) for s in range(n) for r in range(n) if s != r}
    raise ValueError(f"{name} must be a {{link: count}} mapping, [L] or [N, N]; got shape {arr.shape}")


class Recorder:
    """Logs one run to Rerun and to a trajectory log. All methods are thread-safe.

    rrd_path: the ``.rrd`` file (always written). The trajectory log goes to
    ``trajectory_path`` (default ``<rrd stem>.trajectory.jsonl`` beside it; ``.npz`` at close).
    spawn_viewer: also stream to a freshly spawned local viewer. serve_grpc: also serve the
    recording over gRPC on ``grpc_port`` (connect a remote viewer with
    ``rerun rerun+http://HOST:PORT/proxy``); connect_url: also stream to an existing viewer/server.
    trail_max_points: a trail longer than this is drawn decimated (first and last points kept) so
    the per-tick cost stays bounded; the trajectory log keeps every point.
    max_link_series: per-link counter series are logged only while there are at most this many
    links (64 agents have 4032); the totals are always logged.
    derive_events: log arrival/collision/time-out events from status changes in :meth:`log_tick`;
    an explicit :meth:`log_event` of the same kind for the same agent is then not logged twice.
    """

    def __init__(
        self,
        rrd_path: str | Path,
        application_id: str = APPLICATION_ID,
        recording_id: str | None = None,
        spawn_viewer: bool = False,
        serve_grpc: bool = False,
        *,
        grpc_port: int = 9876,
        connect_url: str | None = None,
        trajectory_path: str | Path | None = None,
        trail_max_points: int = 1000,
        max_link_series: int = 256,
        derive_events: bool = True,
        fsync: bool = False,
    ) -> None:
        self.rrd_path = Path(rrd_path)
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.recording_id = recording_id or str(uuid.uuid4())
        self.application_id = application_id
        self._lock = threading.RLock()
        self._closed = False
        self.rec = rr.RecordingStream(application_id, recording_id=self.recording_id)
        sinks: list[Any] = [rr.FileSink(str(self.rrd_path))]
        self.grpc_url: str | None = None
        if spawn_viewer:
            viewer_port = grpc_port + 1 if serve_grpc else grpc_port
            exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
            rr.spawn(port=viewer_port, connect=False, executable_path=exe)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{viewer_port}/proxy"))
        if serve_grpc:
            sinks.append(rr.GrpcServerSink(port=grpc_port))
            self.grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        if connect_url:
            sinks.append(rr.GrpcSink(connect_url))
        self.rec.set_sinks(*sinks, default_blueprint=default_blueprint())
        self.traj = TrajectoryLog(
            trajectory_path or self.rrd_path.with_name(self.rrd_path.stem + ".trajectory.jsonl"), fsync=fsync
        )
        self.trail_max_points = int(trail_max_points)
        self.max_link_series = int(max_link_series)
        self.derive_events = derive_events
        self.num_agents: int | None = None
        self.names: list[str] = []
        self.radii: np.ndarray | None = None
        self._positions: np.ndarray | None = None
        self._statuses: np.ndarray | None = None
        self._trails: list[list[tuple[float, float]]] = []
        self._tick_time: dict[int, float] = {}
        self._dt: float | None = None
        self._announced: set[tuple[int, str]] = set()
        self._series_styled: set[str] = set()
        self._styled_agents: set[int] = set()
        atexit.register(self.close)

    # ---- time ----
    def _set_time(self, tick: int, sim_time: float | None = None) -> None:
        tick = int(tick)
        if sim_time is None:
            sim_time = self._tick_time.get(tick)
        if sim_time is None and self._dt is not None:
            sim_time = tick * self._dt
        self.rec.set_time("step", sequence=tick)
        if sim_time is not None:
            self.rec.set_time("sim_time", duration=float(sim_time))

    def _style_series(self, path: str, names: str | list[str], color=None) -> None:
        if path in self._series_styled:
            return
        self._series_styled.add(path)
        self.rec.log(path, rr.SeriesLines(names=names, colors=color), static=True)

    def _name(self, i: int) -> str:
        return self.names[i] if 0 <= i < len(self.names) else str(i)

    # ---- scene ----
    def log_static_scene(
        self,
        goals: np.ndarray,
        radii: np.ndarray,
        names: Sequence[str] | None = None,
        policies: Sequence[str] | None = None,
        dt: float | None = None,
    ) -> None:
        """Goals [N, 2] (static), radii [N], optional names/policies [N] and the world's dt (s)."""
        with self._lock:
            goals = _as_array("goals", goals, (None, 2))
            n = goals.shape[0]
            radii = _as_array("radii", radii, (n,))
            names = [str(x) for x in names] if names is not None else [str(i) for i in range(n)]
            if len(names) != n or (policies is not None and len(policies) != n):
                raise ValueError(f"names and policies must have {n} entries")
            self.num_agents, self.names, self.radii = n, names, radii
            self._trails = [[] for _ in range(n)]
            if dt is not None:
                self._dt = float(dt)
            for i in range(n):
                self.rec.log(
                    f"world/goals/{i}",
                    rr.Points2D(goals[i : i + 1], radii=[0.08], colors=[agent_color(i)],
                                labels=[f"goal {names[i]}"], show_labels=False),
                    static=True,
                )
                info = {"name": names[i], "radius": float(radii[i])}
                if policies is not None:
                    info["policy"] = str(policies[i])
                self.rec.log(f"world/agents/{i}", rr.AnyValues(**info), static=True)
            self.traj.write({
                "type": "scene", "goals": goals.tolist(), "radii": radii.tolist(), "names": names,
                "policies": [str(p) for p in policies] if policies is not None else None, "dt": self._dt,
            })

    # ---- per tick ----
    def log_tick(
        self,
        tick: int,
        sim_time: float,
        positions: np.ndarray,
        headings: np.ndarray,
        velocities: np.ndarray,
        radii: np.ndarray | None,
        statuses: np.ndarray,
    ) -> None:
        """Global state after tick ``tick``: positions [N, 2], headings [N] (rad), velocities [N, 2],
        radii [N] (None: those of the scene), statuses [N] (0 active, 1 arrived, 2 collided, 3 timed out)."""
        with self._lock:
            positions = _as_array("positions", positions, (None, 2))
            n = positions.shape[0]
            headings = _as_array("headings", headings, (n,))
            velocities = _as_array("velocities", velocities, (n, 2))
            statuses = _as_array("statuses", statuses, (n,), dtype=np.int64)
            if radii is None:
                if self.radii is None or len(self.radii) != n:
                    raise ValueError("radii not given and no scene with that many agents was logged")
                radii = self.radii
            radii = _as_array("radii", radii, (n,))
            if self.num_agents is None:
                self.num_agents, self.radii = n, radii
            if len(self._trails) != n:
                self._trails = [[] for _ in range(n)]
            if tick > 0 and sim_time > 0 and self._dt is None:
                self._dt = float(sim_time) / int(tick)
            self._tick_time[int(tick)] = float(sim_time)
            if len(self._tick_time) > 4096:  # only recent ticks are looked up (plans, links)
                for old in sorted(self._tick_time)[:2048]:
                    del self._tick_time[old]
            self._set_time(tick, sim_time)
            previous = self._statuses
            self._positions, self._statuses = positions, statuses

            direction = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
            for i in range(n):
                status = int(statuses[i])
                agent = f"world/agents/{i}"
                if i not in self._styled_agents:
                    # constant per agent: logged once, static, so each tick logs only what moves
                    self._styled_agents.add(i)
                    self.rec.log(agent, rr.Points2D.from_fields(radii=[radii[i]], labels=[self._name(i)]),
                                 rr.Arrows2D.from_fields(colors=[(20, 20, 20, 255)], radii=[0.02]), static=True)
                    self.rec.log(f"world/trails/{i}",
                                 rr.LineStrips2D.from_fields(colors=[agent_color(i, 160)], radii=[0.02]),
                                 static=True)
                new_status = previous is None or len(previous) != n or int(previous[i]) != status
                color = [STATUS_COLORS.get(status, agent_color(i))] if new_status else None  # on change only
                # disc and heading arrow in one call: Rerun's per-call cost dominates at 64 agents
                self.rec.log(agent, rr.Points2D.from_fields(positions=positions[i : i + 1], colors=color),
                             rr.Arrows2D.from_fields(origins=positions[i : i + 1],
                                                     vectors=direction[i : i + 1] * 1.5 * radii[i]))
                trail = self._trails[i]
                p = (float(positions[i, 0]), float(positions[i, 1]))
                if not trail or trail[-1] != p:
                    trail.append(p)
                    self.rec.log(f"world/trails/{i}", rr.LineStrips2D.from_fields(strips=self._decimate(trail)[None]))
                if self.derive_events and previous is not None and len(previous) == n:
                    if int(previous[i]) == ACTIVE and status in _STATUS_EVENT:
                        self._event(tick, _STATUS_EVENT[status], i,
                                    f"agent {self._name(i)} {STATUS_NAMES[status]} at t={sim_time:.2f}s")
            self.traj.write({
                "type": "tick", "tick": int(tick), "sim_time": float(sim_time),
                "positions": positions.tolist(), "headings": headings.tolist(),
                "velocities": velocities.tolist(), "statuses": statuses.tolist(),
            })

    def _decimate(self, trail: list[tuple[float, float]]) -> np.ndarray:
        pts = np.asarray(trail)
        if len(pts) <= self.trail_max_points:
            return pts
        idx = np.unique(np.linspace(0, len(pts) - 1, self.trail_max_points).round().astype(int))
        return pts[idx]

    def log_plan(
        self, tick: int, agent: int, plan: np.ndarray, position: Sequence[float], heading: float, dt: float
    ) -> np.ndarray:
        """Agent ``agent``'s plan at tick ``tick``: plan [K, 2] of [speed, heading change], from
        ``position`` [2] and ``heading`` (rad) with step ``dt`` (s). Returns the drawn points [K+1, 2]."""
        with self._lock:
            plan = _as_array("plan", plan, (None, 2))
            points, _ = propagate_plan(position, heading, plan, dt)
            if self._dt is None:
                self._dt = float(dt)
            self._set_time(tick)
            path = f"world/plans/{int(agent)}"
            if path not in self._series_styled:
                self._series_styled.add(path)
                self.rec.log(path, rr.LineStrips2D.from_fields(colors=[agent_color(int(agent), 220)],
                                                               radii=[0.03]), static=True)
            self.rec.log(path, rr.LineStrips2D.from_fields(strips=points[None]))  # [1, K+1, 2]: fast path
            return points

    def log_links(
        self, tick: int, delivered: Iterable[tuple[int, int]], positions: np.ndarray | None = None
    ) -> None:
        """Radio messages delivered at tick ``tick``: (sender, receiver) pairs, drawn between
        ``positions`` [N, 2] (default: the latest :meth:`log_tick`'s); unknown agents are skipped."""
        with self._lock:
            pairs = [(int(s), int(r)) for s, r in delivered]
            self._set_time(tick)
            strips = np.zeros((0, 2, 2))
            colors = None
            where = self._positions if positions is None else _as_array("positions", positions, (None, 2))
            if where is not None and pairs:
                n = len(where)
                idx = np.array([(s, r) for s, r in pairs if 0 <= s < n and 0 <= r < n and s != r],
                               dtype=np.int64).reshape(-1, 2)
                # one [L, 2, 2] array: ~30x faster than a list of strips at 64 agents (4032 links)
                strips = where[idx]
                colors = _PALETTE[idx[:, 0] % len(_PALETTE)]
                colors = np.concatenate([colors, np.full((len(idx), 1), 110, np.uint8)], axis=1)
            self.rec.log("world/links", rr.LineStrips2D(strips, colors=colors, radii=[0.015]))
            self._style_series("metrics/radio/links_this_tick", "messages delivered this tick")
            self.rec.log("metrics/radio/links_this_tick", rr.Scalars([float(len(pairs))]))
            self.traj.write({"type": "links", "tick": int(tick), "delivered": [list(p) for p in pairs]})

    def log_link_counters(
        self,
        tick: int,
        sent: Mapping | Sequence[float] | np.ndarray,
        delivered: Mapping | Sequence[float] | np.ndarray,
        dropped: Mapping | Sequence[float] | np.ndarray,
        links: Sequence[Any] | None = None,
        extra: Mapping[str, float] | None = None,
    ) -> float | None:
        """Radio counters, cumulative as the relay reports them. Each of sent/delivered/dropped is
        a ``{link: count}`` mapping, a sequence [L] named by ``links`` (the relay's per-agent
        receiver links: link i *is* agent i), or an [N, N] array [sender, receiver].

        Logs the totals ``metrics/radio/{sent,delivered,dropped}``, per-link series
        ``metrics/links/{link}`` = [sent, delivered, dropped] (while there are at most
        ``max_link_series`` links), ``extra`` totals as ``metrics/radio/{name}``, and
        ``metrics/radio/delivered_fraction = delivered / (delivered + dropped)`` (messages still in
        flight are in neither). Returns that fraction (None before any message was decided)."""
        with self._lock:
            sent_d = _link_counts("sent", sent, links)
            dlv_d = _link_counts("delivered", delivered, links)
            drp_d = _link_counts("dropped", dropped, links)
            self._set_time(tick)
            totals = {"sent": sum(sent_d.values()), "delivered": sum(dlv_d.values()),
                      "dropped": sum(drp_d.values())}
            totals.update({str(k): float(v) for k, v in (extra or {}).items()})
            for key, value in totals.items():
                self._style_series(f"metrics/radio/{key}", key.replace("_", " "))
                self.rec.log(f"metrics/radio/{key}", rr.Scalars([value]))
            decided = totals["delivered"] + totals["dropped"]
            fraction = totals["delivered"] / decided if decided > 0 else None
            if fraction is not None:
                self._style_series("metrics/radio/delivered_fraction", "relay delivered fraction")
                self.rec.log("metrics/radio/delivered_fraction", rr.Scalars([fraction]))
            labels = sorted(set(sent_d) | set(dlv_d) | set(drp_d))
            if len(labels) <= self.max_link_series:
                for label in labels:
                    path = f"metrics/links/{label}"
                    self._style_series(path, ["sent", "delivered", "dropped"])
                    self.rec.log(path, rr.Scalars([sent_d.get(label, 0.0), dlv_d.get(label, 0.0),
                                                   drp_d.get(label, 0.0)]))
            return fraction

    def log_outcome(self, tick: int, outcome: Mapping[str, Any], text: str | None = None) -> None:
        """The run's outcome (any JSON-able mapping): an ``events`` line and a trajectory-log record."""
        with self._lock:
            self._set_time(tick)
            self.rec.log("events", rr.TextLog(f"[outcome] {text or json.dumps(outcome, default=str)}",
                                              level=rr.TextLogLevel.INFO))
            self.traj.write({"type": "outcome", "tick": int(tick), **json.loads(json.dumps(outcome, default=str))})

    def log_event(self, tick: int, kind: str, agent: int | None, text: str) -> None:
        """A discrete event (``arrival``, ``collision``, ``timeout`` or anything else) to ``events``."""
        with self._lock:
            self._event(tick, kind, agent, text)

    def _event(self, tick: int, kind: str, agent: int | None, text: str) -> None:
        kind = _EVENT_ALIASES.get(kind, kind)
        if agent is not None and kind in _STATUS_EVENT.values():
            if (int(agent), kind) in self._announced:
                return
            self._announced.add((int(agent), kind))
        self._set_time(tick)
        level = _EVENT_LEVEL.get(kind, rr.TextLogLevel.INFO)
        self.rec.log("events", rr.TextLog(f"[{kind}] {text}", level=level))
        self.traj.write({"type": "event", "tick": int(tick), "kind": kind,
                         "agent": None if agent is None else int(agent), "text": text})

    def log_scalars(
        self,
        tick: int,
        delivered_fraction: float | None = None,
        agents_done: float | None = None,
        late_actions: float | None = None,
    ) -> None:
        """Swarm-level scalars at ``tick`` (any left None is not logged)."""
        with self._lock:
            self._set_time(tick)
            for key, value in (("delivered_fraction", delivered_fraction), ("agents_done", agents_done),
                               ("late_actions", late_actions)):
                if value is None or not math.isfinite(float(value)):
                    continue
                self._style_series(f"metrics/{key}", key.replace("_", " "))
                self.rec.log(f"metrics/{key}", rr.Scalars([float(value)]))

    def log_metric(self, tick: int, name: str, value: float) -> None:
        """Any other scalar, at ``metrics/{name}`` (e.g. ``compute_ms/max``); non-finite is skipped."""
        with self._lock:
            if value is None or not math.isfinite(float(value)):
                return
            self._set_time(tick)
            path = f"metrics/{name.strip('/')}"
            self._style_series(path, name.replace("_", " "))
            self.rec.log(path, rr.Scalars([float(value)]))

    def flush(self, timeout_sec: float = 3.0) -> None:
        """Flush Rerun's sinks (the file sink in ~ms; a viewer that went away may take the timeout)."""
        with self._lock:
            if not self._closed:
                self._flush_rerun(timeout_sec)

    def _flush_rerun(self, timeout_sec: float) -> None:
        try:
            self.rec.flush(timeout_sec=timeout_sec)
        except RuntimeError as err:  # e.g. an unreachable viewer (gRPC sink); the file is fine
            log.warning("recorder: Rerun flush: %s", err)

    def close(self) -> None:
        """Flush everything, close the file sink (writes the .rrd footer) and the trajectory log.
        Idempotent; also runs at interpreter exit. Bounded in time even if a viewer is gone."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self.traj.close()
            except Exception:  # the .jsonl is complete anyway; never let the .npz block the .rrd
                log.exception("recorder: could not write the trajectory .npz")
            finally:
                self._flush_rerun(3.0)
                self.rec.disconnect()
                atexit.unregister(self.close)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


