"""ROS 2 plumbing shared by the sim node and the ``ami_swarm`` nodes (not part of the sim core).

QoS choices (DESIGN.md "ROS 2 graph"):

- poses (``/sim/ground_truth``, ``/mocap/poses``, ``/robot_i/pose``): sensor data, best effort,
  keep last 5, volatile. A late pose is worth less than the next one.
- commands (``/robot_i/cmd_vel``) and ``/clock``: reliable, keep last 10, volatile.
- latched state (``/swarm/estop``, ``/robot_i/policy_metadata``, ``/sim/halted_robots``,
  ``/swarm/ready``): reliable, transient local, keep last 1, so late joiners get the last value.

Every publisher and subscription made through :func:`publisher` / :func:`subscription` reports
an incompatible-QoS peer as an error instead of silently receiving nothing.
"""

from __future__ import annotations

import math
import re
import signal
import struct
import time
from collections.abc import Callable, Sequence

import numpy as np
import rclpy
from geometry_msgs.msg import Pose, PoseArray, Twist
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions

from epuck_sim.world import yaw_from_quaternions

POSE_QOS = qos_profile_sensor_data
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
CMD_VEL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""cmd_vel: reliable, and the last command kept for a subscriber that matches late (a lockstep
answer published before the sim's reader matched the robot's writer would otherwise be lost,
and the sim would wait for it forever). Volatile subscribers (the e-puck2 driver) are compatible."""
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
WORLD_FRAME = 'world'
GROUND_TRUTH_TOPIC = '/sim/ground_truth'
MOCAP_TOPIC = '/mocap/poses'
ESTOP_TOPIC = '/swarm/estop'
READY_TOPIC = '/swarm/ready'


def cmd_vel_topic(robot_id: int) -> str:
    return f'/robot_{robot_id}/cmd_vel'


class StartupError(RuntimeError):
    """A configuration problem found before anything moves; the process exits non-zero."""


def declare(node: Node, name: str, default, description: str, check: Callable | None = None, read_only: bool = True):
    """Declare a documented parameter and validate it; ``check(value)`` returns an error text or None.

    Parameters are read-only after start-up (rclpy rejects later changes), so validation at
    declaration is the only gate.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except ParameterException as error:
        raise StartupError(f'parameter {name!r}: {error}') from error
    problem = check(value) if check is not None else None
    if problem:
        raise StartupError(f'parameter {name}={value!r} is invalid: {problem}')
    return value


def positive(value) -> str | None:
    return None if math.isfinite(value) and value > 0 else 'must be a positive finite number'


def non_negative(value) -> str | None:
    return None if math.isfinite(value) and value >= 0 else 'must be a finite number >= 0'


def at_least(minimum: int) -> Callable:
    return lambda value: None if value >= minimum else f'must be an integer >= {minimum}'


def one_of(*choices: str) -> Callable:
    return lambda value: None if value in choices else f'must be one of {list(choices)}'


def qos_reporter(node: Node, topic: str):
    """Callback that logs an incompatible-QoS event on ``topic`` (the peer gets no messages)."""

    def report(event) -> None:
        node.get_logger().error(
            f'{topic}: a peer has an incompatible QoS (policy id {event.last_policy_kind}); '
            f'no messages flow between them. Poses are best effort, commands reliable.',
            throttle_duration_sec=5.0,
        )

    return report


def publisher(node: Node, msg_type, topic: str, qos: QoSProfile):
    callbacks = PublisherEventCallbacks(incompatible_qos=qos_reporter(node, topic))
    return node.create_publisher(msg_type, topic, qos, event_callbacks=callbacks)


def subscription(node: Node, msg_type, topic: str, callback, qos: QoSProfile, raw: bool = False):
    """``raw``: the callback gets the serialised message (CDR bytes), not a message object."""
    callbacks = SubscriptionEventCallbacks(incompatible_qos=qos_reporter(node, topic))
    return node.create_subscription(msg_type, topic, callback, qos, event_callbacks=callbacks, raw=raw)


