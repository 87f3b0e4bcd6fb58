"""``ros2 run ami_swarm mocap_bridge``: the motion-capture system's stand-in (or adapter).

Input (``source``):
- ``sim``: ``/sim/ground_truth`` (PoseArray, index = robot id).
- ``pose_array``: a tracker's PoseArray on ``input_topic``; entry k is robot ``body_ids[k]``.
- ``pose_stamped``: one PoseStamped topic per body, ``input_topics[k]`` is robot ``body_ids[k]``.

Output: ``/mocap/poses`` (PoseArray, frame ``world``, index = robot id) and, if
``per_robot_poses``, ``/robot_<i>/pose`` (PoseStamped). A robot with no pose in a frame (not
tracked yet, or a simulated dropout) has NaN position and orientation in ``/mocap/poses`` and
no ``/robot_<i>/pose`` message. Stamps are honest: the capture time of the input (the oldest
input stamp among the bodies of a frame), never the publish time.

``mode``: ``auto`` (default) follows the sim when ``source`` is ``sim``: passthrough while the
sim's latched ``/sim/mode`` says ``lockstep`` (a lockstep sim's clock stands still until the
robots answer, so a timer on it would never fire) and until it is known, sampled when it says
``realtime``; with a real tracker it is sampled. ``sampled`` publishes at ``rate_hz`` on the
node's clock the latest input, with
``position_noise_m`` / ``yaw_noise_rad`` Gaussian noise, each body dropped with
``dropout_prob``, delayed by ``latency_s`` (released on the next frame at or after it is due,
so latency is quantised to 1/rate_hz); ``passthrough`` publishes each input message as it
arrives (noise and dropouts apply, no latency): the lockstep choice.
"""

from __future__ import annotations

import collections

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from rclpy.time import Time
from std_msgs.msg import String

from epuck_sim import ros_common as rc
from epuck_sim.geometry import wrap_angle


