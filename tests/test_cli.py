"""The command line: eval prints a table and writes JSON; bad input gets a clear message."""

import json
import subprocess
import sys

import pytest

from commgen_swarm.cli import main


def test_eval_generator_flags_write_json(tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = main(["eval", "--policy", "noncooperative", "--agents", "2,3", "--episodes", "4", "--seed", "1",
               "--workers", "1", "--quiet", "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "random N=2" in printed and "success" in printed
    payload = json.loads(out.read_text())
    assert [r["label"] for r in payload["rows"]] == ["random N=2", "random N=3"]
    for row in payload["rows"]:
        assert row["episodes"] == 4
        assert abs(row["success"] + row["collision"] + row["timeout"] - 1.0) < 1e-9
    again = tmp_path / "again.json"
    main(["eval", "--policy", "noncooperative", "--agents", "2,3", "--episodes", "4", "--seed", "1",
          "--workers", "1", "--quiet", "--json", str(again)])
    assert json.loads(again.read_text())["rows"] == payload["rows"]  # the seed fixes every figure


def test_eval_with_seeds_reports_mean_over_seeds(tmp_path):
    out = tmp_path / "e.json"
    assert main(["eval", "--policy", "noncooperative", "--agents", "3", "--episodes", "3", "--seeds", "0,1",
                 "--workers", "1", "--quiet", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert len(payload["runs"]) == 2 and "2 seeds" in payload["rows"][0]["label"]


def test_eval_scenario_file_with_policy_override(tmp_path, capsys):
    scen = tmp_path / "s.yaml"
    scen.write_text("name: tiny\nepisodes: 2\ngenerator: {name: random, num_agents: 3}\npolicy: commgen\n"
                    "policy_overrides: {2: noncooperative}\n")
    assert main(["eval", str(scen), "--policy", "noncooperative", "--workers", "1", "--quiet"]) == 0
    assert "tiny" in capsys.readouterr().out


def test_bad_scenario_is_a_message_not_a_traceback(tmp_path):
    scen = tmp_path / "bad.yaml"
    scen.write_text("generator: {name: random, num_agents: 0}\nspeed: 2\n")
    proc = subprocess.run([sys.executable, "-m", "commgen_swarm.cli", "eval", str(scen)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "generator.num_agents" in proc.stderr and "speed" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_flag_values_exit_with_usage():
    proc = subprocess.run([sys.executable, "-m", "commgen_swarm.cli", "eval", "--agents", "four"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "comma-separated integers" in proc.stderr


def test_schema_is_json(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "generator" in schema["properties"] and schema["additionalProperties"] is False


def test_bench_prints_decision_times_with_and_without_the_filter(tmp_path, capsys):
    from commgen_swarm.bench import main

    out = tmp_path / "bench.json"
    assert main(["--decisions", "20", "--cadrl-decisions", "2", "--episodes", "2", "--eval-agents", "3",
                 "--train-steps", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "commgen (network alone)  median" in text and "filter replacing a command" in text
    assert "N=3 filter on" in text and "training:" in text
    report = json.loads(out.read_text())
    assert report["commgen_decision"]["n"] == 20 and report["shield_replacement"]["median_ms"] > 0
    if report["cadrl_decision"] is not None:  # the ratio taken in each of the 5 alternating rounds
        assert len(report["decision_ratio_by_round"]) == 5 and report["decision_ratio"] > 0
        assert "round by round (5 alternating rounds)" in text
        step = report["cadrl_batched_step"]  # the expert's batched query on one step of 64 episodes
        assert step["decisions"] > 64 and step["ms_per_decision"] > 0 and "SA-CADRL batched" in text
    runs = report["batched_evaluation"]
    assert len(runs) == 6 and {r["shield"] for r in runs} == {False, True}
    assert all(r["agent_steps"] > 0 and r["agent_steps_per_s"] > 0 for r in runs)
    # the same episodes give the same outcome in one process and over two workers
    assert len({(r["shield"], r["success"]) for r in runs}) == 2
    assert report["training"]["steps_per_s"] > 0
    pair = report["training"]["side_by_side"]  # two one-thread trainings at once, as reproduce runs them
    assert len(pair["steps_per_s_each"]) == 2 and pair["steps_per_s_total"] == pytest.approx(sum(pair["steps_per_s_each"]))
    assert "side by side" in text
    assert report["matrix_product_ceiling"][0]["agents"] == 3 and "N=3  " in text


def test_matrix_product_ceiling_counts_pairs_and_guidance_rows():
    from commgen_swarm.bench import _load_policy, matrix_product_ceiling
    from commgen_swarm.model.policy import SwarmPolicy

    policy, _ = _load_policy(None)  # the default model's shapes
    policy = SwarmPolicy(policy.model, policy.inference.model_copy(update={"guidance_weight": 2.0}))
    macs = {n: matrix_product_ceiling(policy, n, episodes=2, repeats=1)["macs_per_agent_step"] for n in (3, 4, 5)}
    # the pair layers run once per (receiver, sender): one more sender adds the same work each time
    assert macs[5] - macs[4] == macs[4] - macs[3] > 0
    unguided = SwarmPolicy(policy.model, policy.inference.model_copy(update={"guidance_weight": 1.0}))
    one_row = matrix_product_ceiling(unguided, 4, episodes=2, repeats=1)
    field = macs[4] - one_row["macs_per_agent_step"]  # w = 1 evaluates the field once per agent, w = 2 twice
    assert field > 0.5 * one_row["macs_per_agent_step"] and one_row["ceiling_agent_steps_per_s"] > 0


def test_eval_shield_flags_become_the_filter_setting():
    import pytest

    from commgen_swarm.cli import _shield_options, build_parser

    def setting(*flags):
        return _shield_options(build_parser().parse_args(["eval", "--policy", "commgen", *flags]))

    assert setting() is None and setting("--shield") is True and setting("--no-shield") is False
    assert setting("--shield-messages", "seen") == {"messages": "seen"}
    assert setting("--shield", "--shield-margin", "0.1") == {"margin": 0.1}
    assert setting("--shield-goal-tolerance", "0.2") == {"goal_tolerance": 0.2}
    with pytest.raises(SystemExit, match="contradict --no-shield"):
        setting("--no-shield", "--shield-messages", "senders")
    assert setting("--shield-messages", "senders", "--shield-silent-horizon", "1.5", "--shield-silent-margin",
                   "0.4") == {"messages": "senders", "silent_horizon_s": 1.5, "silent_margin": 0.4}
    with pytest.raises(SystemExit, match="bad --shield-\\* options: .*set messages to 'senders' or 'seen'"):
        setting("--shield-silent-margin", "0.4")  # a silent neighbour is told apart by the messages
    with pytest.raises(SystemExit, match="horizon_s: Input should be greater than 0"):
        setting("--shield-horizon", "-1")


def test_eval_ignore_arrived_takes_a_distance_or_off(capsys):
    import pytest

    from commgen_swarm.cli import build_parser

    parse = lambda *flags: build_parser().parse_args(["eval", "--policy", "commgen", *flags]).ignore_arrived
    assert parse() is None and parse("--ignore-arrived", "0.2") == 0.2 and parse("--ignore-arrived", "off") == "off"
    for bad in ("-1", "near"):
        with pytest.raises(SystemExit):
            parse("--ignore-arrived", bad)
        assert "--ignore-arrived" in capsys.readouterr().err


def test_ignore_arrived_reaches_the_policy_and_off_turns_a_checkpoints_setting_off(tmp_path):
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.resources import shipped_checkpoint
    from commgen_swarm.training.ship_checkpoint import ship

    shipped = ship(shipped_checkpoint(), tmp_path / "ia", ignore_arrived=0.2)
    assert shipped["ignore_arrived"] == 0.2
    assert CommgenPolicy.from_options(tmp_path / "ia").swarm.inference.ignore_arrived == 0.2
    assert CommgenPolicy.from_options(tmp_path / "ia", ignore_arrived="off").swarm.inference.ignore_arrived is None
    assert CommgenPolicy.from_options(ignore_arrived=0.3).swarm.inference.ignore_arrived == 0.3
    assert CommgenPolicy.from_options().swarm.inference.ignore_arrived is None  # the shipped default


def test_eval_runs_a_grid_as_one_batch_per_n_with_each_runs_own_outcome(tmp_path):
    """``eval`` batches every cell of one N (seeds, non-cooperative counts, blackout levels); each
    (cell, seed) must come out exactly as when it is evaluated alone."""
    import json

    from commgen_swarm.cli import main

    common = ["eval", "--policy", "commgen", "--agents", "4", "--episodes", "3", "--workers", "1", "--quiet"]
    main(common + ["--noncooperative", "0,1", "--dropout", "0,0.5", "--seeds", "5,6", "--json", str(tmp_path / "grid.json")])
    grid = {(r["label"], r["seed"]): r for r in json.loads((tmp_path / "grid.json").read_text())["runs"]}
    assert len(grid) == 8
    keys = ("success", "collision", "timeout", "time_to_goal", "path_length", "min_separation")
    for k, d, s in ((0, "0", "5"), (1, "0.5", "6"), (1, "0", "5")):
        out = tmp_path / f"one_{k}_{d}_{s}.json"
        main(common + ["--noncooperative", str(k), "--dropout", d, "--seeds", s, "--json", str(out)])
        alone = json.loads(out.read_text())["runs"][0]
        together = grid[(alone["label"], int(s))]
        assert all(together[key] == alone[key] or (together[key] != together[key] and alone[key] != alone[key])
                   for key in keys), (alone["label"], s)
