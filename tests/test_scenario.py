"""Scenario files: the shipped ones load, wrong ones give messages that name the field."""

from pathlib import Path

import numpy as np
import pytest

from commgen_swarm.scenario import ScenarioError, load_scenario, parse_scenario

SCENARIOS = sorted((Path(__file__).resolve().parent.parent / "scenarios").glob("*.yaml"))


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    cases = sc.build_cases()
    assert cases.num_agents == sc.num_agents == len(sc.policy_names())


def test_required_scenarios_are_shipped():
    names = {p.name for p in SCENARIOS}
    assert {"random_4.yaml", "circle_8.yaml", "diagonal_swap_4.yaml", "random_8_noncoop_2.yaml"} <= names


def test_policy_overrides():
    sc = load_scenario(Path(SCENARIOS[0]).parent / "random_8_noncoop_2.yaml")
    assert sc.policy_names() == ["commgen"] * 6 + ["noncooperative"] * 2


@pytest.mark.parametrize(
    "doc, field, words",
    [
        ({"generator": {"name": "random", "num_agents": 0}}, "generator.num_agents", "greater than or equal to 1"),
        ({"generator": {"name": "random"}, "dt": -1}, "dt", "greater than 0"),
        ({"generator": {"name": "random"}, "speed": 3}, "speed", "unknown key"),
        ({"generator": {"name": "blob"}}, "generator.name", "'random'"),
        ({"generator": {"name": "random"}, "policy": "magic"}, "policy", "'cadrl'"),
        ({"agents": [{"start": [0, 0]}]}, "agents.0.goal", "Field required"),
        ({"agents": [{"start": [0, 0], "goal": [1, 1], "radius": -2}]}, "agents.0.radius", "greater than 0"),
    ],
)
def test_errors_name_the_field(doc, field, words):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc, "x.yaml")
    msg = str(info.value)
    assert f"`{field}`" in msg and words in msg and "Traceback" not in msg


def test_cross_field_errors():
    with pytest.raises(ScenarioError, match="exactly one of"):
        parse_scenario({"name": "x"})
    with pytest.raises(ScenarioError, match="numbered 0..3"):
        parse_scenario({"generator": {"name": "random", "num_agents": 4}, "policy_overrides": {7: "cadrl"}})
    with pytest.raises(ScenarioError, match="exactly 2"):
        parse_scenario({"generator": {"name": "pair_swap", "num_agents": 3}})


def test_file_level_errors(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML at line"):
        load_scenario(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ScenarioError, match="YAML mapping"):
        load_scenario(bad)


def test_generator_scenarios_are_seeded():
    sc = parse_scenario({"generator": {"name": "random", "num_agents": 4}, "seed": 3})
    a, b = sc.build_cases(episodes=2), sc.build_cases(episodes=2)
    np.testing.assert_array_equal(a.start, b.start)
    assert not np.allclose(sc.build_cases(seed=4).start, a.start[:1])


def test_ignore_arrived_reaches_the_runtime_and_the_harness_alike():
    """A scenario's ``ignore_arrived`` becomes the same inference setting in the runtime
    (SwarmPolicy.from_pretrained overrides) and the batched harness; unset, the checkpoint's."""
    import pytest

    from commgen_swarm.model.policy import SwarmPolicy
    from commgen_swarm.policies.commgen import CommgenPolicy
    from commgen_swarm.resources import shipped_checkpoint
    from commgen_swarm.scenario import Scenario, load_scenario

    sc = Scenario(generator={"name": "random", "num_agents": 4}, ignore_arrived=0.2, shield={"messages": "senders"})
    options = sc.commgen_options()
    runtime = SwarmPolicy.from_pretrained(shipped_checkpoint(), **options).inference
    harness = CommgenPolicy.from_options(str(shipped_checkpoint()), **options).swarm.inference
    assert runtime.ignore_arrived == harness.ignore_arrived == 0.2 and runtime.shield == harness.shield
    assert "ignore_arrived" not in Scenario(generator={"name": "random", "num_agents": 4}).commgen_options()
    with pytest.raises(ValueError):
        Scenario(generator={"name": "random", "num_agents": 4}, ignore_arrived=-0.1)
    shipped = load_scenario("scenarios/random_8_noncoop_2.yaml").commgen_options()
    assert shipped["ignore_arrived"] == 0.2 and shipped["shield"]["messages"] == "senders"
    assert (shipped["shield"]["silent_horizon_s"], shipped["shield"]["silent_margin"]) == (1.5, 0.4)
