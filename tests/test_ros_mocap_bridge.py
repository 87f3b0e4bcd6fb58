"""The mocap bridge in-process: honest stamps, dropouts as NaN, latency, per-body inputs (domain 67)."""

from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseArray, PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.time import Time  # noqa: E402
from ros_support import ros_context, spin_until  # noqa: E402

from ami_swarm.mocap_bridge import MocapBridge  # noqa: E402
from epuck_sim import ros_common as rc  # noqa: E402

N = 3


def run_bridge(overrides, feed, until, what):
    with ros_context(67):
        bridge = MocapBridge(parameter_overrides=[Parameter('num_robots', value=N), *overrides])
        tester = rclpy.create_node('tester')
        got, per_robot = [], []
        tester.arrivals = []
        tester.create_subscription(PoseArray, rc.MOCAP_TOPIC, lambda m: (got.append(m), tester.arrivals.append(
            tester.get_clock().now().nanoseconds * 1e-9)), rc.POSE_QOS)
        tester.create_subscription(PoseStamped, '/robot_1/pose', per_robot.append, rc.POSE_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(bridge)
        executor.add_node(tester)
        publishers = feed(tester)
        spin_until(executor, lambda: publishers and all(tester.count_subscribers(p.topic_name) for p in publishers),
                   10, 'discovery')
        result = spin_until(executor, lambda: until(tester, bridge, publishers, got, per_robot), 10, what)
        executor.shutdown()
        bridge.destroy_node()
        tester.destroy_node()
        return result


def truth(stamp_s):
    poses = np.array([[0.1 * i, -0.2, 0.3 * i] for i in range(N)])
    return rc.pose_array(poses, Time(nanoseconds=round(stamp_s * 1e9)).to_msg())


def test_passthrough_keeps_the_capture_stamp_and_drops_bodies_as_nan():
    def feed(tester):
        return [tester.create_publisher(PoseArray, rc.GROUND_TRUTH_TOPIC, rc.POSE_QOS)]

    def until(tester, bridge, pubs, got, per_robot):
        pubs[0].publish(truth(12.5))
        return len(got) >= 20 and got

    got = run_bridge([Parameter('mode', value='passthrough'), Parameter('dropout_prob', value=0.5)], feed, until,
                     'bridged poses')
    assert all(Time.from_msg(m.header.stamp).nanoseconds == 12_500_000_000 for m in got), 'stamp = capture time'
    assert all(m.header.frame_id == 'world' for m in got)
    x = np.array([[p.position.x for p in m.poses] for m in got])
    assert np.isnan(x).any() and np.isfinite(x).any(), 'dropouts appear as NaN, the rest passes'
    np.testing.assert_allclose(x[np.isfinite(x)], np.broadcast_to([0.0, 0.1, 0.2], x.shape)[np.isfinite(x)])


def test_sampled_mode_with_latency_and_per_body_tracker_topics():
    def feed(tester):
        return [tester.create_publisher(PoseStamped, f'/tracker/b{k}', rc.POSE_QOS) for k in range(N)]

    def until(tester, bridge, pubs, got, per_robot):
        now = tester.get_clock().now()
        for k, pub in enumerate(pubs):
            msg = PoseStamped()
            msg.header.stamp = now.to_msg()
            rc.fill_pose(msg.pose, 0.5 + k, 0.0, 0.0)
            pub.publish(msg)
        return len(got) >= 5 and len(per_robot) >= 5 and (got, per_robot, tester.arrivals)

    got, per_robot, arrivals = run_bridge([
        Parameter('source', value='pose_stamped'), Parameter('input_topics', value=[f'/tracker/b{k}' for k in range(N)]),
        Parameter('body_ids', value=[2, 0, 1]), Parameter('rate_hz', value=50.0), Parameter('latency_s', value=0.05),
    ], feed, until, 'sampled poses')
    last = got[-1]
    assert [p.position.x for p in last.poses] == [1.5, 2.5, 0.5], 'body k is robot body_ids[k]'
    assert per_robot[-1].pose.position.x == 2.5
    ages = [arrival - Time.from_msg(m.header.stamp).nanoseconds * 1e-9 for m, arrival in zip(got, arrivals)]
    assert min(ages) >= 0.05, f'published no earlier than latency_s after capture, got ages {ages}'


def test_latency_is_not_allowed_in_passthrough():
    with ros_context(67), pytest.raises(rc.StartupError, match='latency_s > 0 needs mode sampled'):
        MocapBridge(parameter_overrides=[Parameter('mode', value='passthrough'), Parameter('latency_s', value=0.1)])
