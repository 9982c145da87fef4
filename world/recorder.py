"""The recorder: streams one swarm run to Rerun and keeps a compact trajectory log beside it.

Four modules, so the drawing code does not depend on the transport:

* :mod:`.rerun_sink` -- :class:`Recorder` takes already-decoded records (numpy arrays, ints,
  strings) and logs them to a Rerun recording (a ``.rrd`` file always; a spawned viewer and/or a
  gRPC server for a remote viewer on request) and to the trajectory log;
* :mod:`.trajectory_log` -- the JSON-lines trajectory log, written incrementally, and its reader;
* :mod:`.recorder_node` -- :class:`RecorderNode` decodes each sample with ``commgen_swarm.runtime.wire``'s
  validators and calls the :class:`Recorder`;
* this module -- the process entry point :func:`main` (``python -m commgen_swarm.world.recorder``):
  it opens a Zenoh session with the usual flags, subscribes to the runtime's topics and feeds the
  node from one thread; the names above are re-exported here.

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
import json
import logging
import queue
import signal
import sys
import threading
from pathlib import Path


from commgen_swarm.world.recorder_node import RecorderNode
from commgen_swarm.world.rerun_sink import (
    APPLICATION_ID, STATUS_COLORS, Recorder, agent_color, default_blueprint, propagate_plan, recording_id_for_run,
)
from commgen_swarm.world.trajectory_log import TrajectoryLog, load_trajectory

__all__ = [
    "APPLICATION_ID", "STATUS_COLORS", "Recorder", "RecorderNode", "TrajectoryLog", "agent_color", "build_parser",
    "default_blueprint", "install_signal_handlers", "load_trajectory", "main", "propagate_plan",
    "recording_id_for_run", "write_rejects",
]

log = logging.getLogger("commgen_swarm.world.recorder")  # one logger for the recorder process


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


# -- process entry point -----------------------------------------------------------------------------
def write_rejects(path: str | Path, counts: dict[str, int]) -> None:
    """A process's rejected-message counts (``kind:reason`` -> count) as JSON, for the launcher."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(counts, sort_keys=True))
    except OSError as err:
        log.warning("recorder: could not write %s: %s", path, err)


def build_parser() -> argparse.ArgumentParser:
    from commgen_swarm.runtime.zenoh_config import add_zenoh_args

    p = argparse.ArgumentParser(
        prog="python -m commgen_swarm.world.recorder",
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

    from commgen_swarm.runtime import wire
    from commgen_swarm.runtime.zenoh_config import session_config, zenoh_args_from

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
        from commgen_swarm.runtime.security import load_credential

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
