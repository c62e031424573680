"""launch/mrta.launch.py, config/mrta.rviz, config/mrta_foxglove.json: valid, installed, and
naming only executables, parameter files and topics that exist. (ROS 2 launch is not
installable here: the launch file is parsed, and run once against recording stand-ins for
the launch / launch_ros names it imports, which checks every name and argument it uses
resolves, not launch's behaviour.)"""
import ast
import json
import os
import sys
import types

import pytest
import yaml
from conftest import REPO

from mrta_msgs_py import topics

LAUNCH = os.path.join(REPO, "launch", "mrta.launch.py")
SHARE = os.path.join(sys.prefix, "share", "mrta_ros")


def setup_executables() -> dict:
    tree = ast.parse(open(os.path.join(REPO, "setup.py"), encoding="utf-8").read())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "EXECUTABLES":
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py has no EXECUTABLES")


def test_launch_file_is_valid_python_and_uses_only_the_jazzy_api_names():
    src = open(LAUNCH, encoding="utf-8").read()
    compile(src, LAUNCH, "exec")
    imported = {(n.module, a.name) for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom)
                for a in n.names}
    allowed = {("launch", "LaunchDescription"), ("launch.actions", "DeclareLaunchArgument"),
               ("launch.conditions", "IfCondition"), ("launch.conditions", "UnlessCondition"),
               ("launch.substitutions", "AndSubstitution"), ("launch.substitutions", "EqualsSubstitution"),
               ("launch.substitutions", "LaunchConfiguration"), ("launch.substitutions", "PathJoinSubstitution"),
               ("launch_ros.actions", "Node"), ("launch_ros.substitutions", "FindPackageShare")}
    assert imported <= allowed, imported - allowed


class _Rec:
    """Records its constructor arguments (a stand-in for a launch class)."""

    made: list = []

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs
        _Rec.made.append(self)


def _stub_modules(monkeypatch):
    names = {"launch": ["LaunchDescription"], "launch.actions": ["DeclareLaunchArgument"],
             "launch.conditions": ["IfCondition", "UnlessCondition"],
             "launch.substitutions": ["AndSubstitution", "EqualsSubstitution", "LaunchConfiguration",
                                      "PathJoinSubstitution"],
             "launch_ros": [], "launch_ros.actions": ["Node"], "launch_ros.substitutions": ["FindPackageShare"]}
    for mod, classes in names.items():
        m = types.ModuleType(mod)
        for cls in classes:
            setattr(m, cls, type(cls, (_Rec,), {}))
        monkeypatch.setitem(sys.modules, mod, m)


def _strings(obj):
    if isinstance(obj, str):
        yield obj
    elif isinstance(obj, _Rec):
        for a in list(obj.args) + list(obj.kwargs.values()):
            yield from _strings(a)
    elif isinstance(obj, (list, tuple)):
        for a in obj:
            yield from _strings(a)
    elif isinstance(obj, dict):
        for a in obj.values():
            yield from _strings(a)


def test_launch_file_names_existing_executables_and_parameter_files(monkeypatch):
    _stub_modules(monkeypatch)
    _Rec.made = []
    ns = {"__file__": LAUNCH, "__name__": "mrta_launch"}
    exec(compile(open(LAUNCH, encoding="utf-8").read(), LAUNCH, "exec"), ns)
    ld = ns["generate_launch_description"]()
    actions = ld.args[0]
    nodes = [a for a in actions if type(a).__name__ == "Node"]
    args = {a.args[0]: a.kwargs for a in actions if type(a).__name__ == "DeclareLaunchArgument"}
    assert set(args) == {"scenario", "fleet", "sim", "policy", "rtf", "use_sim_time", "markers", "rviz"}
    assert os.path.isfile(args["scenario"]["default_value"])
    exes = setup_executables()
    ours = [n for n in nodes if n.kwargs["package"] == "mrta_ros"]
    assert sorted({n.kwargs["executable"] for n in ours}) == sorted(
        {"fleet_sim", "fleet_adapter", "task_buffer", "planner", "executor", "markers"})
    for n in ours:
        assert n.kwargs["executable"] in exes
        files = [s for s in _strings(n.kwargs["parameters"]) if s.endswith(".yaml")]
        assert files == [n.kwargs["executable"] + ".yaml"]
        assert os.path.isfile(os.path.join(REPO, "config", files[0]))
        assert n.kwargs["condition"] is None or type(n.kwargs["condition"]).__name__ in ("IfCondition",
                                                                                         "UnlessCondition")
    (rviz,) = [n for n in nodes if n.kwargs["package"] == "rviz2"]
    assert "mrta.rviz" in list(_strings(rviz.kwargs["arguments"]))
    # the same graph as the dispatcher: every node it starts, with the same fleet_sim interfaces
    interfaces = sorted(n.kwargs["parameters"][1]["interface"] for n in ours if n.kwargs["executable"] == "fleet_sim")
    assert interfaces == ["direct", "nav2"]
    # the task buffer waits for the node driving the fleet: fleet_sim, or fleet_adapter under fleet:=nav2
    buffers = {type(n.kwargs["condition"]).__name__: n.kwargs["parameters"][1]["fleet_node"]
               for n in ours if n.kwargs["executable"] == "task_buffer"}
    assert buffers == {"UnlessCondition": "fleet_sim", "IfCondition": "fleet_adapter"}


@pytest.mark.parametrize("rel", ["launch/mrta.launch.py", "config/mrta.rviz", "config/mrta_foxglove.json",
                                 "config/fleet_adapter.yaml", "config/markers.yaml"])
def test_installed_to_share(rel):
    assert os.path.isfile(os.path.join(SHARE, rel)), rel


def test_installed_executables():
    for name in ("fleet_adapter", "markers"):
        assert os.access(os.path.join(sys.prefix, "lib", "mrta_ros", name), os.X_OK)


def test_rviz_config_displays():
    d = yaml.safe_load(open(os.path.join(REPO, "config", "mrta.rviz"), encoding="utf-8"))
    vm = d["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == "map"

    def walk(displays):
        for disp in displays:
            yield disp
            yield from walk(disp.get("Displays", []))

    shown = {disp["Topic"]["Value"]: disp["Class"] for disp in walk(vm["Displays"]) if "Topic" in disp}
    assert shown[topics.MARKERS] == "rviz_default_plugins/MarkerArray"
    assert shown[topics.POSES] == "rviz_default_plugins/PoseArray"
    assert shown[topics.nav2_odom_topic(topics.robot_namespace("r0"))] == "rviz_default_plugins/Odometry"


def test_foxglove_layout():
    d = json.load(open(os.path.join(REPO, "config", "mrta_foxglove.json"), encoding="utf-8"))
    assert {"configById", "layout", "globalVariables", "playbackConfig"} <= set(d)
    panels = d["configById"]
    assert panels["3D!mrta"]["topics"][topics.MARKERS]["visible"] and panels["3D!mrta"]["followTf"] == "map"
    assert panels["DiagnosticSummary!mrta"]["topicToRender"] == topics.DIAGNOSTICS

    def leaves(node):
        if isinstance(node, str):
            yield node
        else:
            yield from leaves(node["first"])
            yield from leaves(node["second"])

    assert set(leaves(d["layout"])) == set(panels)
