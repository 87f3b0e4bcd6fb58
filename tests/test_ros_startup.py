"""Start-up safety of the installed node executables (subprocesses, domains 62-63).

Bad parameters, a robot id outside the swarm, a missing or mismatched policy, and a second
node claiming a robot each end the process with code 1 and a clear message before anything
moves; SIGINT makes a running robot publish a zero Twist and exit 0.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import Twist  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_support import make_artifacts, processes, ros_context, spin_until, start, wait_exit  # noqa: E402

from epuck_sim import ros_common as rc  # noqa: E402

N = 4


@pytest.fixture(scope='module')
def artifacts(tmp_path_factory):
    return make_artifacts(tmp_path_factory.mktemp('policies'), N)


def test_bad_configurations_exit_before_anything_moves(artifacts, tmp_path):
    victim, _ = artifacts
    cases = {
        'negative timeout': ('robot', ['-p', f'policy:={victim}', '-p', f'num_robots:={N}', '-p', 'pose_timeout_s:=-1.0'],
                             'pose_timeout_s=-1.0 is invalid'),
        'id outside the swarm': ('robot', ['-p', f'policy:={victim}', '-p', f'num_robots:={N}', '-p', 'robot_id:=7'],
                                 'robot_id=7 is invalid'),
        'wrong parameter type': ('robot', ['-p', f'policy:={victim}', '-p', 'num_robots:=four'], "parameter 'num_robots'"),
        'missing adversary': ('adversary', ['-p', f'num_robots:={N}', '-p', 'method:=nosuchmethod'],
                              'adversary_nosuchmethod does not exist'),
        'mismatched policy': ('robot', ['-p', f'policy:={victim}', '-p', 'num_robots:=5'],
                              'trained for 4 robots, this swarm has 5'),
        'victim as adversary': ('adversary', ['-p', f'policy:={victim}', '-p', f'num_robots:={N}'], 'is a victim policy'),
    }
    with ros_context(62), processes() as started:
        tester = rclpy.create_node('tester')
        moved = []
        for i in range(N):
            tester.create_subscription(Twist, rc.cmd_vel_topic(i), moved.append, rc.COMMAND_QOS)
        logs = {name: tmp_path / f'{i}.log' for i, name in enumerate(cases)}
        procs = {}
        for name, (exe, args, _) in cases.items():
            procs[name] = start('ami_swarm', exe, args, 62, log=logs[name])
            started.append(procs[name])
        executor = SingleThreadedExecutor()
        executor.add_node(tester)
        spin_until(executor, lambda: all(p.poll() is not None for p in procs.values()), 60, 'every process to exit')
        for name, (_, _, message) in cases.items():
            text = logs[name].read_text()
            assert procs[name].returncode == 1, f'{name}: exit code {procs[name].returncode}\n{text}'
            assert message in text, f'{name}: {message!r} not in\n{text}'
        assert moved == [], 'no command may be published by a node that fails to start'
        tester.destroy_node()


def test_second_claim_fails_and_sigint_publishes_zero(artifacts, tmp_path):
    """With the swarm driving, a second controller of robot 1 (its namespace, another node name) exits 1
    without ever publishing, even with no claim window at all: the peers' records name robot 1's driver,
    so finding it does not depend on how fast discovery is. SIGINT then gives the shutdown zero Twist."""
    victim, adversary = artifacts
    common = ['-p', f'num_robots:={N}', '-p', 'use_sim_time:=false']
    with ros_context(63), processes() as started:
        tester = rclpy.create_node('tester')
        commands = []
        tester.create_subscription(Twist, rc.cmd_vel_topic(1), commands.append, rc.COMMAND_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(tester)
        first = start('ami_swarm', 'robots', [*common, '-p', f'policy:={victim}', '-p',
                                              f'robot_ids:={list(range(1, N))}'], 63, log=tmp_path / 'first.log')
        started.append(first)
        started.append(start('ami_swarm', 'adversary', [*common, '-p', f'policy:={adversary}'], 63,
                             log=tmp_path / 'adversary.log'))
        spin_until(executor, lambda: commands, 30, 'the first robot to publish (zero: no poses yet)')
        second = start('ami_swarm', 'robot', [*common, '-p', f'policy:={victim}', '-p', 'robot_id:=1',
                                              '-p', 'claim_check_s:=0.0', '-r', '__ns:=/robot_1', '-r', '__node:=robot_bis'],
                       63, log=tmp_path / 'second.log')
        started.append(second)
        assert wait_exit(second, 60) == 1
        text = (tmp_path / 'second.log').read_text()
        assert 'robot 1 is already driven by another controller' in text, text
        assert 'driving' not in text.replace('already driven', ''), text
        spin_until(executor, lambda: tester.count_publishers(rc.cmd_vel_topic(1)) == 1, 10, 'the second to leave')
        count = len(commands)
        first.send_signal(signal.SIGINT)
        assert wait_exit(first, 20) == 0, (tmp_path / 'first.log').read_text()
        spin_until(executor, lambda: len(commands) > count, 5, 'the shutdown Twist')
        assert (commands[-1].linear.x, commands[-1].angular.z) == (0.0, 0.0)
        tester.destroy_node()


@pytest.mark.parametrize('name', ['robot', 'robots', 'adversary', 'mocap_bridge', 'sim'])
def test_a_node_interrupted_while_starting_exits_quietly(artifacts, tmp_path, name):
    """SIGINT while the node still imports (torch, PyBullet, rclpy): one line, no traceback, 130 (or the signal
    itself, when it came before Python's handler)."""
    log = tmp_path / f'{name}.log'
    package = 'epuck_sim' if name == 'sim' else 'ami_swarm'
    proc = start(package, name, ['-p', f'num_robots:={N}'], 64, log=log)
    maps = Path(f'/proc/{proc.pid}/maps')
    deadline = time.monotonic() + 30
    while proc.poll() is None and time.monotonic() < deadline and '_multiarray_umath' not in maps.read_text():
        time.sleep(0.005)  # polling a condition: numpy's extension is loaded, the node's imports are under way
    proc.send_signal(signal.SIGINT)
    code = wait_exit(proc, 30)
    text = log.read_text()
    assert code in (130, -signal.SIGINT, 0), text
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text
