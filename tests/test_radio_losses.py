"""Radio losses told apart: the configured model's drops against overload's, in the outcome,
the launcher's table, the sweep's warning; and the benchmark's CPU accounting from /proc."""

import os
import threading
import time

import pytest

from commgen_swarm.runtime import cpu_cost
from commgen_swarm.runtime.radio_losses import describe, overloaded, radio_losses


def test_overload_is_what_neither_the_window_nor_the_model_accounts_for():
    relay = {"down_dropped": 200, "up_dropped": 0, "up_sent": 100, "expired": 30, "stale": 5}
    got = radio_losses(heard=700, expected=1000, relay=relay)
    assert got["dropped_configured"] == 200 and got["dropped_overload"] == 100
    assert got["overload_fraction"] == pytest.approx(0.1) and got["configured_fraction"] == pytest.approx(0.2)
    assert got["relay_expired"] == 35 and overloaded(got)


def test_an_uplink_drop_counts_once_per_receiver():
    # 10 messages left their senders, 90 expected deliveries: 9 receivers each; 2 lost uplink
    got = radio_losses(heard=72, expected=90, relay={"down_dropped": 0, "up_dropped": 2, "up_sent": 10})
    assert got["dropped_configured"] == 18 and got["dropped_overload"] == 0 and not overloaded(got)


def test_a_clean_run_has_no_overload_and_no_counts_give_none():
    got = radio_losses(heard=500, expected=500, relay={"down_dropped": 0, "up_sent": 50})
    assert got["dropped_overload"] == 0 and not overloaded(got)
    assert radio_losses(heard=0, expected=0, relay={}) is None
    assert radio_losses(heard=3, expected=10, relay=None) is None and describe(None) is None
    # the model cannot have dropped more than went unheard (counts of ticks the world never closed)
    capped = radio_losses(heard=90, expected=100, relay={"down_dropped": 40, "up_sent": 10})
    assert capped["dropped_configured"] == 10 and capped["dropped_overload"] == 0


def test_the_outcome_table_names_overload_losses():
    from commgen_swarm.world.launcher import format_outcome

    outcome = {"status": ["arrived"], "policies": ["echo"], "success": [True], "collision": [False],
               "steps": 50, "time": 5.0, "late_actions": 0, "actions_expected": 50,
               "delivered_fraction": 0.7, "reason": "done",
               "metrics": {"time_to_goal": [4.0], "path_length": [3.0], "min_separation": [1.0]},
               "radio_losses": radio_losses(700, 1000, {"down_dropped": 200, "up_sent": 100, "expired": 7})}
    table = format_outcome(outcome)
    assert "lost to the configured model 200 (20.0%), to overload 100 (10.0%; 7 expired at the relay)" in table
    assert "the machine, not the network model" in table
    assert "overload" not in format_outcome({**outcome, "radio_losses": None})


def test_the_sweep_warns_only_when_delivery_is_below_what_the_loss_explains():
    from commgen_swarm.world.sweep import format_table, overload_warning

    row = {"loss": 0.5, "blackout": 0.0, "delivered": 0.30, "overload": 0.2, "shield": False,
           "success": 1.0, "collision": 0.0, "mask_success": None, "mask_collision": None,
           "late_actions": 0, "mask_note": ""}
    warning = overload_warning(row, [0.5, 0.5])
    assert "delivered 0.300, the configured model explains 0.500" in warning and "0.200" in warning
    assert overload_warning({**row, "overload": 0.01}, [0.5]) is None
    assert overload_warning({**row, "overload": None}, [None]) is None
    assert "overload" in format_table([row]).splitlines()[0]


def test_thread_kinds_drop_zenohs_numbers():
    assert cpu_cost.thread_kind("rx-3") == "rx" and cpu_cost.thread_kind("net-12") == "net"
    assert cpu_cost.thread_kind("python") == "python" and cpu_cost.thread_kind("") == "?"


def test_the_breakdown_counts_a_busy_thread_by_its_kind():
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            pass

    t = threading.Thread(target=spin, name="burner")
    t.start()
    try:
        pid = os.getpid()
        before = cpu_cost.snapshot([(pid, "agent")])
        time.sleep(0.3)
        after = cpu_cost.snapshot([(pid, "agent"), (999_999_999, "gone")])
    finally:
        stop.set()
        t.join()
    b = cpu_cost.breakdown(before, after, wall_s=0.3, agents=2, ticks=3)
    assert set(b) == {"agent", "total"} and b["agent"]["processes"] == 1
    # the spinning thread shows (its OS name is the process's: a Python thread is not renamed)
    assert b["agent"]["cores"] > 0.1 and b["total"]["ms_per_agent_tick"] == b["agent"]["ms_per_agent_tick"]
    assert "agent" in cpu_cost.format_breakdown(b)
    with pytest.raises(ValueError, match="ticks > 0"):
        cpu_cost.breakdown(before, after, wall_s=0.3, agents=2, ticks=0)


def test_a_runtime_process_gets_one_blas_thread_when_numpy_came_first():
    import subprocess
    import sys

    code = ("import numpy, threadpoolctl\n"
            "from commgen_swarm.compute import one_thread_per_process\n"
            "one_thread_per_process()\n"
            "print(max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"
