import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _commgen_fixtures import demo_dataset
from commgen_swarm.dataset import save_dataset
from commgen_swarm.training.reproduce import METHOD, NO_COMM_SWITCH, QUICK, Units, aggregate, method_unavailable, plot_rate_curve

REPO = Path(__file__).resolve().parents[1]


def test_units_skip_finished_work_and_redo_changed_work(tmp_path):
    units = Units(tmp_path, progress=False)
    calls = []
    assert units.run("a/b", {"x": 1}, lambda: calls.append(1) or {"v": 1}) == {"v": 1}
    assert units.run("a/b", {"x": 1}, lambda: calls.append(2) or {"v": 2}) == {"v": 1}
    assert calls == [1]
    assert units.run("a/b", {"x": 2}, lambda: calls.append(3) or {"v": 3}) == {"v": 3}  # params changed
    # killed after writing the result but before the marker: redone
    (tmp_path / "units" / "a" / "b.done").unlink()
    assert units.run("a/b", {"x": 2}, lambda: calls.append(4) or {"v": 4}) == {"v": 4}
    assert calls == [1, 3, 4]
    assert set(units.seconds()) == {"a/b"}


def test_aggregate_over_training_and_evaluation_seeds():
    recs = [{"method": "m", "seed": s, "eval_seed": e, "success": v, "collision": 1 - v, "timeout": 0.0,
             "time_to_goal": np.nan if v == 0 else 5.0, "episodes": 2}
            for s, e, v in [(0, 0, 1.0), (0, 1, 0.5), (1, 0, 0.0), (1, 1, 0.5)]]
    (row,) = aggregate(recs, ("method",))
    assert row["runs"] == 4 and row["episodes"] == 8
    assert row["success"] == pytest.approx(0.5) and row["success_std"] == pytest.approx(np.std([1, 0.5, 0, 0.5]))
    assert row["success_seed_std"] == pytest.approx(0.25)  # per-seed means 0.75 and 0.25
    assert row["time_to_goal"] == pytest.approx(5.0)


def test_no_communication_ablation_is_trainable():
    from commgen_swarm.training.config import TrainConfig

    assert method_unavailable(METHOD["no_comm"]) is None
    assert TrainConfig(**{NO_COMM_SWITCH: False, "inference": {"guidance_weight": 0.0}}).communication is False


def test_dropout_plot_with_a_real_network_sweep(tmp_path):
    rows = [{"dropout": d, "success": 1 - d, "collision": d / 2, "success_std": 0.1, "collision_std": 0.1}
            for d in (0.0, 0.5, 0.95)]
    network = {"path": "x", "rows": [{"loss": 0.0, "blackout": b, "success": 1 - b, "success_std": 0.0}
                                     for b in (0.0, 0.5, 0.95)]}
    plot_rate_curve(rows, "dropout", tmp_path / "d.png", "d", "t", network)
    assert (tmp_path / "d.png").stat().st_size > 1000


