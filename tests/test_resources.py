"""The shipped checkpoint and scenarios are found from any working directory (package data)."""

import pytest

from commgen_swarm.model.policy import SwarmPolicy
from commgen_swarm.resources import checkpoint_folder, scenario_file, shipped_checkpoint, shipped_scenario
from commgen_swarm.scenario import ScenarioError, load_scenario


def test_shipped_names_resolve_from_another_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert checkpoint_folder("checkpoints/commgen-default") == str(shipped_checkpoint())
    assert checkpoint_folder("commgen-default") == str(shipped_checkpoint())
    assert scenario_file("scenarios/random_4.yaml") == shipped_scenario("random_4.yaml")
    policy = SwarmPolicy.from_pretrained("checkpoints/commgen-default")
    assert policy.euler_steps == 1 and policy.guidance_weight == 1.0  # the shipped inference settings (guidance distilled)
    assert load_scenario("scenarios/diagonal_swap_4.yaml").name


def test_a_path_that_exists_wins_and_an_unknown_one_is_left_for_its_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "checkpoints" / "commgen-default").mkdir(parents=True)
    assert checkpoint_folder("checkpoints/commgen-default") == "checkpoints/commgen-default"
    assert checkpoint_folder("elsewhere/commgen-default") == "elsewhere/commgen-default"
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("scenarios/nothing_here.yaml")
