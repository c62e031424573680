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
