"""benchmarks/late_actions.py: the timing lines it reads are the ones the world and agents write
(a real run with COMMGEN_DEBUG_TIMING=1), and it tells late actions' causes apart."""

from __future__ import annotations

import pytest

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

_SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "late_actions.py"


def _module():
    spec = importlib.util.spec_from_file_location("late_actions", _SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_breakdown_tells_a_late_decision_from_a_late_delivery():
    la = _module()
    world = la.parse_world([
        "tick 0 start 100.0000 obs_sent 0.0010 got 3/3 at 0.0500 deadline 0.0900 late_start 0.0000 "
        "missing [] arrived [40.0]",
        "tick 1 start 100.1000 obs_sent 0.0010 got 1/3 at 0.0900 deadline 0.0850 late_start 0.0000 "
        "grace 0.0050 missing [1, 2] arrived [50.0]",  # a host stall moved its deadline by 5 ms
        "act 0 0 100.04700", "act 1 0 100.14800", "act 1 2 100.19500",  # agent 2's came after the deadline
        "something else",
    ])
    assert sorted(world) == [0, 1] and world[1]["missing"] == [1, 2]

    def agent(obs_at_1: float, sent_1: float):
        return la.parse_agent([
            "tick 0 obs_at 100.0050 budget 0.0850 window 0.0400 deadline_in 0.0700 heard 2 radio_in 2 "
            "late 0 sent 0.0410",
            f"tick 1 obs_at {obs_at_1:.4f} budget 0.0850 window 0.0400 deadline_in 0.0700 heard 2 "
            f"radio_in 4 late 0 sent {sent_1:.4f}",
        ])

    agents = {0: agent(100.1050, 0.0410),
              1: agent(100.1300, 0.0700),  # sent at 100 ms after the tick's start: after the deadline
              2: agent(100.1100, 0.0500)}  # sent at 60 ms: in time, but it arrived late
    rep = la.breakdown(world, agents)
    assert rep["ticks"] == 2 and rep["ticks_with_late"] == 1 and rep["late_actions"] == 2
    assert rep["causes"] == {"sent after the deadline": 1, "sent in time, arrived late": 1}
    assert rep["obs_first_ms_p50_p90_p99"][0] == 5.0
    assert rep["deadline_ms_p50"] == 90.0
    assert rep["stall_ticks"] == 1 and rep["stall_grace_ms"] == 5.0
    # trips: tick 0 agent 0 sent at 100.046, arrived 100.047; tick 1 agent 0 sent 100.146 ->
    # 100.148, agent 2 sent 100.160 -> 100.195
    assert rep["action_transit_ms_p50_p90_p99"][0] == 2.0 and rep["action_transit_ms_p50_p90_p99"][-1] > 30


@pytest.mark.slow
def test_a_real_run_is_read(tmp_path):
    out = tmp_path / "rep.json"
    r = subprocess.run([sys.executable, str(_SCRIPT), "--agents", "3", "--steps", "8", "--json", str(out)],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "XDG_CONFIG_HOME": str(tmp_path / "xdg")})
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(out.read_text())
    assert rep["ticks"] == 8  # every tick's world line parsed
    first, last = rep["obs_first_ms_p50_p90_p99"], rep["obs_last_ms_p50_p90_p99"]
    assert first is not None and 0.0 <= first[0] <= last[0]  # and the agents' lines
    assert rep["sent_ms_p50_p90_p99"][0] > first[0]
    assert rep["action_transit_ms_p50_p90_p99"] is not None  # the world's act lines too


def test_a_folder_without_timing_lines_is_a_clear_error(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "world.log").write_text("router listening\n")
    r = subprocess.run([sys.executable, str(_SCRIPT), str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "COMMGEN_DEBUG_TIMING=1" in r.stderr
