"""Supervision that says what happened: a killed agent (both tick modes), a recorder that cannot
start, Ctrl-C to the launcher's process group, SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _runtime_helpers import alive, child_pids, descendants, lanes, make_spec
from commgen_swarm.world.launcher import Launcher

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


class _Killer:
    """on_poll: SIGKILL agent ``victim`` ``after_s`` after every process is up; remembers when."""

    def __init__(self, out: Path, victim: int, after_s: float) -> None:
        self.started, self.victim, self.after_s = out / "started", victim, after_s
        self.up_at = self.killed_at = None

    def __call__(self, children) -> None:
        if self.killed_at is not None or not self.started.exists():
            return
        self.up_at = self.up_at or time.monotonic()
        if time.monotonic() - self.up_at >= self.after_s:
            agent = next(c for c in children if c.name == f"agent{self.victim}")
            self.killed_at = time.time()
            os.kill(agent.pid, signal.SIGKILL)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_killed_agent_is_noticed_its_body_stops_and_the_launch_says_so(tmp_path, capsys, mode):
    out = tmp_path / "run"
    # lanes 8 m long: the others arrive in ~8 s; a lockstep world waiting out a 10 s deadline
    # for the dead agent would take longer than the whole run
    spec = make_spec(lanes(3, length=8.0), ["echo"] * 3, out,
                     runtime={"mode": mode, "action_deadline_s": 10.0, "max_steps": 120})
    killer = _Killer(out, victim=1, after_s=1.0 if mode == "realtime" else 0.3)
    result = Launcher(spec, record=True, wall_timeout_s=90, on_poll=killer).launch()
    printed = capsys.readouterr().out
    assert killer.killed_at is not None
    assert result.exit_code == 2, printed
    assert "agent1 died: killed by signal 9 (SIGKILL)" in printed
    o = result.outcome
    assert [f["name"] for f in o["failed_processes"]] == ["agent1"] and o["failed_processes"][0]["rc"] == -9
    lost = o["lost_agents"]["1"]
    assert lost["token_left_at"] - killer.killed_at < 1.0  # noticed through liveliness within 1 s
    assert o["success"] == [True, False, True] and not any(o["collision"])
    # lockstep stopped waiting for it: one late action (the tick it died in), not one a tick
    assert o["late_per_agent"][1] <= (1 if mode == "lockstep" else 11)
    traj = np.load(out / "trajectory.npz")
    stop = lost["tick"]
    assert np.all(traj["position"][stop:, 1] == traj["position"][stop, 1])  # it stopped and stayed
    assert traj["position"][stop, 1, 0] < 7.5
    assert child_pids() == []


def test_a_recorder_that_cannot_start_fails_the_launch_at_once(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    spec = make_spec(lanes(2), ["echo"] * 2, tmp_path / "run", runtime={"startup_timeout_s": 60.0})
    t0 = time.monotonic()
    result = Launcher(spec, record=True, rrd_path=str(blocker / "x.rrd"), wall_timeout_s=90).launch()
    assert result.exit_code == 2 and time.monotonic() - t0 < 20
    printed = capsys.readouterr().out
    assert "recorder died" in printed and "at start-up" in printed
    assert child_pids() == []


def _start(tmp_path, mode: str) -> tuple[subprocess.Popen, Path]:
    scenario = tmp_path / "lanes.yaml"
    agents = "\n".join(f"  - {{start: [0.0, {3.0 * i}], goal: [3000.0, {3.0 * i}], radius: 0.3, policy: noncooperative}}"
                       for i in range(3))
    scenario.write_text(f"name: lanes\npolicy: noncooperative\nruntime: {{mode: {mode}, speed: 1.0}}\n"
                        f"agents:\n{agents}\n")
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "commgen_swarm.world.launcher", str(scenario), "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # its own group, as a terminal's foreground job
    deadline = time.monotonic() + 30
    while not (out / "started").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    return proc, out


@pytest.mark.parametrize("how", ["ctrl_c_to_the_group", "sigterm"])
def test_ctrl_c_and_sigterm_end_the_run_with_its_outcome_recorded(tmp_path, how):
    proc, out = _start(tmp_path, "lockstep")
    try:
        tree = descendants(proc.pid)
        assert len(tree) >= 8, tree  # 2 routers, relay, recorder, world, 3 agents
        if how == "sigterm":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        text, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == (130 if how != "sigterm" else 143), text
    time.sleep(0.2)
    assert [p for p in tree if alive(p)] == []
    outcome = json.loads((out / "outcome.json").read_text())
    assert outcome["reason"] == "interrupted" and outcome["late_actions"] == 0  # no tick cut short
    traj = np.load(out / "trajectory.npz")
    assert traj["position"].shape[0] == outcome["steps"] + 1
    records = [json.loads(line) for line in (out / "recording.trajectory.jsonl").read_text().splitlines()]
    recorded = [r for r in records if r["type"] == "outcome"]
    assert recorded and recorded[-1]["reason"] == "interrupted"  # the recorder got the outcome
