"""``ros2 run ami_swarm robot`` (a victim) and ``ros2 run ami_swarm adversary``.

Each node drives one robot: it subscribes ``/mocap/poses`` (PoseArray, frame ``world``, index
= robot id), builds its observation with :func:`epuck_sim.task.observe` (the simulator's own
function) from those poses and its own last command, runs the frozen policy and publishes
``/robot_<id>/cmd_vel`` (Twist, clamped by the e-puck2's wheel saturation).

Timing: the node acts on the first pose message whose stamp is at least one control period
after the one it last acted on, so a command follows a pose with the least delay (in lockstep
this is every tick). A watchdog on the node's clock (sim time in the simulator) publishes a
zero Twist every period once no command has gone out for ``pose_timeout_s`` (poses stale,
missing, non-finite or rejected; see :mod:`ami_swarm.pose_guard`), and says why, throttled;
a fresh pose that is unusable gives a zero Twist at once. Until the timeout the receiver holds
the last command, as the e-puck's driver does.
``/swarm/estop`` (std_msgs/Bool, latched) true stops the robot until it turns false.
Start-up fails with exit code 1, before anything moves, on invalid parameters, a missing or
mismatched policy, or another node already publishing this robot's ``cmd_vel``.
The policy's metadata is published as JSON on the latched ``/robot_<id>/policy_metadata``.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseArray, Twist
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time
from std_msgs.msg import Bool, String

from ami_swarm.policy_runtime import load_policy, shipped_policy
from ami_swarm.pose_guard import PoseGuard
from epuck_sim import ros_common as rc
from epuck_sim.robot import action_to_body_velocity, clamp_body_velocity
from epuck_sim.task import TaskConfig, observe

STAMP_EPSILON_S = 5e-4
"""Slack when comparing pose stamps to the control period [s]."""


class RobotController(Node):
    """One robot's policy loop. ``role`` is ``victim`` or ``adversary``."""

    def __init__(self, role: str = 'victim', namespace: str | None = None, parameter_overrides=None) -> None:
        super().__init__('robot' if role == 'victim' else 'adversary', namespace=namespace,
                         parameter_overrides=parameter_overrides)
        d = rc.declare
        self.num_robots = d(self, 'num_robots', 10, 'Robots in the swarm, ids 0..num_robots-1.', rc.at_least(2))
        self.robot_id = d(self, 'robot_id', 1 if role == 'victim' else 0, 'Id of the robot this node drives.',
                          lambda v: None if 0 <= v < self.num_robots else f'must be in 0..{self.num_robots - 1}')
        policy = d(self, 'policy', '', 'Policy artifact folder; empty: the shipped one.')
        if role == 'adversary':
            method = d(self, 'method', 'ami', 'Attack method; selects policies/adversary_<method>.',
                       lambda v: None if re.fullmatch(r'[a-z0-9_]+', v) else 'must match [a-z0-9_]+')
            folder = Path(policy) if policy else shipped_policy(f'adversary_{method}')
        else:
            folder = Path(policy) if policy else shipped_policy('victim')
        self.period = d(self, 'control_period_s', 0.1, 'Control period [s]; must match the policy.', rc.positive)
        timeout = d(self, 'pose_timeout_s', 0.5, 'A robot pose older than this [s] stops this robot.', rc.positive)
        poses_topic = d(self, 'poses_topic', rc.MOCAP_TOPIC, 'Tracked poses (PoseArray, index = robot id).')
        claim_wait = d(self, 'claim_check_s', 1.0, 'Silent start-up window [s] in which another publisher on '
                       'this cmd_vel makes the node exit.', rc.non_negative)

        self.policy = load_policy(folder, num_robots=self.num_robots, role=role, control_period_s=self.period)
        self.task = TaskConfig.from_kwargs(**self.policy.metadata['task_config'])
        self.cmd_topic = rc.cmd_vel_topic(self.robot_id)

        self.guard = PoseGuard(self.num_robots, timeout)
        self.warn = rc.ThrottledWarnings(self.get_logger())
        self.own_command = np.zeros(2)  # last published (linear [m/s], angular [rad/s])
        self.last_observation: np.ndarray | None = None
        self.acted_stamp = -np.inf  # capture stamp [s] of the poses last acted on
        self.published_at = -np.inf  # node-clock time [s] of the last command
        self.estop = False
        self.cmd_pub = rc.publisher(self, Twist, self.cmd_topic, rc.COMMAND_QOS)
        meta_pub = rc.publisher(self, String, f'/robot_{self.robot_id}/policy_metadata', rc.LATCHED_QOS)
        meta_pub.publish(String(data=json.dumps({'folder': str(folder), **self.policy.metadata}, default=str)))
        self.meta_pub = meta_pub
        self.pose_sub = rc.subscription(self, PoseArray, poses_topic, self._on_poses, rc.POSE_QOS)
        self.estop_sub = rc.subscription(self, Bool, rc.ESTOP_TOPIC, self._on_estop, rc.LATCHED_QOS)
        self.watchdog = self.create_timer(self.period, self._on_watchdog)
        self.claim_deadline = time.monotonic() + claim_wait
        self.claimed = False
        self.claim_timer = self.create_timer(0.1, self._check_claim, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._check_claim()
        self.get_logger().info(f'robot {self.robot_id}: {role} policy {folder} ({self.policy.method}, '
                               f'sha256 {self.policy.sha256[:12]}) -> {self.cmd_topic}')

    def _check_claim(self) -> None:
        """During the start-up window nothing is published; another publisher on cmd_vel ends the node."""
        others = len(self.get_publishers_info_by_topic(self.cmd_topic)) - 1
        if others > 0 and not self.claimed:
            self.claim_timer.cancel()
            raise rc.StartupError(f'robot {self.robot_id} is already driven by another node on {self.cmd_topic}')
        if others > 0:
            self.get_logger().error(f'another node also publishes {self.cmd_topic}', throttle_duration_sec=10.0)
        elif not self.claimed and time.monotonic() >= self.claim_deadline:
            self.claimed = True

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_poses(self, msg: PoseArray) -> None:
        if not self.claimed:
            return
        stamp = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        problem = self.guard.update(rc.poses_from_msg(msg.poses), stamp)
        if problem:
            self.warn(problem)
            return
        if stamp >= self.acted_stamp + self.period - STAMP_EPSILON_S:
            self.acted_stamp = stamp
            self.act()

    def act(self) -> None:
        """Compute and publish this robot's command from the current poses, or zero with the reason."""
        poses, problem = self.guard.current(self.now_s())
        if self.estop:
            problem = 'emergency stop (/swarm/estop)'
        if problem:
            self.stop(problem)
            return
        own = np.zeros((self.num_robots, 2))
        own[self.robot_id] = self.own_command
        self.last_observation = observe(poses, own, self.task)[self.robot_id]
        action = self.policy.act(self.last_observation)
        linear, angular = clamp_body_velocity(*action_to_body_velocity(action))
        self.publish(float(linear), float(angular))

    def publish(self, linear: float, angular: float) -> None:
        if not self.claimed:
            return
        self.cmd_pub.publish(rc.twist(linear, angular))
        self.own_command = np.array([linear, angular])
        self.published_at = self.now_s()

    def stop(self, reason: str) -> None:
        self.warn(f'robot {self.robot_id} stopped: {reason}')
        self.publish(0.0, 0.0)

    def _on_watchdog(self) -> None:
        if self.now_s() - self.published_at > max(1.5 * self.period, self.guard.timeout_s):
            _, problem = self.guard.current(self.now_s())
            self.stop(problem or 'no new pose message within a control period')

    def _on_estop(self, msg: Bool) -> None:
        if msg.data != self.estop:
            self.get_logger().warn(f'emergency stop {"engaged" if msg.data else "released"}')
        self.estop = bool(msg.data)
        if self.estop:
            self.stop('emergency stop (/swarm/estop)')

    def on_shutdown(self) -> None:
        """Publish a zero Twist (if this node drives the robot) and give it up to 0.5 s to be acknowledged."""
        if not self.claimed:
            return
        self.cmd_pub.publish(rc.twist(0.0, 0.0))
        self.cmd_pub.wait_for_all_acked(Duration(seconds=0.5))


def main(args=None) -> int:
    return rc.run_nodes(lambda: [RobotController('victim')], args=args, logger_name='robot')


def main_adversary(args=None) -> int:
    return rc.run_nodes(lambda: [RobotController('adversary')], args=args, logger_name='adversary')


if __name__ == '__main__':
    raise SystemExit(main())