@pytest.mark.slow
def test_quick_pipeline_end_to_end_and_resume(tmp_path):
    """The whole --quick pipeline in a subprocess (tiny budgets; ~30-60 s on 2 busy cores)."""
    save_dataset(demo_dataset(episodes=3, num_agents=4, horizon=4), tmp_path / "data")
    cmd = [sys.executable, "-m", "commgen_swarm.cli", "reproduce", "--quick", "--out", str(tmp_path / "results"),
           "--runs", str(tmp_path / "runs"), "--data", str(tmp_path / "data"), "--workers", "2", "--no-progress"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "results"
    md = (out / "RESULTS.quick.md").read_text()
    for section in ("Table I", "More agent counts", "Time to goal", "Training curves", "Communication dropout",
                    "Guidance sweep", "Real-robot-style execution", "How long it took", "Discussion"):
        assert section in md, section
    assert "quick mode" in md
    assert "Training units ran 2 at a time" in md  # --train-workers' default: the units side by side
    for name in ("training_curves.png", "dropout.png", "dropout_trajectories.png", "guidance_trajectories.png",
                 "guidance_success.png", "executor_trajectories.png"):
        assert (out / name).stat().st_size > 1000, name
    table = json.loads((out / "table.json").read_text())
    rows = {(r["method"], r["n"], r["noncooperative"]): r for r in table["rows"]}
    for n in (4, 6, 8, 16):
        for k in (0, 2):
            assert ("proposed", n, k) in rows and ("bc_attention", n, k) in rows
    assert ("bc_centralized", 4, 0) in rows and ("bc_centralized", 8, 0) not in rows
    for key in ("shipped", "shipped_shield", "noncooperative_shield", "ga3c"):  # untrained rows
        if not method_unavailable(METHOD[key]):
            assert (key, 4, 2) in rows and METHOD[key].label in md, key
    assert rows[("proposed", 4, 0)]["runs"] == len(QUICK.seeds) * len(QUICK.eval_seeds)
    with (out / "table.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(table["rows"])
    if method_unavailable(METHOD["no_comm"]):
        assert "Proposed w/o communication: not available" in md
    curves = json.loads((out / "training_curves.json").read_text())
    assert {r["seed"] for r in curves} == set(QUICK.seeds)
    # a killed run resumes: drop one finished evaluation, rerun, only that one is redone
    (out / "units" / "table" / "bc" / "seed0" / "N4_nc0.done").unlink()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "(1 units run," in proc.stdout


def test_scaled_budget_names_a_reduced_run_and_rejects_bad_counts():
    import argparse

    from commgen_swarm.training.reproduce import FULL, scaled_budget

    parser = argparse.ArgumentParser()
    b = scaled_budget(FULL, parser, seeds=2, steps=3000, eval_seeds=2, sweep_episodes=20)
    assert b.seeds == [0, 1] and b.proposed["steps"] == 3000 and b.bc["steps"] == 3000
    assert b.eval_seeds == FULL.eval_seeds[:2] and b.dropout_episodes == 20 and b.executor_swap_episodes == 20
    assert b.name == "reduced (--seeds 2 --steps 3000 --eval-seeds 2 --sweep-episodes 20)"
    assert scaled_budget(FULL, parser).name == "full"
    with pytest.raises(SystemExit):
        scaled_budget(FULL, parser, steps=0)


def test_training_units_side_by_side_give_the_weights_they_give_alone(tmp_path):
    """reproduce's training units on two spawned processes (train_workers 2) end with the very
    weights each gives trained alone in this process: a unit's numbers do not depend on which
    units share the machine."""
    from types import SimpleNamespace

    from safetensors.numpy import load_file

    from commgen_swarm.dataset import load_dataset
    from commgen_swarm.training.reproduce.steps import _train_unit, _train_units, bc_config, proposed_config

    save_dataset(demo_dataset(episodes=3, num_agents=4, horizon=4), tmp_path / "data")
    data = load_dataset(tmp_path / "data")

    def ctx(runs):
        return SimpleNamespace(budget=QUICK, data_path=tmp_path / "data", runs=tmp_path / runs, horizon=4, data=data,
                               device="cpu", train_workers=2, progress=False)

    def jobs(c):
        return [(f"train/{m}/seed{s}", None, METHOD[m].family,
                 (proposed_config if METHOD[m].family == "proposed" else bc_config)(c, METHOD[m], s))
                for m, s in (("bc", 0), ("proposed", 1))]

    side_by_side = dict(_train_units(ctx("together"), jobs(ctx("together"))))
    for name, _, family, config in jobs(ctx("alone")):
        alone = _train_unit(family, config, data)
        ours = load_file(str(Path(side_by_side[name]["checkpoint"]) / "model.safetensors"))
        theirs = load_file(str(Path(alone["checkpoint"]) / "model.safetensors"))
        assert ours.keys() == theirs.keys()
        for key in ours:
            np.testing.assert_array_equal(ours[key], theirs[key], err_msg=f"{name} {key}")
