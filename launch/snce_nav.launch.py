"""ROS 2 launch file: sim_node, policy_node and recorder_node with config/snce_nav.yaml.

    ros2 launch snce_nav snce_nav.launch.py policy:=orca mode:=lockstep bag:=bags/demo record:=true

pip installs have no ros2 launch; ``snce-nav-graph`` starts the same graph (snce_nav/cli/graph.py).

launch_ros writes each Node's dict below into a ``/**:`` parameters file passed after ``params_file``. rcl alone
would let the YAML's ``/**/<node>:`` sections win over it; the nodes resolve the precedence themselves (a later
file wins, snce_nav/ros/params.py), so these arguments take effect. policy_node is a lifecycle node that
configures and activates itself (``autostart``); pass ``autostart:=false`` to drive it with a lifecycle manager.

sim_node's ``min_subscribers`` is 2 with ``record:=true`` (policy_node and recorder_node must both subscribe
crowd/state before the first state goes out, so the recorder never misses the first episodes however late it
starts) and 1 with ``record:=false``, as ``snce-nav-graph`` sets it.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    params = os.path.join(get_package_share_directory("snce_nav"), "config", "snce_nav.yaml")
    args = [
        DeclareLaunchArgument("params_file", default_value=params, description="ROS 2 parameters file"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep | realtime"),
        DeclareLaunchArgument("policy", default_value="bc-snce", description="policy name"),
        DeclareLaunchArgument("checkpoint", default_value="", description="checkpoint for the policy"),
        DeclareLaunchArgument("episodes", default_value="0", description="stop the simulation after N (0: never)"),
        DeclareLaunchArgument("record", default_value="true", description="start recorder_node"),
        DeclareLaunchArgument("bag", default_value="", description="bag directory (default bags/crowd_<time>)"),
        DeclareLaunchArgument("autostart", default_value="true", description="policy_node configures and activates itself"),
    ]
    params_file = LaunchConfiguration("params_file")

    # the subscribers of crowd/state the first state waits for: the policy, and the recorder when it runs
    # (IfCondition's truth rule: "true" or "1", any case)
    min_subscribers = ParameterValue(PythonExpression(
        ["2 if '", LaunchConfiguration("record"), "'.strip().lower() in ('true', '1') else 1"]), value_type=int)

    def text(name):  # keep "" a string (a bare substitution would be read as YAML, "" as null)
        return ParameterValue(LaunchConfiguration(name), value_type=str)

    return LaunchDescription(args + [
        Node(package="snce_nav", executable="sim_node", name="sim_node", output="screen",
             parameters=[params_file, {"mode": text("mode"),
                                       "episodes": ParameterValue(LaunchConfiguration("episodes"), value_type=int),
                                       "min_subscribers": min_subscribers}]),
        Node(package="snce_nav", executable="policy_node", name="policy_node", output="screen",
             parameters=[params_file, {"policy": text("policy"), "checkpoint": text("checkpoint"),
                                       "autostart": ParameterValue(LaunchConfiguration("autostart"), value_type=bool)}]),
        Node(package="snce_nav", executable="recorder_node", name="recorder_node", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[params_file, {"bag": text("bag"), "policy": text("policy")}]),
    ])
