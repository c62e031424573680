"""ROS 2 launch file: the same graph as ``mrta-dispatcher`` (real time), for users who have launch.

    ros2 launch mrta_ros mrta.launch.py                         # simulated fleet, rtf 1
    ros2 launch mrta_ros mrta.launch.py fleet:=nav2 rtf:=5      # fleet_adapter + the Nav2 stand-in
    ros2 launch mrta_ros mrta.launch.py fleet:=nav2 sim:=false  # fleet_adapter + your Nav2 robots
    ros2 launch mrta_ros mrta.launch.py rviz:=true

Nodes: fleet_sim (interface direct, or nav2 with fleet:=nav2; not started with
sim:=false), fleet_adapter (fleet:=nav2), task_buffer, planner, executor, markers; each
with its config/<node>.yaml from share/mrta_ros/config and the arguments below. Unlike
the dispatcher it does not supervise, restart or summarise: it starts the nodes.
Written against the Jazzy launch / launch_ros API (docs/real_robots.md).
"""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import AndSubstitution, EqualsSubstitution, LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "mrta_ros"


def _default_scenario() -> str:
    import mrta_ros

    return os.path.join(os.path.dirname(mrta_ros.__file__), "data", "default_scenario.json")


def generate_launch_description():
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])
    scenario = LaunchConfiguration("scenario")
    fleet = LaunchConfiguration("fleet")
    use_sim_time = LaunchConfiguration("use_sim_time")
    nav2 = EqualsSubstitution(fleet, "nav2")

    def node(executable, *, condition=None, **params):
        yaml = PathJoinSubstitution([config, executable + ".yaml"])
        return Node(package=PACKAGE, executable=executable, name=executable, output="screen",
                    parameters=[yaml, params], condition=condition)

    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value=_default_scenario(),
                              description="scenario JSON: floor, docks, robots (and tasks to replay)"),
        DeclareLaunchArgument("fleet", default_value="sim", choices=["sim", "nav2"],
                              description="sim: fleet_sim speaks the dispatch protocol; nav2: fleet_adapter"),
        DeclareLaunchArgument("sim", default_value="true", choices=["true", "false"],
                              description="fleet:=nav2 only: start fleet_sim's Nav2 stand-in (false: real robots)"),
        DeclareLaunchArgument("policy", default_value="mrtagent", description="mrtagent | fifo | bfo | matching"),
        DeclareLaunchArgument("rtf", default_value="1.0", description="real time factor of the simulator"),
        DeclareLaunchArgument("use_sim_time", default_value="true",
                              description="/clock time (false with real robots and no simulator)"),
        DeclareLaunchArgument("markers", default_value="true", description="start the markers node"),
        DeclareLaunchArgument("rviz", default_value="false", description="start rviz2 with config/mrta.rviz"),

        node("fleet_sim", condition=UnlessCondition(nav2), scenario=scenario, lockstep=False,
             rtf=LaunchConfiguration("rtf"), interface="direct"),
        node("fleet_sim", condition=IfCondition(AndSubstitution(nav2, LaunchConfiguration("sim"))),
             scenario=scenario, lockstep=False, rtf=LaunchConfiguration("rtf"), interface="nav2"),
        node("fleet_adapter", condition=IfCondition(nav2), scenario=scenario, use_sim_time=use_sim_time),
        node("task_buffer", condition=UnlessCondition(nav2), scenario=scenario, lockstep=False,
             use_sim_time=use_sim_time, fleet_node="fleet_sim"),
        node("task_buffer", condition=IfCondition(nav2), scenario=scenario, lockstep=False,
             use_sim_time=use_sim_time, fleet_node="fleet_adapter"),
        node("planner", policy=LaunchConfiguration("policy"), use_sim_time=use_sim_time),
        node("executor", policy=LaunchConfiguration("policy"), use_sim_time=use_sim_time),
        node("markers", condition=IfCondition(LaunchConfiguration("markers")), scenario=scenario,
             use_sim_time=use_sim_time),
        Node(package="rviz2", executable="rviz2", name="rviz2", output="screen",
             arguments=["-d", PathJoinSubstitution([config, "mrta.rviz"])],
             condition=IfCondition(LaunchConfiguration("rviz"))),
    ])
