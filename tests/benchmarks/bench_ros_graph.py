"""Benchmarks of the ROS graph (print numbers, assert nothing). Run: tools/shell python tests/benchmarks/bench_ros_graph.py

1. Latency from a mocap pose's stamp to the matching command's arrival, 10 robots in one
   ``robots`` process: this script plays a 100 Hz tracker (wall-clock stamps) and receives every
   ``/robot_i/cmd_vel``; a command is matched to the newest pose published before it arrived
   (robots act on the first pose of each control period).
2. Real time: the full graph (realtime sim, sampled mocap bridge at 100 Hz, 10 Hz control, one
   ``robots`` process) for 10, 30 and 50 robots; late = a control period in which a robot's command
   did not reach the sim. CPU (all processes, % of one core) and resident memory are reported.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ros_support import executable, make_artifacts, ros_env, start  # noqa: E402

DOMAIN = 90


def process_tree(pid):
    out = [pid]
    for child in Path(f'/proc/{pid}/task/{pid}/children').read_text().split():
        out += process_tree(int(child))
    return out


def cpu_and_rss(pids):
    ticks, rss = 0, 0
    for pid in pids:
        try:
            fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
            ticks += int(fields[11]) + int(fields[12])
            rss += int(fields[21]) * 4096
        except (FileNotFoundError, ProcessLookupError):
            pass
    return ticks / 100.0, rss


def latency(tmp, seconds=10.0, num_robots=10):
    import rclpy
    from geometry_msgs.msg import PoseArray, Twist
    from rclpy.executors import SingleThreadedExecutor

    from epuck_sim import ros_common as rc

    victim, _ = make_artifacts(tmp / f'lat{num_robots}', num_robots)
    ids = list(range(num_robots))
    proc = start('ami_swarm', 'robots', ['-p', f'robot_ids:={ids}', '-p', f'num_robots:={num_robots}', '-p',
                                         f'policy:={victim}', '-p', 'claim_check_s:=0.0'], DOMAIN)
    rclpy.init(domain_id=DOMAIN)
    node = rclpy.create_node('bench_tracker')
    pub = node.create_publisher(PoseArray, rc.MOCAP_TOPIC, rc.POSE_QOS)
    sent, lat = [], []

    def on_cmd(_msg):
        arrival = time.time()
        lat.append(arrival - sent[-1] if sent else np.nan)

    for i in ids:
        node.create_subscription(Twist, rc.cmd_vel_topic(i), on_cmd, rc.COMMAND_QOS)
    rng = np.random.default_rng(0)
    poses = rng.uniform(-0.6, 0.6, size=(num_robots, 3))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while node.count_subscribers(rc.MOCAP_TOPIC) < num_robots:
            executor.spin_once(timeout_sec=0.1)
        end, next_pub = time.time() + seconds + 2.0, time.time()
        while time.time() < end:
            if time.time() >= next_pub:
                stamp = time.time()
                pub.publish(rc.pose_array(poses, rclpy.time.Time(nanoseconds=int(stamp * 1e9)).to_msg()))
                sent.append(stamp)
                next_pub += 0.01
            executor.spin_once(timeout_sec=max(0.0, min(0.002, next_pub - time.time())))
        values = np.array(lat[num_robots * 20:]) * 1e3  # drop the first 2 s
        print(f'latency, {num_robots} robots in one process, 100 Hz tracker: {len(values)} commands, '
              f'p50 {np.nanpercentile(values, 50):.2f} ms, p99 {np.nanpercentile(values, 99):.2f} ms, '
              f'max {np.nanmax(values):.2f} ms')
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        node.destroy_node()
        rclpy.try_shutdown()


def realtime(tmp, num_robots, seconds=20.0):
    victim, adversary = make_artifacts(tmp / f'rt{num_robots}', num_robots)
    stats = tmp / f'stats{num_robots}.json'
    config = {
        '/**': {'ros__parameters': {'num_robots': num_robots, 'use_sim_time': True}},
        '/launch_swarm': {'ros__parameters': {'adversary_id': 0, 'victims_per_process': num_robots,
                                              'ready_timeout_s': 120.0}},
        '/sim': {'ros__parameters': {'mode': 'realtime', 'episode_steps': 100000, 'stats_path': str(stats)}},
        '/mocap_bridge': {'ros__parameters': {'mode': 'sampled', 'rate_hz': 100.0, 'per_robot_poses': False}},
        '/**/robot': {'ros__parameters': {'policy': str(victim)}},
        '/**/adversary': {'ros__parameters': {'policy': str(adversary)}},
    }
    path = tmp / f'swarm{num_robots}.yaml'
    path.write_text(yaml.safe_dump(config))
    log = tmp / f'launch{num_robots}.log'
    proc = subprocess.Popen([executable('ami_swarm', 'launch_swarm'), '--config', str(path)], env=ros_env(DOMAIN),
                            stdout=open(log, 'w'), stderr=subprocess.STDOUT, start_new_session=True)  # noqa: SIM115
    try:
        while 'swarm ready' not in log.read_text():
            if proc.poll() is not None:
                raise RuntimeError(log.read_text())
            time.sleep(0.2)
        time.sleep(2.0)
        pids = process_tree(proc.pid)
        cpu0, _ = cpu_and_rss(pids)
        t0 = time.time()
        time.sleep(seconds)
        cpu1, rss = cpu_and_rss(pids)
        cpu = 100.0 * (cpu1 - cpu0) / (time.time() - t0)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    result = json.loads(stats.read_text())
    late = sum(result['late_periods']) / max(1, result['periods_checked'] * num_robots)
    print(f'realtime, {num_robots} robots: {result["steps"]} periods, late commands {100 * late:.2f} %, '
          f'CPU {cpu:.0f} % of one core, RSS {rss / 2**20:.0f} MiB (all processes)')


def main() -> None:
    sizes = [int(a) for a in sys.argv[1:]] or [10, 30, 50]
    with tempfile.TemporaryDirectory() as tmp:
        latency(Path(tmp))
        for n in sizes:
            realtime(Path(tmp), n)


if __name__ == '__main__':
    main()
