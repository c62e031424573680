"""Node parameters: one table of defaults (mrta_ros.runtime.params), equal to config/<node>.yaml."""
import os

import pytest
import yaml

from mrta_ros.runtime.params import NODE_PARAMETERS, STRING_ARRAY

CONFIG = os.path.join(os.path.dirname(__file__), "..", "config")


@pytest.mark.parametrize("node", sorted(NODE_PARAMETERS))
def test_yaml_values_equal_the_code_defaults(node):
    with open(os.path.join(CONFIG, f"{node}.yaml"), encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    params = doc["/**"]["ros__parameters"]
    defaults = NODE_PARAMETERS[node]
    unknown = sorted(set(params) - set(defaults))
    assert not unknown, f"config/{node}.yaml sets parameters the node does not declare: {unknown}"
    for key, value in params.items():
        assert defaults[key] is not STRING_ARRAY, key
        assert value == defaults[key] and type(value) is type(defaults[key]), (node, key, value, defaults[key])


def test_planner_and_executor_default_to_the_learned_policy_with_bfo_fallback():
    for node in ("planner", "executor"):
        assert NODE_PARAMETERS[node]["policy"] == "mrtagent"
        assert NODE_PARAMETERS[node]["fallback_policy"] == "bfo"


def test_every_parameter_has_a_descriptor_and_the_docs_are_the_table():
    """Issue 14, point 4: each declared parameter has a Spec (description, range or choices,
    live or read-only) that makes a valid ParameterDescriptor, and docs/parameters.md lists
    exactly these tables."""
    from mrta_ros.runtime.params import NODE_SPECS, descriptor, parameters_markdown

    assert set(NODE_SPECS) == set(NODE_PARAMETERS)
    for node, defaults in NODE_PARAMETERS.items():
        assert set(NODE_SPECS[node]) == set(defaults), node
        for key, spec in NODE_SPECS[node].items():
            d = descriptor(spec, defaults[key])
            assert d.description and d.read_only == (not spec.live), (node, key)
            if spec.low is not None:
                assert spec.low <= defaults[key] <= spec.high, (node, key)
            if spec.choices:
                assert defaults[key] in spec.choices, (node, key)
    assert NODE_SPECS["fleet_sim"]["rtf"].live and not NODE_SPECS["fleet_sim"]["scenario"].live
    assert NODE_SPECS["planner"]["policy"].live and NODE_SPECS["planner"]["checkpoint"].live
    with open(os.path.join(CONFIG, "..", "docs", "parameters.md"), encoding="utf-8") as f:
        text = f.read()
    assert parameters_markdown() in text
