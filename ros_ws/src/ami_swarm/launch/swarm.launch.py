"""``ros2 launch ami_swarm swarm.launch.py [config:=swarm.yaml] [episode_steps:=300] [seed:=3] ...``: the swarm graph.

A thin reader of :func:`ami_swarm.swarm_plan.launch_plan`: the YAML with the launch arguments
applied (``ros2 launch ami_swarm swarm.launch.py --show-args`` lists them), written to one
parameters file that every node reads, the processes of ``launch_swarm`` (same plan, tested in
``tests/test_launch_plan.py``) and the ``swarm_ready`` gate, which publishes ``/swarm/ready``
once every node is up and every topic connected; the sim starts its episode on it. When the sim
ends its episode, or the gate gives up, the launch shuts down (``keep_alive:=true`` keeps the
rest of the graph running after an episode that completed). ``ros2 launch`` then exits 1 if the
episode did not complete (the sim or the gate exited non-zero; launch turns an exception in an
event handler into its exit code) and 0 otherwise.
"""

import atexit
import contextlib
import os
import tempfile

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ami_swarm.swarm_plan import LAUNCH_ARGUMENTS, dump_parameters, launch_plan


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)


def _on_exit(label: str, shut_down_on_success: bool):
    """An ``OnProcessExit`` handler: a non-zero exit raises (``ros2 launch`` exits 1), a clean one shuts down."""

    def handle(event, context):
        if event.returncode != 0:
            raise RuntimeError(f'{label} exited with code {event.returncode}: the episode did not complete')
        return [EmitEvent(event=Shutdown(reason=f'{label} ended'))] if shut_down_on_success else None

    return handle


def _graph(context):
    config_path = LaunchConfiguration('config').perform(context)
    with open(config_path) as f:
        config = yaml.safe_load(f) or {}
    values = {name: LaunchConfiguration(name).perform(context) for name in LAUNCH_ARGUMENTS}
    config, specs = launch_plan(config, values)
    handle, params_file = tempfile.mkstemp(prefix='ami_swarm_launch_', suffix='.yaml')
    with os.fdopen(handle, 'w') as f:
        f.write(dump_parameters(config))
    atexit.register(_remove, params_file)  # ros2 launch runs this file in its own process
    keep_alive = LaunchConfiguration('keep_alive').perform(context).lower() == 'true'
    actions = []
    for spec in specs:
        parameters = {'config': params_file} if spec.executable == 'swarm_ready' else spec.parameters
        node = Node(package=spec.package, executable=spec.executable, namespace=spec.namespace or None,
                    parameters=[params_file, parameters], output='screen', emulate_tty=True,
                    ros_arguments=[arg for remap in spec.remaps for arg in ('-r', remap)])
        actions.append(node)
        if spec.executable == 'sim':
            actions.append(RegisterEventHandler(OnProcessExit(target_action=node,
                                                              on_exit=_on_exit('the sim', not keep_alive))))
        if spec.executable == 'swarm_ready':
            actions.append(RegisterEventHandler(OnProcessExit(target_action=node,
                                                              on_exit=_on_exit('the swarm_ready gate', True))))
    return actions


def generate_launch_description():
    default = os.path.join(get_package_share_directory('ami_swarm'), 'config', 'swarm.yaml')
    arguments = [DeclareLaunchArgument('config', default_value=default, description='The swarm parameters file.')]
    arguments += [DeclareLaunchArgument(name, default_value='', description=f'{text} Empty: the value of config.')
                  for name, (_, _, text) in LAUNCH_ARGUMENTS.items()]
    arguments.append(DeclareLaunchArgument('keep_alive', default_value='false',
                                           description='true: keep the graph running after the sim ends its episode.'))
    return LaunchDescription([*arguments, OpaqueFunction(function=_graph)])
