"""A lockstep sim never waits forever, and it reports robots that only sent zeros (domain 103).

The test node plays the robots: it answers the sim's ground truth for some robots and stays
silent for others (a dead robot node, started without the launcher).
"""

from __future__ import annotations

import json

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseArray, Twist  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_support import processes, ros_context, spin_until, start, wait_exit  # noqa: E402
from std_msgs.msg import Int32MultiArray  # noqa: E402

from epuck_sim import ros_common as rc  # noqa: E402

N = 3
DOMAIN = 103


def run_sim(tmp_path, answering: list[int], steps: int = 12):
    """Run a lockstep sim whose robots ``answering`` reply with a zero Twist to every tick; the rest never reply."""
    stats, log = tmp_path / 'stats.json', tmp_path / 'sim.log'
    args = ['-p', f'num_robots:={N}', '-p', f'episode_steps:={steps}', '-p', 'lockstep_timeout_s:=1.0',
            '-p', 'exit_on_done:=true', '-p', f'stats_path:={stats}']
    halted_lists = []
    with ros_context(DOMAIN), processes() as started:
        node = rclpy.create_node('robots_stand_in')
        publishers = [node.create_publisher(Twist, rc.cmd_vel_topic(i), rc.CMD_VEL_QOS) for i in range(N)]

        def answer(_msg) -> None:
            for i in answering:
                publishers[i].publish(Twist())

        node.create_subscription(PoseArray, rc.GROUND_TRUTH_TOPIC, answer, rc.POSE_QOS)
        node.create_subscription(Int32MultiArray, '/sim/halted_robots', lambda m: halted_lists.append(list(m.data)),
                                 rc.LATCHED_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        sim = start('epuck_sim', 'sim', args, DOMAIN, log=log)
        started.append(sim)
        spin_until(executor, lambda: sim.poll() is not None, 60, 'the sim to end its episode')
        code = wait_exit(sim, 5)
        node.destroy_node()
    return code, json.loads(stats.read_text()), log.read_text(), halted_lists


def test_a_silent_robot_is_halted_and_the_episode_ends(tmp_path):
    """The episode goes on without the silent robot to its end, which then says it did not complete (exit 1)."""
    code, stats, log, halted = run_sim(tmp_path, answering=[0, 1])
    assert code == 1, log
    assert 'the episode did not complete' in log, log
    assert stats['steps'] == 12
    assert stats['halted_ticks'][2] > 0 and stats['halted_ticks'][:2] == [0, 0], stats
    assert [2] in halted, halted
    assert 'robots [2] sent no command within 1.0 s' in log, log
    # the answering robots only ever sent zero velocity: reported, with the probable cause
    assert stats['zero_commands'][:2] == stats['commands_received'][:2] and stats['zero_commands'][0] > 0, stats
    assert 'answered only with zero velocity' in log and 'use_sim_time:=true' in log, log


def test_no_robot_answering_ends_the_episode_with_an_error(tmp_path):
    code, stats, log, _ = run_sim(tmp_path, answering=[])
    assert code == 1, log
    assert stats['steps'] == 0
    assert 'no robot answered within 1.0 s' in log and '[0, 1, 2]' in log, log
