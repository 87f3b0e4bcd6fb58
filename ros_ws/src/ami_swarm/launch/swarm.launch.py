"""``ros2 launch ami_swarm swarm.launch.py [config:=/path/swarm.yaml]``: the swarm graph.

Starts the same processes as the ``launch_swarm`` console script (:func:`ami_swarm.swarm_plan.plan`)
from the same YAML, each node reading its section of it. Untested here: this machine has no
``ros2 launch``; ``tests/test_ros_graph.py`` tests the console script and the shared plan.
"""

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ami_swarm.swarm_plan import plan


def _nodes(context):
    config_path = LaunchConfiguration('config').perform(context)
    with open(config_path) as f:
        config = yaml.safe_load(f)
    actions = []
    for spec in plan(config):
        actions.append(Node(
            package=spec.package, executable=spec.executable, namespace=spec.namespace or None,
            parameters=[config_path, spec.parameters], output='screen', emulate_tty=True,
            ros_arguments=[arg for remap in spec.remaps for arg in ('-r', remap)],
        ))
    return actions


def generate_launch_description():
    default = os.path.join(get_package_share_directory('ami_swarm'), 'config', 'swarm.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default, description='swarm parameters file'),
        OpaqueFunction(function=_nodes),
    ])
