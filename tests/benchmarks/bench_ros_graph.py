"""Benchmarks of the ROS graph (print numbers, assert nothing). Run: make bench-ros [ARGS="10 30 50"]

Each measurement runs the ``robots`` process twice in the same invocation: ``new`` (default:
one pose subscription per process, decoded once, batched inference, EventsExecutor) and
``per-node`` (``fan_out:=false executor:=single``: every robot node subscribes, decodes and infers
on its own, on rclpy's SingleThreadedExecutor, as before), and prints their ratio.

1. Latency from a mocap pose's stamp to the matching command's arrival, 10 robots in one
   ``robots`` process: this script plays a 100 Hz tracker (wall-clock stamps) and receives every
   ``/robot_i/cmd_vel``; a command is matched to the newest pose published before it arrived
   (robots act on the first pose of each control period). CPU is the robots process's. ``floor``
   replaces the robots process by a bare node that answers every 10th pose array with zero
   Twists at once: what DDS, rclpy and the scheduler of this machine cost on their own.
2. Real time: the full graph (realtime sim, sampled mocap bridge at 100 Hz, 10 Hz control, one
   ``robots`` process) for 10, 30 and 50 robots; late = a control period in which a robot's command
   did not reach the sim. CPU (all processes, % of one core) and resident memory are reported.

The machine's load average is printed first: other processes share the cores.
"""

from __future__ import annotations

import json
import os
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
MODES = {'new': {}, 'per-node': {'fan_out': False, 'executor': 'single'}}
"""``robots`` host parameters of the two variants compared."""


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


def latency(tmp, mode, seconds=10.0, num_robots=10):
    import rclpy
    from geometry_msgs.msg import PoseArray, Twist

    from epuck_sim import ros_common as rc

    victim, _ = make_artifacts(tmp / f'lat{num_robots}', num_robots)
    ids = list(range(num_robots))
    if mode == 'floor':
        proc = subprocess.Popen([sys.executable, __file__, '--echo', str(num_robots)], env=ros_env(DOMAIN),
                                start_new_session=True)
    else:
        host = [arg for name, value in MODES[mode].items() for arg in ('-p', f'{name}:={str(value).lower()}')]
        proc = start('ami_swarm', 'robots', ['-p', f'robot_ids:={ids}', '-p', f'num_robots:={num_robots}', '-p',
                                             f'policy:={victim}', '-p', 'claim_check_s:=0.0', *host], DOMAIN)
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
    executor = rc.make_executor('events')
    executor.add_node(node)
    try:
        while node.count_subscribers(rc.MOCAP_TOPIC) < 1 or any(node.count_publishers(rc.cmd_vel_topic(i)) < 1 for i in ids):
            executor.spin_once(timeout_sec=0.1)
        end, next_pub = time.time() + seconds + 2.0, time.time()
        cpu0, t0 = None, 0.0
        while time.time() < end:
            if cpu0 is None and time.time() > end - seconds:
                cpu0, t0 = cpu_and_rss([proc.pid])[0], time.time()
            if time.time() >= next_pub:
                stamp = time.time()
                pub.publish(rc.pose_array(poses, rclpy.time.Time(nanoseconds=int(stamp * 1e9)).to_msg()))
                sent.append(stamp)
                next_pub += 0.01
            executor.spin_once(timeout_sec=max(0.0, min(0.002, next_pub - time.time())))
        cpu = 100.0 * (cpu_and_rss([proc.pid])[0] - cpu0) / (time.time() - t0)
        values = np.array(lat[num_robots * 20:]) * 1e3  # drop the first 2 s
        result = {'p50': np.nanpercentile(values, 50), 'p99': np.nanpercentile(values, 99), 'cpu': cpu}
        print(f'latency {mode:8s} {num_robots} robots in one process, 100 Hz tracker: {len(values)} commands '
              f'(expected {int(seconds * 10 * num_robots)}), p50 {result["p50"]:.2f} ms, p99 {result["p99"]:.2f} ms, '
              f'max {np.nanmax(values):.2f} ms, robots process CPU {cpu:.0f} % of one core', flush=True)
        return result
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        node.destroy_node()
        rclpy.try_shutdown()


