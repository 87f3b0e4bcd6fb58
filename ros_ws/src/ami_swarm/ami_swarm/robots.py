"""``ros2 run ami_swarm robots --ros-args -p robot_ids:=[1,2,3]``: many victims in one process.

Each robot is still its own :class:`~ami_swarm.robot_node.RobotController` node, named
``robot`` in the namespace ``robot_<i>``, with its own topics; all of them share one
single-threaded executor (one Python process instead of one per robot, which is what limits
large swarms on a small machine). Every other parameter (``policy``, ``num_robots`` ...) is
read by each robot node from the command line or the parameters file as usual.
"""

from __future__ import annotations

from rclpy.node import Node
from rclpy.parameter import Parameter

from ami_swarm.robot_node import RobotController
from epuck_sim import ros_common as rc


def make_robots() -> list[Node]:
    host = Node('robots')
    ids = rc.declare(host, 'robot_ids', [1], 'Ids of the victim robots this process drives.',
                     lambda v: None if len(set(v)) == len(v) and len(v) > 0 else 'must be a non-empty list of distinct ids')
    nodes: list[Node] = [host]
    for robot_id in ids:
        nodes.append(RobotController('victim', namespace=f'robot_{robot_id}',
                                     parameter_overrides=[Parameter('robot_id', value=int(robot_id))]))
    host.get_logger().info(f'driving robots {list(ids)} in one process')
    return nodes


def main(args=None) -> int:
    return rc.run_nodes(make_robots, args=args, logger_name='robots')


if __name__ == '__main__':
    raise SystemExit(main())
