"""The recorder: streams one swarm run to Rerun and keeps a compact trajectory log beside it.

Two layers, so the drawing code does not depend on the transport:

* :class:`Recorder` takes already-decoded records (numpy arrays, ints, strings) and logs them to a
  Rerun recording (a ``.rrd`` file always; a spawned viewer and/or a gRPC server for a remote viewer
  on request) and to a JSON-lines trajectory log written incrementally.
* :func:`main` is the process entry point: it opens a Zenoh session with the usual flags, subscribes
  to the runtime's topics, decodes each sample with ``commgen_swarm.wire``'s validators and calls
  the :class:`Recorder` from one thread.

Scene graph (entity paths)::

    world/goals/{i}            Points2D, static, labelled with the agent's name
    world/agents/{i}           Points2D with the agent's radius (a filled disc), coloured by status,
                               and an Arrows2D for its heading; static AnyValues name/policy/radius
    world/trails/{i}           LineStrips2D, the path so far (grows every tick)
    world/plans/{i}            LineStrips2D, the agent's action plan propagated through the dynamics
    world/links                LineStrips2D, one segment sender -> receiver per message delivered this tick
    events                     TextLog (arrival INFO, collision ERROR, time-out WARN, anything else)
    metrics/delivered_fraction, metrics/agents_done, metrics/late_actions      Scalars
    metrics/compute_ms/{max,mean}   agents' decision time per tick (from their telemetry)
    metrics/radio/{sent,delivered,dropped,delivered_fraction,uplink_sent,uplink_dropped,
                  links_this_tick}                                            Scalars (relay totals)
    metrics/links/{link}       Scalars [sent, delivered, dropped] per radio link: the relay's
                               receiver link of agent i is ``{i}``, a (sender, receiver) pair ``{s}-{r}``
                               (capped, see :class:`Recorder`)

Constant styling (radii, labels, colours of trails and plans) is logged once, static; per tick each
agent costs three small log calls (disc + heading, trail, plan). Measured on the shared 2-core
machine at load ~7: 64 agents with plans and links ~32 ms per tick (p50), most of it in Rerun's
per-call cost, so the recorder keeps up with 10 Hz; the Zenoh callbacks only enqueue.

Timelines: ``step`` (sequence = tick) and ``sim_time`` (duration, seconds of simulated time).

Coordinates are the simulator's (x right, y up, headings counter-clockwise), logged unchanged.
Rerun 0.41's 2D view always draws y *down* (ViewCoordinates are ignored in 2D views,
rerun-io/rerun#1387), so the viewer shows the scene mirrored top to bottom: a counter-clockwise
turn looks clockwise there. The data, the trajectory log and every number are unaffected.

One recording, many processes: Rerun merges everything logged under the same application id *and*
recording id into one recording, whichever process or file it came from. Every process of a run
derives the same id with :func:`recording_id_for_run` (a UUID5 of the run id; the recorder's
default). A process that wants to log to Rerun itself opens
``rr.RecordingStream(APPLICATION_ID, recording_id=recording_id_for_run(run_id))`` and either saves
its own ``.rrd`` (open them together, ``rerun recording.rrd world.rrd``, or fold them into one file
with ``rerun rrd merge recording.rrd world.rrd -o run.rrd``, checked here) or streams to the same
viewer (``connect_grpc(url)``). In this runtime only the recorder talks to Rerun; the world, agents
and relay publish over Zenoh and the recorder logs for them, so one ``.rrd`` holds the whole run.

Nothing lost on Ctrl-C / SIGTERM: the trajectory log is flushed after every record; :meth:`Recorder.close`
(also registered with ``atexit``) flushes Rerun and closes the file sink, which writes the ``.rrd``
footer. :func:`install_signal_handlers` turns SIGTERM/SIGINT into a normal shutdown so that happens.
Even after SIGKILL the ``.rrd`` keeps every chunk the batcher had written, i.e. all but the last
~0.2 s (Rerun's default ``flush_tick``; readable with
``rr.chunk.RrdReader(p).stream()``; only ``.store()`` needs the footer) and the JSON-lines log keeps
every complete line (:func:`load_trajectory` skips a torn last line).
"""

from __future__ import annotations

import argparse
import atexit
import json
import logging
import math
import os
import queue
import shutil
import signal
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

log = logging.getLogger(__name__)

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