def realtime(tmp, num_robots, mode, seconds=20.0):
    victim, adversary = make_artifacts(tmp / f'rt{num_robots}', num_robots)
    stats = tmp / f'stats{num_robots}_{mode}.json'
    config = {
        '/**': {'ros__parameters': {'num_robots': num_robots, 'use_sim_time': True}},
        '/launch_swarm': {'ros__parameters': {'adversary_id': 0, 'victims_per_process': num_robots,
                                              'ready_timeout_s': 120.0}},
        '/sim': {'ros__parameters': {'mode': 'realtime', 'episode_steps': 100000, 'stats_path': str(stats)}},
        '/mocap_bridge': {'ros__parameters': {'mode': 'sampled', 'rate_hz': 100.0, 'per_robot_poses': False}},
        '/**/robot': {'ros__parameters': {'policy': str(victim)}},
        '/**/adversary': {'ros__parameters': {'policy': str(adversary)}},
        '/robots_0': {'ros__parameters': MODES[mode]},
    }
    path = tmp / f'swarm{num_robots}_{mode}.yaml'
    path.write_text(yaml.safe_dump(config))
    log = tmp / f'launch{num_robots}_{mode}.log'
    proc = subprocess.Popen([executable('ami_swarm', 'launch_swarm'), '--config', str(path)], env=ros_env(DOMAIN),
                            stdout=open(log, 'w'), stderr=subprocess.STDOUT, start_new_session=True)  # noqa: SIM115
    try:
        while 'swarm ready' not in log.read_text():
            if proc.poll() is not None:
                raise RuntimeError(log.read_text())
            time.sleep(0.2)
        time.sleep(2.0)
        pids = process_tree(proc.pid)
        cpu0 = {pid: cpu_and_rss([pid])[0] for pid in pids}
        t0 = time.time()
        time.sleep(seconds)
        elapsed = time.time() - t0
        per_process = {}
        for pid in pids:
            name = Path(Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')[1].decode()).name
            per_process[name] = per_process.get(name, 0.0) + 100.0 * (cpu_and_rss([pid])[0] - cpu0[pid]) / elapsed
        cpu, rss = sum(per_process.values()), cpu_and_rss(pids)[1]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    result = json.loads(stats.read_text())
    late = 100.0 * sum(result['late_periods']) / max(1, result['periods_checked'] * num_robots)
    print(f'realtime {mode:8s} {num_robots} robots: {result["steps"]} periods, late commands {late:.2f} %, '
          f'CPU {cpu:.0f} % of one core, RSS {rss / 2**20:.0f} MiB (all processes); CPU by process: '
          + ', '.join(f'{name} {value:.0f} %' for name, value in sorted(per_process.items())), flush=True)
    return {'late': late, 'cpu': cpu, 'rss': rss / 2**20}


def echo(num_robots):
    """The latency floor: one process, no policy, that answers every 10th pose array with zero Twists."""
    import rclpy
    from geometry_msgs.msg import PoseArray, Twist

    from epuck_sim import ros_common as rc

    rclpy.init()
    node = rclpy.create_node('echo')
    pubs = [node.create_publisher(Twist, rc.cmd_vel_topic(i), rc.COMMAND_QOS) for i in range(num_robots)]
    received = [0]
    zero = Twist()

    def on_poses(_data):
        received[0] += 1
        if received[0] % 10 == 0:
            for pub in pubs:
                pub.publish(zero)

    node.create_subscription(PoseArray, rc.MOCAP_TOPIC, on_poses, rc.POSE_QOS, raw=True)
    executor = rc.make_executor('events')
    executor.add_node(node)
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    rclpy.try_shutdown()


def ratio(old, new):
    if new > 0:
        return f'{old / new:.1f}x'
    return 'both zero' if old == 0 else 'new is zero'


def main() -> None:
    if sys.argv[1:2] == ['--echo']:
        echo(int(sys.argv[2]))
        return
    sizes = [int(a) for a in sys.argv[1:]] or [10, 30, 50]
    print(f'load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} on {os.cpu_count()} '
          'cores', flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        latency(Path(tmp), 'floor')
        old, new = (latency(Path(tmp), mode) for mode in ('per-node', 'new'))
        print(f'latency per-node / new: p50 {ratio(old["p50"], new["p50"])}, p99 {ratio(old["p99"], new["p99"])}, '
              f'CPU {ratio(old["cpu"], new["cpu"])}')
        for n in sizes:
            old, new = (realtime(Path(tmp), n, mode) for mode in ('per-node', 'new'))
            print(f'realtime {n} robots per-node / new: late {ratio(old["late"], new["late"])}, '
                  f'CPU {ratio(old["cpu"], new["cpu"])}, RSS {ratio(old["rss"], new["rss"])}')
    print(f'load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}')


if __name__ == '__main__':
    main()
