"""End-to-end runs through real Zenoh sessions, the router and the lossy UDP relay."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from _runtime_helpers import child_pids, lanes, make_spec
from commgen_swarm.world.launcher import Launcher


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_four_agents_through_relay_with_recording(tmp_path):
    # comm window 120 ms (default 40): on a busy CI machine a message late by more than the
    # window would read as lost
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run",
                     network={"loss": 0.3, "seed": 7, "comm_window_ms": 120.0}, runtime={"max_steps": 60})
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=60).launch()
    assert result.exit_code == 1  # completed; nobody reached a 30 m goal in 6 s
    assert all(rc == 0 for rc in result.children.values()), result.children
    assert child_pids() == []  # nothing left behind
    out = result.outcome
    assert out["reason"] == "max_steps" and out["steps"] == 60 and out["late_actions"] == 0
    # 60 ticks x 12 directed links = 720 messages; loss 0.3 per receiver
    assert out["heard_expected"] == 720
    assert abs(out["delivered_fraction"] - 0.7) < 0.07
    # the recording reads back with the expected entities
    import rerun as rr

    summary = str(rr.chunk.RrdReader(str(tmp_path / "run" / "recording.rrd")).store().summary())
    for entity in ("/world/agents/0", "/world/goals/3", "/world/trails/1", "/world/plans/2",
                   "/world/links", "/metrics/delivered_fraction"):
        assert entity in summary, entity
    traj = np.load(tmp_path / "run" / "trajectory.npz")
    assert traj["position"].shape == (61, 4, 2)


@pytest.mark.parametrize("loss", [0.0, 0.8])
def test_delivered_fraction_tracks_loss(tmp_path, loss):
    window = 1000.0 if loss == 0.0 else 120.0  # no loss: every tick completes early
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run",
                     network={"loss": loss, "seed": 3, "comm_window_ms": window}, runtime={"max_steps": 60})
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch()
    out = result.outcome
    assert out["heard_expected"] == 720
    if loss == 0.0:
        assert out["delivered_fraction"] >= 0.98
    else:
        assert abs(out["delivered_fraction"] - (1 - loss)) < 0.06  # ~4 sigma at 720 messages


def test_lockstep_reproduces_batched_simulator(tmp_path):
    pytest.importorskip("gym_collision_avoidance")
    from commgen_swarm.evaluation import rollout
    from commgen_swarm.generators import generate
    from commgen_swarm.policies.cadrl import CADRLPolicy
    from commgen_swarm.policies.noncooperative import NonCooperativePolicy
    from commgen_swarm.simulator import SimConfig, Simulator

    policies = ["cadrl", "cadrl", "noncooperative", "cadrl"]
    cases = generate("random", 4, 1, 1)
    spec = make_spec(cases, policies, tmp_path / "run")
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=90).launch()
    assert result.outcome["reason"] == "done"
    sim = Simulator(cases, SimConfig())
    ref = {"position": [sim.state.position[0].copy()], "heading": [sim.state.heading[0].copy()], "action": []}

    def after(state):
        ref["position"].append(state.position[0].copy())
        ref["heading"].append(state.heading[0].copy())
        ref["action"].append(state.last_action[0].copy())

    rollout(sim, {"cadrl": CADRLPolicy(), "noncooperative": NonCooperativePolicy()},
            np.array([policies], dtype=object), after_step=after)
    got = np.load(tmp_path / "run" / "trajectory.npz")
    for key in ("position", "heading", "action"):
        want = np.asarray(ref[key])
        assert got[key].shape == want.shape, key
        np.testing.assert_allclose(got[key], want, rtol=0, atol=1e-9, err_msg=key)
    status = json.loads((tmp_path / "run" / "outcome.json").read_text())["status"]
    assert status == [["active", "arrived", "collided", "timed_out"][s] for s in sim.state.status[0]]


def test_blackout_ticks_are_exactly_the_schedule(tmp_path):
    """Lockstep, no loss: a tick hears nothing iff the shared schedule blacks it out (the relay
    decides by each message's own tick, so no tick boundary leaks)."""
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run",  # a long window: exact counts
                     network={"blackout": 0.3, "blackout_seed": 11, "comm_window_ms": 250.0},
                     runtime={"max_steps": 30})
    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch()
    out = result.outcome
    assert out["steps"] == 30 and out["late_actions"] == 0
    dark = spec.blackout_ticks()
    assert len(dark) == round(0.3 * spec.horizon()) and any(t < 30 for t in dark)
    assert out["heard_per_tick"] == [0 if t in dark else 12 for t in range(30)]


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_radio_range_delivers_to_neighbours_only(tmp_path, loss):
    """Lanes 3 m apart, range 3.5 m: each agent hears its lane neighbours only; loss applies to
    the in-range messages, so the delivered fraction over them still reads 1 - loss."""
    window = 1000.0 if loss == 0.0 else 40.0  # no loss: every tick completes early, counts exact
    spec = make_spec(lanes(4), ["echo"] * 4, tmp_path / "run", runtime={"max_steps": 60},
                     network={"radio_range_m": 3.5, "loss": loss, "seed": 4, "comm_window_ms": window})
    out = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch().outcome
    assert out["late_actions"] == 0
    assert out["expected_per_tick"] == [6] * 60  # 0-1, 1-2, 2-3, both ways
    if loss == 0.0:
        assert out["heard_per_tick"] == [6] * 60
    else:
        assert abs(out["delivered_fraction"] - 0.5) < 0.1  # 360 messages: ~4 sigma


