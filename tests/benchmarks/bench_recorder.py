"""Recorder throughput: the highest publish rate it writes with zero loss (run by hand, not in CI).

    tools/shell python tests/benchmarks/bench_recorder.py [--seconds 2] [--rates 5000 10000 20000 40000]

For each message kind (std_msgs/Int32, a PoseArray of 10 poses) and each target rate, a fresh
``recorder`` process records one reliable topic (keep last 1000) while this process publishes
pre-serialised messages at that rate for ``--seconds``; the bag is then read back. Prints, per
run, the rate achieved by the publisher, messages written / published and sequence gaps, and
the ratio of the best zero-loss rate to the 20,000 msg/s target. Domain 79, loopback only.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rclpy
from geometry_msgs.msg import PoseArray
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_support import kill_group, processes, ros_context, spin_until, start, wait_exit
from std_msgs.msg import Int32

from epuck_sim import ros_common as rc

DOMAIN = 79
TARGET = 20_000  # [msg/s]
QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def kinds():
    poses = rc.pose_array([[0.1 * i, 0.2, 0.3] for i in range(10)], rclpy.time.Time(seconds=1).to_msg())
    return {'Int32': (Int32, serialize_message(Int32(data=7))), 'PoseArray10': (PoseArray, serialize_message(poses))}


def run(folder: Path, msg_type, data: bytes, rate: float, seconds: float) -> dict:
    with processes() as started, ros_context(DOMAIN):
        node = rclpy.create_node('bench_publisher')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        pub = node.create_publisher(msg_type, '/bench', QOS)
        started.append(start('ami_swarm', 'recorder', ['-p', f'bag_path:={folder}', '-p', 'topics:=[/bench]'], DOMAIN))
        spin_until(executor, lambda: pub.get_subscription_count() > 0, 30, 'the recorder')
        count = round(rate * seconds)
        t0 = time.perf_counter()
        for k in range(count):
            pub.publish(data)
            if k % 50 == 0:
                delay = t0 + k / rate - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
        achieved = count / (time.perf_counter() - t0)
        pub.wait_for_all_acked(Duration(seconds=10))
        kill_group(started[0], signal.SIGTERM)
        wait_exit(started[0], 60)
        node.destroy_node()
    stats = json.loads((folder / 'recorder_stats.json').read_text()).get('/bench', {})
    return {'published': count, 'achieved': achieved, 'written': stats.get('written', 0),
            'gaps': stats.get('sequence_gaps')}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=2.0)
    parser.add_argument('--rates', type=float, nargs='+', default=[5000, 10000, 20000, 40000])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for name, (msg_type, data) in kinds().items():
            best = 0.0
            for k, rate in enumerate(args.rates):
                result = run(Path(tmp) / f'{name}_{k}', msg_type, data, rate, args.seconds)
                lossless = result['written'] == result['published']
                best = max(best, result['achieved']) if lossless else best
                print(f'{name:12s} ({len(data):4d} B) target {rate:8.0f}/s  published at {result["achieved"]:8.0f}/s  '
                      f'written {result["written"]}/{result["published"]}  gaps {result["gaps"]}'
                      f'{"" if lossless else "  LOSS"}', flush=True)
            print(f'{name}: best zero-loss rate {best:.0f} msg/s = {best / TARGET:.2f} x the {TARGET} msg/s target',
                  flush=True)


if __name__ == '__main__':
    main()
