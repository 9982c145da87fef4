"""The recorder: planned-trajectory propagation, what the .rrd holds, the trajectory log, the wire
adapter, and that SIGTERM (and even SIGKILL) leaves readable files."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import rerun as rr

from commgen_swarm.runtime import wire
from commgen_swarm.simulator import ARRIVED, COLLIDED, Cases, SimConfig, Simulator
from commgen_swarm.world.recorder import (
    Recorder,
    RecorderNode,
    load_trajectory,
    propagate_plan,
    recording_id_for_run,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _rerun_config(tmp_path, monkeypatch):
    # Rerun writes analytics settings under $XDG_CONFIG_HOME on first use
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def summary_lines(path: Path) -> list[tuple[str, bool, list[str], list[str]]]:
    """(entity, static, timelines, columns) per chunk of the first recording in ``path``."""
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        text = rr.chunk.RrdReader(path).store().summary()
    for line in text.splitlines():
        m = re.match(r"(\S+)\s+rows=\d+\s+static=(\w+)\s+timelines=\[(.*?)\]\s+cols=\[(.*)\]", line)
        assert m, line
        split = lambda s: [x.strip().strip("'") for x in s.split(",") if x.strip()]  # noqa: E731
        out.append((m[1], m[2] == "True", split(m[3]), split(m[4])))
    return out


def rows_of(path: Path, entity: str, column: str) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        text = rr.chunk.RrdReader(path).store().summary()
    total = 0
    for line in text.splitlines():
        if line.split()[0] == entity and f"'{column}'" in line and "static=False" in line:
            total += int(re.search(r"rows=(\d+)", line)[1])
    return total


# ------------------------------------------------------------------------------- plan propagation
def test_propagate_plan_hand_computed():
    plan = np.array([[1.0, math.pi / 2], [2.0, -math.pi / 2], [0.0, math.pi]])
    points, headings = propagate_plan([0.0, 0.0], 0.0, plan, dt=0.5)
    # turn then move: (0,0) -> up 0.5 -> right 1.0 -> turn in place
    np.testing.assert_allclose(points, [[0, 0], [0, 0.5], [1.0, 0.5], [1.0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(headings, [0, math.pi / 2, 0, -math.pi], atol=1e-12)


def test_propagate_plan_matches_the_simulator():
    """The drawn plan is what the one simulator core would do with the same commands."""
    rng = np.random.default_rng(0)
    k = 12
    plan = np.stack([rng.uniform(0.2, 1.0, k), rng.uniform(-0.5, 0.5, k)], axis=-1)
    start, heading = np.array([1.0, -2.0]), 0.3
    cases = Cases(start=start[None], goal=np.array([[100.0, 100.0]]), radius=np.array([0.3]),
                  pref_speed=np.array([1.0]), heading=np.array([heading]))
    sim = Simulator(cases, SimConfig(dt=0.1))
    path = [sim.state.position[0, 0].copy()]
    for a in plan:
        sim.step(a[None, None])
        path.append(sim.state.position[0, 0].copy())
    points, _ = propagate_plan(start, heading, plan, dt=0.1)
    np.testing.assert_allclose(points, np.array(path), atol=1e-9)


# ------------------------------------------------------------------------------- a fake run
def fake_run(rec: Recorder, n: int = 4, ticks: int = 20) -> dict:
    goals = np.array([[4.0, 0.0], [-4.0, 0.0], [0.0, 4.0], [0.0, -4.0]])[:n]
    radii = np.full(n, 0.3)
    rec.log_static_scene(goals, radii, names=[f"a{i}" for i in range(n)], policies=["cadrl"] * n, dt=0.1)
    pos = -goals.copy()
    head = np.arctan2(goals[:, 1] - pos[:, 1], goals[:, 0] - pos[:, 0])
    status = np.zeros(n, dtype=np.int8)
    sent = np.zeros(n)
    for t in range(ticks):
        vel = np.stack([np.cos(head), np.sin(head)], axis=-1) * 0.5
        pos = pos + vel * 0.1
        if t == 12:
            status[0] = ARRIVED
        if t == 15:
            status[1] = COLLIDED
        rec.log_tick(t, t * 0.1, pos, head, vel, radii, status)
        for i in range(n):
            rec.log_plan(t, i, np.tile([0.5, 0.05], (8, 1)), pos[i], head[i], 0.1)
        rec.log_links(t, [(0, 1), (1, 0), (2, 3)] if t % 2 else [])
        sent += 3
        rec.log_link_counters(t, sent=sent, delivered=sent * 0.5, dropped=sent * 0.5)
        rec.log_scalars(t, delivered_fraction=0.5, agents_done=int(np.count_nonzero(status)), late_actions=0)
    rec.log_event(15, "collision", 1, "explicit duplicate of the derived event")
    rec.log_event(16, "late_action", 2, "agent 2 late")
    return {"goals": goals, "radii": radii, "last_pos": pos}


def test_recording_reads_back_with_expected_entities(tmp_path):
    rrd = tmp_path / "run.rrd"
    rec = Recorder(rrd, recording_id=recording_id_for_run("t1"))
    info = fake_run(rec, n=4, ticks=20)
    rec.close()
    rec.close()  # idempotent

    reader = rr.chunk.RrdReader(rrd)
    (entry,) = reader.recordings()
    assert entry.application_id == "commgen-swarm"
    assert entry.recording_id == recording_id_for_run("t1")
    assert reader.blueprints(), "the default blueprint travels with the recording"

    chunks = summary_lines(rrd)
    entities = {c[0] for c in chunks}
    expected = {"/events", "/world/links", "/metrics/delivered_fraction", "/metrics/agents_done",
                "/metrics/late_actions", "/metrics/radio/delivered_fraction", "/metrics/radio/sent",
                "/metrics/links/0"}
    for i in range(4):
        expected |= {f"/world/agents/{i}", f"/world/goals/{i}",
                     f"/world/trails/{i}", f"/world/plans/{i}"}
    assert expected <= entities, expected - entities
    for entity, static, timelines, cols in chunks:
        if entity.startswith("/world/goals/"):
            assert static and "Points2D:positions" in cols
        if entity.startswith("/world/agents/") and not static:  # disc and heading arrow
            assert {"Points2D:positions", "Arrows2D:origins", "Arrows2D:vectors"} <= set(cols), cols
        if entity.startswith("/world/agents/") and static and "Points2D:radii" in cols:
            assert "Points2D:labels" in cols
        if not static and not entity.startswith("/__"):
            assert {"step", "sim_time"} <= set(timelines), (entity, timelines)
    assert rows_of(rrd, "/world/agents/0", "Points2D:positions") == 20
    assert rows_of(rrd, "/world/plans/3", "LineStrips2D:strips") == 20
    # derived arrival + collision, one explicit late action; the explicit collision is a duplicate
    assert rows_of(rrd, "/events", "TextLog:text") == 3

    traj = load_trajectory(rrd.with_name("run.trajectory.jsonl"))
    assert traj["positions"].shape == (20, 4, 2) and traj["statuses"].shape == (20, 4)
    np.testing.assert_allclose(traj["positions"][-1], info["last_pos"])
    np.testing.assert_allclose(traj["goals"], info["goals"])
    assert [e["kind"] for e in traj["events"]] == ["arrival", "collision", "late_action"]
    assert traj["statuses"][-1].tolist() == [ARRIVED, COLLIDED, 0, 0]
    npz = load_trajectory(rrd.with_name("run.trajectory.npz"))
    np.testing.assert_array_equal(npz["positions"], traj["positions"])
    np.testing.assert_array_equal(npz["tick"], np.arange(20))


def test_recorder_validates_shapes(tmp_path):
    with Recorder(tmp_path / "r.rrd") as rec:
        with pytest.raises(ValueError, match="positions"):
            rec.log_tick(0, 0.0, np.zeros((3, 3)), np.zeros(3), np.zeros((3, 2)), np.ones(3), np.zeros(3))
        with pytest.raises(ValueError, match="headings"):
            rec.log_tick(0, 0.0, np.zeros((3, 2)), np.zeros(4), np.zeros((3, 2)), np.ones(3), np.zeros(3))
        with pytest.raises(ValueError, match="plan"):
            rec.log_plan(0, 0, np.zeros((4, 3)), [0, 0], 0.0, 0.1)


# ------------------------------------------------------------------------------- the wire adapter
def _wire_run(n: int = 3, ticks: int = 6) -> list[tuple[str, bytes]]:
    keys = wire.Keys("wt")
    goal = np.array([[3.0, 0.0], [-3.0, 0.0], [0.0, 3.0]])[:n]
    meta = wire.Meta(run_id="wt", n=n, dt=0.1, seed=0, mode="lockstep", policies=["orca"] * n,
                     start=-goal, goal=goal, radius=np.full(n, 0.3), pref_speed=np.ones(n), max_steps=100)
    out = [(keys.meta, wire.encode_meta(meta))]
    for t in range(ticks):
        status = np.zeros(n, dtype=np.int8)
        if t >= 4:
            status[0] = ARRIVED
        st = wire.State(tick=t, time=0.1 * t, position=-goal + 0.1 * t, heading=np.zeros(n),
                        velocity=np.ones((n, 2)), goal=goal, radius=np.full(n, 0.3), pref_speed=np.ones(n),
                        status=status, action=np.zeros((n, 2)), alive=[True] * n, late_actions=t // 3,
                        delivered_fraction=0.75)
        out.append((keys.state, wire.encode_state(st)))
        for i in range(n):
            if status[i] != 0:  # a done agent sends no telemetry
                continue
            tm = wire.Telemetry(tick=t, agent=i, plan=np.tile([1.0, 0.0], (5, 1)),
                                heard=[j for j in range(n) if j != i], compute_ms=1.0 + i, shielded=t // 2)
            out.append((keys.telemetry(i), wire.encode_telemetry(tm)))
        ls = wire.LinkStats(time=0.1 * t, tick=t, agents=list(range(n)), up_sent=[t] * n, up_dropped=[0] * n,
                            down_sent=[2 * t] * n, down_dropped=[t // 2] * n,
                            down_delivered=[2 * t - t // 2] * n, exempt=[0] * n)
        out.append((keys.radio_stats, wire.encode_link_stats(ls)))
    out.append((keys.events, wire.encode_event(wire.Event(tick=4, time=0.4, kind="arrival", agent=0))))
    oc = wire.Outcome(steps=ticks, time=0.1 * ticks, status=["arrived"] + ["active"] * (n - 1),
                      success=[True] + [False] * (n - 1), collision=[False] * n, late_actions=1,
                      actions_expected=ticks * n, reason="test")
    out.append((keys.outcome, wire.encode_outcome(oc)))
    out.append((keys.end, wire.encode_end(ticks, "done")))
    return out


def test_node_records_wire_messages_and_rejects_hostile_ones(tmp_path):
    rrd = tmp_path / "w.rrd"
    rec = Recorder(rrd)
    keys = wire.Keys("wt")
    node = RecorderNode(rec, keys)
    msgs = _wire_run()
    # a sample before Meta is held and replayed; hostile samples are counted, never raised
    assert node.handle_sample(*msgs[1]) is False
    assert node.handle_sample(*msgs[0]) is True
    hostile = [
        (keys.state, b"\xc1garbage"),
        (keys.telemetry(1), wire.encode_telemetry(wire.Telemetry(tick=0, agent=2, plan=np.zeros((1, 2)), heard=[]))),
        (keys.telemetry(0), wire.encode_telemetry(wire.Telemetry(tick=10**6, agent=0, plan=np.zeros((1, 2)), heard=[]))),
        (keys.events, msgs[1][1]),  # a State on the events key: wrong type tag
        (f"{keys.prefix}/nonsense", b"x"),
    ]
    for key, data in msgs[2:4] + hostile + msgs[4:]:
        node.handle_sample(key, data)
    assert node.rejected.total == len(hostile)
    assert node.ended == (6, "done") and node.outcome is not None
    assert node.counts["state"] == 6 and node.counts["telemetry"] == 16 and node.counts["link_stats"] == 6
    node.close()  # draws the last tick's links (agent 0 is done and never reports them complete)
    rec.close()

    entities = {c[0] for c in summary_lines(rrd)}
    assert {"/world/goals/2", "/world/agents/2", "/world/plans/1", "/world/links", "/events",
            "/metrics/radio/delivered_fraction", "/metrics/links/2", "/metrics/late_actions",
            "/metrics/compute_ms/max", "/metrics/shield_interventions"} <= entities
    assert rows_of(rrd, "/world/agents/0", "Points2D:positions") == 6
    assert rows_of(rrd, "/world/links", "LineStrips2D:strips") == 6  # once per tick
    # one derived arrival (the world's own arrival event is the same one) + the outcome line
    assert rows_of(rrd, "/events", "TextLog:text") == 2
    traj = load_trajectory(rrd.with_name("w.trajectory.jsonl"))
    assert traj["tick"].tolist() == list(range(6))
    assert traj["links"][0]["delivered"] == [[0, 1], [0, 2], [1, 0], [1, 2], [2, 0], [2, 1]]
    assert traj["links"][-1] == {"type": "links", "tick": 5, "delivered": [[0, 1], [0, 2], [1, 2], [2, 1]]}


# ------------------------------------------------------------------------------- signals
_WRITER = textwrap.dedent(
    """
    import sys, threading, numpy as np
    from commgen_swarm.world.recorder import Recorder, install_signal_handlers
    stop = threading.Event()
    install_signal_handlers(stop)
    rec = Recorder(sys.argv[1], recording_id="sig")
    n = 3
    rec.log_static_scene(np.ones((n, 2)), np.full(n, 0.3), dt=0.1)
    t = 0
    while not stop.is_set():
        pos = np.full((n, 2), 0.01 * t)
        rec.log_tick(t, 0.1 * t, pos, np.zeros(n), np.zeros((n, 2)), None, np.zeros(n))
        rec.log_scalars(t, agents_done=0)
        t += 1
        if t == 20:
            print("ready", flush=True)
        stop.wait(0.005)
    rec.close()
    """
)


def _start_writer(rrd: Path, settle: float = 0.2) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(rrd)], stdout=subprocess.PIPE, env=env, cwd=REPO)
    assert proc.stdout.readline().strip() == b"ready"
    time.sleep(settle)
    return proc


@pytest.mark.slow
def test_sigkill_still_leaves_readable_files(tmp_path):
    rrd = tmp_path / "kill.rrd"
    proc = _start_writer(rrd, settle=1.0)  # Rerun's batcher writes every 200 ms
    proc.kill()
    proc.wait(timeout=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chunks = rr.chunk.RrdReader(rrd).stream().to_chunks()  # no footer: stream, not store
    assert any(str(c.entity_path) == "/world/agents/0" for c in chunks)
    assert len(load_trajectory(rrd.with_name("kill.trajectory.jsonl"))["tick"]) >= 20


# ------------------------------------------------------------------------------- through Zenoh
@pytest.mark.slow
@pytest.mark.parametrize("ending", ["end", "sigterm"])
def test_recorder_process_over_zenoh(tmp_path, ending):
    """``python -m commgen_swarm.world.recorder`` records a run published over a real Zenoh session, and exits 0
    with a complete .rrd on the world's End message or on SIGTERM mid-run."""
    import threading

    import zenoh

    from commgen_swarm.runtime.zenoh_config import free_ports, session_config

    (port,) = free_ports(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    rrd = tmp_path / "z.rrd"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "commgen_swarm.world.recorder", "--run-id", "wt", "--out", str(rrd), "--mode", "peer",
         "--listen", endpoint, "--linger", "0.3"],
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    keys = wire.Keys("wt")
    try:
        with zenoh.open(session_config("peer", connect=[endpoint])) as session:
            ready = threading.Event()
            sub = session.liveliness().declare_subscriber(
                keys.alive("recorder", 0), lambda s: ready.set(), history=True)
            assert ready.wait(15), "recorder never came up"
            pubs = {}
            msgs = _wire_run()
            if ending == "sigterm":  # Meta and the first ticks, then the launcher stops the run
                msgs = [m for m in msgs if m[0] in (keys.meta, keys.state)][:4]
            for key, data in msgs:
                pub = pubs.get(key) or pubs.setdefault(key, session.declare_publisher(key))
                pub.put(data)
                time.sleep(0.002)
            if ending == "sigterm":
                time.sleep(0.5)
                proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=20)
            sub.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
    output = proc.stdout.read().decode()
    assert rc == 0, output[-3000:]
    entities = {c[0] for c in summary_lines(rrd)}
    assert {"/world/agents/0", "/world/goals/2", "/metrics/agents_done"} <= entities
    if ending == "end":
        assert {"/world/plans/2", "/world/links", "/metrics/radio/delivered_fraction"} <= entities
    # the footer is written (the indexed reader needs it) and every tick is in both files
    ticks = 6 if ending == "end" else 3
    assert rows_of(rrd, "/world/agents/0", "Points2D:positions") == ticks
    assert load_trajectory(rrd.with_name("z.trajectory.jsonl"))["tick"].tolist() == list(range(ticks))
    assert load_trajectory(rrd.with_name("z.trajectory.npz"))["tick"].tolist() == list(range(ticks))
    cli = Path(sys.executable).with_name("rerun")
    if cli.exists():
        res = subprocess.run([str(cli), "rrd", "verify", str(rrd)], capture_output=True, timeout=30)
        assert res.returncode == 0, res.stderr.decode()[-2000:]