def test_radio_range_follows_agents_that_pass_each_other(tmp_path):
    """Two agents pass each other 1 m apart: the listen range subscribes each to the other
    before it comes within 5 m, so every in-range message of every tick is heard."""
    from commgen_swarm.simulator import Cases

    cases = Cases(np.array([[0.0, 0.0], [20.0, 1.0]]), np.array([[20.0, 0.0], [0.0, 1.0]]),
                  np.full(2, 0.3), np.full(2, 1.0))
    spec = make_spec(cases, ["echo"] * 2, tmp_path / "run", runtime={"max_steps": 190},
                     network={"radio_range_m": 5.0, "comm_window_ms": 1000.0})
    out = Launcher(spec, record=False, quiet=True, wall_timeout_s=60).launch().outcome
    expected = out["expected_per_tick"]
    assert expected[0] == 0 and 2 in expected and expected[-1] == 0  # out, in, out of range
    assert out["heard_per_tick"] == expected


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_cpu_priorities_serve_the_world_first_then_the_agents_then_the_radio(tmp_path, mode):
    """When CPUs are short, the world and sensing router come first, agents next (agent_nice), the
    emulated radio last in realtime (radio_nice, and the idle class once everyone is up): late
    messages, not late actions. Lockstep waits for every message: its radio plane keeps the
    launcher's priority."""
    import os

    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path / "run",
                     runtime={"mode": mode, "max_steps": 20, "agent_nice": 3, "agent_io_nice": 2, "radio_nice": 7})
    assert spec.runtime.radio_idle  # the default
    seen: dict[str, int] = {}
    io_threads: dict[str, set[int]] = {}
    classes: dict[str, set[int]] = {}

    def poll(children):
        for c in children:
            if c.rc is None:  # the latest reading: a child lowers its priority once it runs
                try:
                    seen[c.name] = os.getpriority(os.PRIO_PROCESS, c.pid)
                    classes[c.name] = {os.sched_getscheduler(int(t)) for t in os.listdir(f"/proc/{c.pid}/task")}
                    if c.role == "agent":
                        others = {os.getpriority(os.PRIO_PROCESS, int(t))
                                  for t in os.listdir(f"/proc/{c.pid}/task") if int(t) != c.pid}
                        if others:  # (an agent shutting down may have closed its Zenoh threads already)
                            io_threads[c.name] = others
                except OSError:
                    pass

    result = Launcher(spec, record=False, quiet=True, wall_timeout_s=60, on_poll=poll).launch()
    assert result.outcome["reason"] == "max_steps"
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert seen["world"] == seen["router"] == base
    assert [seen[f"agent{i}"] for i in range(3)] == [min(base + 3, 19)] * 3
    assert [io_threads[f"agent{i}"] for i in range(3)] == [{min(base + 5, 19)}] * 3  # Zenoh's threads
    if mode == "realtime":
        assert seen["relay"] == seen["radio_router"] == min(base + 7, 19)
        assert classes["relay"] == classes["radio_router"] == {os.SCHED_IDLE}  # every thread
    else:
        assert seen["relay"] == seen["radio_router"] == base
        assert classes["relay"] == classes["radio_router"] == {os.SCHED_OTHER}
    assert classes["world"] == classes["router"] == classes["agent0"] == {os.SCHED_OTHER}


def test_a_remote_viewer_receives_the_served_recording(tmp_path):
    """``launch --serve PORT``: the recorder serves the run over gRPC on all interfaces; a viewer
    client (the rerun CLI saving what it is streamed) that connects mid-run gets the entities."""
    import socket
    import subprocess
    import sys

    import rerun as rr

    from commgen_swarm.runtime.zenoh_config import free_ports

    port, client_port = free_ports(2)
    rerun_cli = str(Path(sys.executable).with_name("rerun"))
    saved = tmp_path / "served.rrd"
    client: list[subprocess.Popen] = []

    def connect_when_served(children):
        if client:
            return
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
        except OSError:
            return
        client.append(subprocess.Popen(
            [rerun_cli, "--port", str(client_port), "--save", str(saved), f"rerun+http://127.0.0.1:{port}/proxy"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    spec = make_spec(lanes(3), ["echo"] * 3, tmp_path / "run", runtime={"max_steps": 40})
    result = Launcher(spec, record=True, quiet=True, wall_timeout_s=60, serve_port=port,
                      on_poll=connect_when_served).launch()
    assert result.outcome["steps"] == 40 and client, "the served port never accepted a connection"
    try:
        client[0].wait(20)  # the stream ends with the recorder
    finally:
        if client[0].poll() is None:
            client[0].kill()
    summary = str(rr.chunk.RrdReader(str(saved)).store().summary())
    for entity in ("/world/agents/0", "/world/goals/2", "/metrics/delivered_fraction"):
        assert entity in summary, entity
    assert child_pids() == []


def test_serving_without_the_recorder_is_refused(tmp_path):
    spec = make_spec(lanes(2), ["echo"] * 2, tmp_path / "run")
    with pytest.raises(ValueError, match="needs the recorder"):
        Launcher(spec, record=False, serve_port=9876)
    with pytest.raises(ValueError, match="1..65535"):
        Launcher(spec, serve_port=70000)