class MocapBridge(Node):
    """Tracking-system model between ground truth (or a real tracker) and the robots."""

    def __init__(self, parameter_overrides=None) -> None:
        super().__init__('mocap_bridge', parameter_overrides=parameter_overrides)
        d = rc.declare
        self.num_robots = d(self, 'num_robots', 10, 'Robots in the swarm, ids 0..num_robots-1.', rc.at_least(2))
        source = d(self, 'source', 'sim', 'sim, pose_array or pose_stamped.', rc.one_of('sim', 'pose_array', 'pose_stamped'))
        input_topic = d(self, 'input_topic', rc.GROUND_TRUTH_TOPIC, 'PoseArray input (source sim or pose_array).')
        input_topics = d(self, 'input_topics', [''], 'PoseStamped inputs, one per body (source pose_stamped).')
        body_ids = d(self, 'body_ids', [-1], 'Robot id of each input body; [-1]: input index = robot id.')
        requested = d(self, 'mode', 'auto', 'auto (source sim: passthrough in lockstep, sampled in realtime; '
                      'a real tracker: sampled), sampled (rate_hz, latency) or passthrough.',
                      rc.one_of('auto', 'sampled', 'passthrough'))
        self.rate = d(self, 'rate_hz', 100.0, 'Tracking rate in sampled mode [Hz].', rc.positive)
        self.latency = d(self, 'latency_s', 0.0, 'Delay from capture to publication [s] (sampled mode).', rc.non_negative)
        self.pos_noise = d(self, 'position_noise_m', 0.0, 'Std of x and y noise [m].', rc.non_negative)
        self.yaw_noise = d(self, 'yaw_noise_rad', 0.0, 'Std of yaw noise [rad].', rc.non_negative)
        self.dropout = d(self, 'dropout_prob', 0.0, 'Probability a body is missing from a frame.',
                         lambda v: None if 0.0 <= v < 1.0 else 'must be in [0, 1)')
        seed = d(self, 'seed', 0, 'Seed of the noise and dropouts.', rc.at_least(0))
        self.per_robot = d(self, 'per_robot_poses', True, 'Also publish /robot_<i>/pose (PoseStamped).')
        self.frame_id = d(self, 'frame_id', rc.WORLD_FRAME, 'Frame of the published poses.')
        if requested == 'passthrough' and self.latency > 0.0:
            raise rc.StartupError('latency_s > 0 needs mode sampled (passthrough publishes on arrival)')
        if source == 'pose_stamped' and not any(input_topics):
            raise rc.StartupError('source pose_stamped needs input_topics')
        count = len(input_topics) if source == 'pose_stamped' else self.num_robots
        self.body_ids = list(range(count)) if list(body_ids) == [-1] else list(body_ids)
        bad = [i for i in self.body_ids if not 0 <= i < self.num_robots]
        if bad or len(set(self.body_ids)) != len(self.body_ids):
            raise rc.StartupError(f'body_ids {self.body_ids} must be distinct robot ids in 0..{self.num_robots - 1}')
        if source == 'pose_stamped' and len(self.body_ids) != len(input_topics):
            raise rc.StartupError('body_ids and input_topics must have the same length')

        self.rng = np.random.default_rng(seed)
        self.poses = np.full((self.num_robots, 3), np.nan)  # latest input, world frame
        self.stamps = np.full(self.num_robots, np.nan)  # capture stamp [s] per robot
        self.queue: collections.deque = collections.deque()  # (due time [s], poses, stamp [s])
        self.pub = rc.publisher(self, PoseArray, rc.MOCAP_TOPIC, rc.POSE_QOS)
        self.robot_pubs = [rc.publisher(self, PoseStamped, f'/robot_{i}/pose', rc.POSE_QOS)
                           for i in range(self.num_robots)] if self.per_robot else []
        if source == 'pose_stamped':
            self.subs = [rc.subscription(self, PoseStamped, topic, lambda m, i=i: self._on_body(i, m), rc.POSE_QOS)
                         for i, topic in zip(self.body_ids, input_topics)]
        else:
            self.subs = [rc.subscription(self, PoseArray, input_topic, self._on_array, rc.POSE_QOS)]
        self.source, self.mode, self.timer = source, '', None
        self.follow_sim = requested == 'auto' and source == 'sim'
        if self.follow_sim:
            self.mode_latch = rc.BackedLatch(self, String, rc.SIM_MODE_TOPIC, rc.is_sim,
                                             f'the sim (the node that publishes {rc.GROUND_TRUTH_TOPIC})',
                                             self._on_sim_mode)
        self._set_mode('passthrough' if self.follow_sim else 'sampled' if requested == 'auto' else requested)

    def _set_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        if mode == 'sampled' and self.timer is None:
            self.timer = self.create_timer(1.0 / self.rate, self._on_timer)
        elif mode == 'passthrough' and self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        if mode == 'passthrough' and self.latency > 0.0:
            self.get_logger().warn('latency_s is not modelled in passthrough mode (a lockstep sim)')
        self.get_logger().info(f'{self.source} -> {rc.MOCAP_TOPIC}, {self.mode}'
                               + (f' at {self.rate} Hz, latency {self.latency} s' if mode == 'sampled' else '')
                               + (' (following /sim/mode)' if self.follow_sim else ''))

    def _on_sim_mode(self, msg: String) -> None:
        if msg.data not in ('lockstep', 'realtime'):
            self.get_logger().warn(f'{rc.SIM_MODE_TOPIC} says {msg.data!r}; keeping {self.mode}')
            return
        self._set_mode('passthrough' if msg.data == 'lockstep' else 'sampled')

    def _on_array(self, msg: PoseArray) -> None:
        if len(msg.poses) != len(self.body_ids):
            self.get_logger().warn(f'input has {len(msg.poses)} poses, expected {len(self.body_ids)}; ignored',
                                   throttle_duration_sec=2.0)
            return
        self.poses[self.body_ids] = rc.poses_from_msg(msg.poses)
        self.stamps[self.body_ids] = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        if self.mode == 'passthrough':
            self._emit(self._sample())

    def _on_body(self, robot_id: int, msg: PoseStamped) -> None:
        self.poses[robot_id] = rc.poses_from_msg([msg.pose])[0]
        self.stamps[robot_id] = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        if self.mode == 'passthrough':
            self._emit(self._sample())

    def _sample(self) -> tuple[np.ndarray, float]:
        poses = self.poses.copy()
        if self.pos_noise > 0.0 or self.yaw_noise > 0.0:
            scale = np.array([self.pos_noise, self.pos_noise, self.yaw_noise])
            poses += self.rng.normal(size=poses.shape) * scale
            poses[:, 2] = wrap_angle(poses[:, 2])
        if self.dropout > 0.0:
            poses[self.rng.random(self.num_robots) < self.dropout] = np.nan
        tracked = np.all(np.isfinite(poses), axis=1)
        stamp = float(np.min(self.stamps[tracked])) if tracked.any() else float('nan')
        return poses, stamp

    def _on_timer(self) -> None:
        if np.all(np.isnan(self.stamps)):
            self.get_logger().warn('no tracker data yet', throttle_duration_sec=5.0)
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        self.queue.append((now + self.latency, *self._sample()))
        while self.queue and self.queue[0][0] <= now + 1e-9:
            _, poses, stamp = self.queue.popleft()
            self._emit((poses, stamp))

    def _emit(self, sample: tuple[np.ndarray, float]) -> None:
        poses, stamp_s = sample
        if not np.isfinite(stamp_s):
            return
        stamp = Time(nanoseconds=round(stamp_s * 1e9)).to_msg()
        msg = rc.pose_array(poses, stamp, self.frame_id)
        self.pub.publish(msg)
        for robot_id, pub in enumerate(self.robot_pubs):
            if np.isfinite(poses[robot_id]).all():
                out = PoseStamped()
                out.header = msg.header
                out.pose = msg.poses[robot_id]
                pub.publish(out)


def main(args=None) -> int:
    return rc.run_nodes(lambda: [MocapBridge()], args=args, logger_name='mocap_bridge')


if __name__ == '__main__':
    raise SystemExit(main())