# -- the trajectory log ------------------------------------------------------------------------------
class TrajectoryLog:
    """Append-only JSON-lines log, one object per line, flushed after every line.

    Line types: ``{"type": "scene", goals, radii, names, policies}``, ``{"type": "tick", tick,
    sim_time, positions [N][2], headings [N], velocities [N][2], statuses [N]}``,
    ``{"type": "event", tick, kind, agent, text}``, ``{"type": "links", tick, delivered [[s, r], ...]}``.
    :meth:`close` also writes the ticks as a compact ``.npz`` beside it (see :func:`load_trajectory`).
    """

    def __init__(self, path: str | Path, fsync: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 -- closed in close()
        self._fsync = fsync

    def write(self, record: dict[str, Any]) -> None:
        if self._file.closed:
            return
        self._file.write(json.dumps(record, separators=(",", ":"), allow_nan=True) + "\n")
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def close(self) -> Path | None:
        """Close the log and write ``<log stem>.npz``; returns the npz path (None if no ticks)."""
        if self._file.closed:
            return None
        self._file.close()
        data = load_trajectory(self.path)
        if data["tick"].size == 0:
            return None
        npz = self.path.with_suffix(".npz")
        tmp = npz.with_name(npz.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **{k: v for k, v in data.items() if isinstance(v, np.ndarray)})
        os.replace(tmp, npz)
        return npz


def load_trajectory(path: str | Path) -> dict[str, Any]:
    """Read a trajectory log (``.jsonl``, or the ``.npz`` written at close).

    Returns arrays ``tick`` [T], ``sim_time`` [T], ``positions`` [T, N, 2], ``headings`` [T, N],
    ``velocities`` [T, N, 2], ``statuses`` [T, N] (int8), and from a ``.jsonl`` also ``goals`` [N, 2],
    ``radii`` [N], ``names`` / ``policies`` (lists), ``events`` and ``links`` (lists of dicts).
    A torn last line (the process died mid-write) is skipped.
    """
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    ticks: list[dict] = []
    out: dict[str, Any] = {"events": [], "links": []}
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            kind = rec.get("type")
            if kind == "tick":
                ticks.append(rec)
            elif kind == "scene":
                out["goals"] = np.asarray(rec["goals"], dtype=np.float64).reshape(-1, 2)
                out["radii"] = np.asarray(rec["radii"], dtype=np.float64)
                out["names"], out["policies"] = rec.get("names"), rec.get("policies")
            elif kind == "event":
                out["events"].append(rec)
            elif kind == "links":
                out["links"].append(rec)
    n = len(ticks[0]["headings"]) if ticks else 0
    ticks = [t for t in ticks if len(t["headings"]) == n]
    t_len = len(ticks)
    out["tick"] = np.array([t["tick"] for t in ticks], dtype=np.int64)
    out["sim_time"] = np.array([t["sim_time"] for t in ticks], dtype=np.float64)
    out["positions"] = np.array([t["positions"] for t in ticks], dtype=np.float64).reshape(t_len, n, 2)
    out["headings"] = np.array([t["headings"] for t in ticks], dtype=np.float64).reshape(t_len, n)
    out["velocities"] = np.array([t["velocities"] for t in ticks], dtype=np.float64).reshape(t_len, n, 2)
    out["statuses"] = np.array([t["statuses"] for t in ticks], dtype=np.int8).reshape(t_len, n)
    return out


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


# -- process plumbing --------------------------------------------------------------------------------
def install_signal_handlers(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (a second one exits at once, after the atexit flush)."""

    def handler(signum, frame):  # noqa: ARG001
        if stop.is_set():
            raise SystemExit(128 + signum)
        log.info("recorder: signal %d, shutting down", signum)
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


class RecorderNode:
    """Turns the runtime's wire messages into :class:`Recorder` calls (no Zenoh in here).

    ``handle_sample(key, payload)`` takes one sample of the keys in :class:`commgen_swarm.wire.Keys`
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
        from commgen_swarm import wire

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


# -- process entry point -----------------------------------------------------------------------------
def write_rejects(path: str | Path, counts: dict[str, int]) -> None:
    """A process's rejected-message counts (``kind:reason`` -> count) as JSON, for the launcher."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(counts, sort_keys=True))
    except OSError as err:
        log.warning("recorder: could not write %s: %s", path, err)


def build_parser() -> argparse.ArgumentParser:
    from commgen_swarm.zenoh_config import add_zenoh_args

    p = argparse.ArgumentParser(
        prog="python -m world.recorder",
        description="Record one swarm run to Rerun (.rrd) and a trajectory log. Zenoh flags as in "
        "zenoh-python's examples; Rerun's own flags are prefixed --rr-.",
    )
    p.add_argument("--run-id", required=True, help="the run's key namespace (commgen/<run-id>/...)")
    p.add_argument("--out", default=None, help="the .rrd file (default runs/<run-id>/recording.rrd)")
    p.add_argument("--trajectory", default=None,
                   help="trajectory log (default <rrd stem>.trajectory.jsonl beside the .rrd)")
    p.add_argument("--recording-id", default=None,
                   help="Rerun recording id (default derived from the run id: every process of a run shares it)")
    p.add_argument("--application-id", default=APPLICATION_ID)
    p.add_argument("--rr-view", action="store_true", help="also spawn a local Rerun viewer")
    p.add_argument("--rr-serve", action="store_true", help="also serve the recording over gRPC for a remote viewer")
    p.add_argument("--rr-port", type=int, default=9876, help="gRPC port for --rr-serve / --rr-view (default 9876)")
    p.add_argument("--rr-connect", default=None, metavar="URL",
                   help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--low-latency", action="store_true",
                   help="ask for Zenoh's low-latency transport (as the run's sensing router does)")
    p.add_argument("--linger", type=float, default=0.5,
                   help="seconds to keep recording after the world's End message (late telemetry)")
    p.add_argument("--credential", default=None, metavar="FILE",
                   help="the run's credential of the recorder (credentials/recorder.json5 in the run folder)")
    p.add_argument("--rejects", default=None, metavar="FILE",
                   help="write the rejected messages' counts (kind:reason -> count) to this JSON file at exit")
    p.add_argument("--meta-timeout", type=float, default=0.0,
                   help="exit with an error if no Meta arrives within this many seconds (0: wait forever)")
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Record until the world's End message, SIGTERM or Ctrl-C; then flush and exit 0."""
    import time

    import zenoh

    from commgen_swarm import wire
    from commgen_swarm.zenoh_config import session_config, zenoh_args_from

    args = build_parser().parse_args(argv)
    if not log.handlers:  # a forked child may inherit a configured root logger: log to stderr anyway
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    try:
        keys = wire.Keys(args.run_id)
    except ValueError as err:
        print(f"recorder: {err}", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / args.run_id / "recording.rrd")
    stop = threading.Event()
    install_signal_handlers(stop)
    samples: queue.Queue = queue.Queue()

    node_rejected = wire.RejectCounter()

    def _enqueue(sample) -> None:  # zenoh thread: copy out and hand over, nothing else
        samples.put((str(sample.key_expr), sample.payload.to_bytes()))

    enqueue = node_rejected.guard("sample", _enqueue)

    def on_reply(reply) -> None:
        ok = reply.ok
        if ok is not None:
            enqueue(ok)

    recorder = Recorder(
        out, application_id=args.application_id,
        recording_id=args.recording_id or recording_id_for_run(args.run_id),
        spawn_viewer=args.rr_view, serve_grpc=args.rr_serve, grpc_port=args.rr_port,
        connect_url=args.rr_connect, trajectory_path=args.trajectory,
    )
    node = RecorderNode(recorder, keys)
    credential = None
    if args.credential:
        from commgen_swarm.security import load_credential

        try:
            credential = load_credential(Path(args.credential).parent, Path(args.credential).stem)
        except ValueError as err:
            print(f"recorder: --credential: {err}", file=sys.stderr)
            return 2
    conf = session_config(**zenoh_args_from(args), low_latency=args.low_latency, credential=credential)
    t_start = time.monotonic()
    end_seen_at = None
    try:
        with zenoh.open(conf) as session:
            subs = [session.declare_subscriber(k, enqueue) for k in
                    (keys.meta, keys.state, keys.events, keys.outcome, keys.end, keys.telemetry_all,
                     keys.radio_stats)]
            session.get(keys.meta, on_reply)
            token = session.liveliness().declare_token(keys.alive("recorder", 0))
            log.info("recorder: run %s to %s (recording id %s)", args.run_id, out, recorder.recording_id)
            while not stop.is_set():
                try:
                    key, payload = samples.get(timeout=0.1)
                except queue.Empty:
                    key = None
                if key is not None:
                    try:
                        node.handle_sample(key, payload)
                    except Exception as err:  # a bug here must not lose the recording
                        node.rejected.add(node.kind_of(key) or "unknown", wire.WireError("internal", type(err).__name__))
                        log.exception("recorder: could not record a sample on %s", key)
                now = time.monotonic()
                if node.ended is not None and end_seen_at is None:
                    end_seen_at = now
                if end_seen_at is not None and now - end_seen_at >= args.linger and samples.empty():
                    break
                if args.meta_timeout > 0 and node.meta is None and now - t_start > args.meta_timeout:
                    log.error("no Meta from the world within %.1f s", args.meta_timeout)
                    return 1
            token.undeclare()
            for s in subs:
                s.undeclare()
        while not samples.empty():  # what arrived before the session closed
            node.handle_sample(*samples.get_nowait())
    finally:
        try:
            node.close()
        finally:
            recorder.close()
        rejected = {**node.rejected.as_dict(), **node_rejected.as_dict()}
        if rejected:
            log.info("recorder: rejected messages %s", rejected)
        if args.rejects:
            write_rejects(args.rejects, rejected)
        log.info("recorder: recorded %s", node.counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