def test_two_processes_files_merge_into_one_recording(tmp_path):
    """Same application id + recording id (from the run id): separate .rrd files are one recording."""
    rid = recording_id_for_run("merge")
    for name, done in (("a", 1), ("b", 2)):
        with Recorder(tmp_path / f"{name}.rrd", recording_id=rid) as rec:
            rec.log_scalars(0, agents_done=done)
    cli = Path(sys.executable).with_name("rerun")
    if not cli.exists():
        pytest.skip("rerun CLI not installed beside the interpreter")
    merged = tmp_path / "run.rrd"
    res = subprocess.run([str(cli), "rrd", "merge", str(tmp_path / "a.rrd"), str(tmp_path / "b.rrd"),
                          "-o", str(merged)], capture_output=True, timeout=30)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    (entry,) = rr.chunk.RrdReader(merged).recordings()
    assert entry.recording_id == rid


def test_long_trails_are_drawn_decimated_but_logged_in_full(tmp_path):
    with Recorder(tmp_path / "t.rrd", trail_max_points=10) as rec:
        for t in range(50):
            rec.log_tick(t, 0.1 * t, [[0.1 * t, 0.0]], [0.0], [[1.0, 0.0]], [0.3], [0])
        drawn = rec._decimate(rec._trails[0])
    assert len(drawn) <= 10
    np.testing.assert_allclose(drawn[0], [0.0, 0.0])
    np.testing.assert_allclose(drawn[-1], [4.9, 0.0])
    assert load_trajectory(tmp_path / "t.trajectory.jsonl")["positions"].shape == (50, 1, 2)
