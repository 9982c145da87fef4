"""The policy registry is the truth every list of names reads: what it says a policy is, the
adapters and the harness agree with."""

from types import SimpleNamespace

import pytest

from commgen_swarm.agents.adapters import make_adapter
from commgen_swarm.policies import make_policy
from commgen_swarm.policies.registry import POLICIES, RUNTIME_POLICIES, SCENARIO_POLICIES
from commgen_swarm.simulator import SimConfig

SPEC = SimpleNamespace(checkpoint="checkpoints/commgen-default", seed=0, policy_options={},
                       sim_config=lambda: SimConfig())


@pytest.mark.parametrize("info", [p for p in POLICIES if p.runtime], ids=lambda p: p.name)
def test_each_runtime_policy_has_an_adapter_that_says_what_the_registry_says(info):
    adapter = make_adapter(info.name, 0, SPEC)
    assert adapter.communicates == info.communicates
    assert adapter.privileged == info.privileged


@pytest.mark.parametrize("info", [p for p in POLICIES if p.harness and p.name != "bc"], ids=lambda p: p.name)
def test_each_harness_policy_is_built_by_name_and_says_whether_it_is_privileged(info):
    assert make_policy(info.name).privileged == info.privileged


def test_unknown_names_are_refused_with_the_registry_names():
    with pytest.raises(ValueError, match="noncooperative"):
        make_policy("nobody")
    with pytest.raises(ValueError, match="checkpoint"):
        make_policy("bc")
    assert set(SCENARIO_POLICIES) <= set(RUNTIME_POLICIES)


@pytest.mark.parametrize("info", POLICIES, ids=lambda p: p.name)
def test_every_builder_the_registry_names_resolves_to_a_callable(info):
    from commgen_swarm.policies.registry import resolve

    for target in (info.harness, info.adapter, info.preload):
        if target is not None:
            assert callable(resolve(target)), target



def test_an_agent_waits_for_the_peers_whose_registry_row_says_they_talk(tmp_path):
    from _runtime_helpers import lanes, make_spec

    from commgen_swarm.agents.adapters import EchoAdapter
    from commgen_swarm.agents.agent_process import AgentProcess

    spec = make_spec(lanes(4), ["echo", "noncooperative", "echo", "cadrl"], tmp_path)
    assert AgentProcess(spec, 0, adapter=EchoAdapter(0)).peers == {2}
    assert AgentProcess(spec, 1, adapter=EchoAdapter(1)).peers == {0, 2}