def poses_from_msg(poses: Sequence[Pose]) -> np.ndarray:
    """(N, 3) float64 array of (x [m], y [m], yaw [rad]) from geometry_msgs/Pose values."""
    rows = [(p.position.x, p.position.y, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in poses]
    data = np.array(rows, dtype=np.float64).reshape(-1, 6)
    return np.concatenate([data[:, :2], yaw_from_quaternions(data[:, 2:])[:, None]], axis=1)


_CDR_LE = b'\x00\x01'
_POSE_DOUBLES = 7  # position x, y, z, orientation x, y, z, w


def decode_pose_array(data: bytes) -> tuple[float, np.ndarray]:
    """(stamp [s], poses (N, 3)) from a serialised PoseArray, as ``Time.from_msg`` and :func:`poses_from_msg`.

    Little-endian CDR (what Fast DDS sends) is read with numpy straight from the bytes, without
    building N Pose objects; any other encoding goes through ``deserialize_message``.
    """
    if data[:2] != _CDR_LE or len(data) < 16:
        msg = deserialize_message(data, PoseArray)
        return (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) * 1e-9, poses_from_msg(msg.poses)
    sec, nanosec, frame_len = struct.unpack_from('<iII', data, 4)
    offset = 12 + frame_len  # in the CDR body, which starts after the 4-byte encapsulation header
    offset += -offset % 4
    if 4 + offset + 4 > len(data):
        raise ValueError('truncated PoseArray')
    (count,) = struct.unpack_from('<I', data, 4 + offset)
    offset += 4
    offset += -offset % 8  # doubles are 8-aligned (no padding is sent for an empty array)
    if count and 4 + offset + count * _POSE_DOUBLES * 8 > len(data):
        raise ValueError(f'truncated PoseArray ({count} poses announced, {len(data)} bytes)')
    rows = np.frombuffer(data, dtype='<f8', count=count * _POSE_DOUBLES, offset=min(4 + offset, len(data)))
    rows = rows.reshape(count, _POSE_DOUBLES)
    poses = np.empty((count, 3))
    poses[:, :2] = rows[:, :2]
    poses[:, 2] = yaw_from_quaternions(rows[:, 3:])
    return (sec * 10**9 + nanosec) * 1e-9, poses


def fill_pose(pose: Pose, x: float, y: float, yaw: float) -> Pose:
    """Set a planar pose in place (z = 0; quaternion about +z). NaN values stay NaN."""
    pose.position.x, pose.position.y, pose.position.z = float(x), float(y), 0.0
    pose.orientation.x, pose.orientation.y = 0.0, 0.0
    pose.orientation.z, pose.orientation.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    return pose


def pose_array(poses: np.ndarray, stamp, frame_id: str = WORLD_FRAME) -> PoseArray:
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.poses = [fill_pose(Pose(), *row) for row in np.asarray(poses, dtype=np.float64).tolist()]
    return msg


def twist(linear_mps: float, angular_radps: float) -> Twist:
    msg = Twist()
    msg.linear.x = float(linear_mps)
    msg.angular.z = float(angular_radps)
    return msg


_TWIST_CDR = struct.Struct('<4s6d')


def twist_cdr(linear_mps: float, angular_radps: float) -> bytes:
    """:func:`twist` already serialised (little-endian CDR), for ``Publisher.publish``: no message object."""
    return _TWIST_CDR.pack(_CDR_LE + b'\x00\x00', linear_mps, 0.0, 0.0, 0.0, 0.0, angular_radps)


class ThrottledWarnings:
    """Warn at most once per ``period_s`` per kind of message (the text with its numbers removed).

    rclpy's ``throttle_duration_sec`` throttles per call site, which would hide a second,
    different reason logged from the same line.
    """

    def __init__(self, logger, period_s: float = 2.0) -> None:
        self.logger, self.period_s, self.last = logger, period_s, {}

    def __call__(self, text: str) -> None:
        key = re.sub(r'[-+]?[\d.]+|\[[^]]*\]', '#', text)
        now = time.monotonic()
        if now - self.last.get(key, -math.inf) >= self.period_s:
            self.last[key] = now
            self.logger.warn(text)


EXECUTORS = ('events', 'single')
"""``events``: rclpy.experimental.EventsExecutor (C++; no wait set rebuilt in Python per wake-up,
which dominated a process of 50 robot nodes); ``single``: rclpy's SingleThreadedExecutor."""


def make_executor(kind: str = 'single'):
    if kind == 'single':
        return SingleThreadedExecutor()
    return EventsExecutor()


def run_nodes(make_nodes: Callable[[], list[Node]], args: list[str] | None = None, logger_name: str = 'ami_swarm',
              executor_kind: Callable[[list[Node]], str] | None = None) -> int:
    """Init, build the nodes, spin them on one executor, and shut down the demos@jazzy way.

    rclpy's own signal handlers are off; SIGINT and SIGTERM only ask the spin loop to stop
    (checked at least every 0.1 s), so no exception is raised inside a callback and the context
    is still valid afterwards: each node's ``on_shutdown()`` (if any) can then publish its last
    message (a zero Twist). A :class:`StartupError` or ``ValueError`` while building the nodes is
    logged and gives exit code 1. A node with ``finished = True`` ends the spin with its
    ``exit_code`` (default 0). ``executor_kind(nodes)`` picks one of :data:`EXECUTORS`
    (default ``single``). Only a ``robots`` process asks for ``events`` (its parameter
    ``executor``): a single robot or adversary node on the events executor now and then stopped
    answering its poses in the lockstep test (rclpy 7.1, cause not found), so they stay single.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.append(signum))
    signal.signal(signal.SIGINT, lambda signum, frame: stop.append(signum))
    nodes: list[Node] = []
    code = 0
    try:
        nodes = make_nodes()
        executor = make_executor(executor_kind(nodes) if executor_kind else 'single')
        for node in nodes:
            executor.add_node(node)
        while rclpy.ok() and not stop and not any(getattr(node, 'finished', False) for node in nodes):
            executor.spin_once(timeout_sec=0.1)
        code = max((getattr(node, 'exit_code', 0) for node in nodes), default=0)
    except (StartupError, ValueError) as error:
        rclpy.logging.get_logger(logger_name).error(f'not starting: {error}')
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for node in nodes:
            if hasattr(node, 'on_shutdown') and rclpy.ok():
                node.on_shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
