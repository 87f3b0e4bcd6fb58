"""The README's "node by node" recipe: each node its own process, started with exactly the README's
parameters (the shipped policies, ten robots), runs a lockstep and a realtime episode to the end
with every robot driving; a graph whose robots are on the wrong clock is reported, not a silent
"complete" episode (domains 107-109).
"""

from __future__ import annotations

import os

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import Twist  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_support import OVERSUBSCRIBED, processes, ros_context, spin_until, start, wait_exit  # noqa: E402

from epuck_sim import ros_common as rc  # noqa: E402

ROBOTS = ('ami_swarm', 'robots', ['-p', 'robot_ids:=[1,2,3,4,5,6,7,8,9]', '-p', 'use_sim_time:=true'])
ADVERSARY = ('ami_swarm', 'adversary', ['-r', '__ns:=/robot_0', '-p', 'use_sim_time:=true'])
BRIDGE = ('ami_swarm', 'mocap_bridge', ['-p', 'use_sim_time:=true'])
SIM = ('epuck_sim', 'sim', ['-p', 'episode_steps:=300', '-p', 'exit_on_done:=true'])
"""The README's commands (section "Node by node"), as ``ros2 run <package> <executable> --ros-args <args>``."""


def without_sim_time(args: list[str]) -> list[str]:
    """``args`` without the pair ``-p use_sim_time:=true``."""
    at = args.index('use_sim_time:=true')
    return args[:at - 1] + args[at + 1:]


def run_node_by_node(tmp_path, domain: int, sim_extra: list[str], use_sim_time: bool = True, timeout_s: float = 120):
    """Start the README's nodes one by one, the sim last; returns (sim exit code, sim log, commands per robot)."""
    commands: dict[int, list[tuple[float, float]]] = {i: [] for i in range(10)}
    logs = {}
    with ros_context(domain), processes() as started:
        tester = rclpy.create_node('cmd_vel_watch')
        for i in range(10):
            tester.create_subscription(Twist, rc.cmd_vel_topic(i), lambda m, i=i: commands[i].append(
                (m.linear.x, m.angular.z)), rc.COMMAND_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(tester)
        for package, name, args in (ROBOTS, ADVERSARY, BRIDGE):
            if not use_sim_time:
                args = without_sim_time(args)
            logs[name] = tmp_path / f'{name}.log'
            started.append(start(package, name, args, domain, log=logs[name]))
        # as a user starting the sim last does: once every node is up (each robot's cmd_vel and the bridge in the graph)
        spin_until(executor, lambda: all(tester.count_publishers(rc.cmd_vel_topic(i)) for i in range(10))
                   and tester.count_subscribers(rc.GROUND_TRUTH_TOPIC), 60, 'every node up')
        logs['sim'] = tmp_path / 'sim.log'
        sim = start(SIM[0], SIM[1], [*SIM[2], *sim_extra], domain, log=logs['sim'])
        started.append(sim)
        spin_until(executor, lambda: sim.poll() is not None, timeout_s, 'the sim to end its episode')
        code = wait_exit(sim, 5)
        tester.destroy_node()
    return code, {name: log.read_text() for name, log in logs.items()}, commands


def moving_share(commands) -> dict[int, float]:
    return {i: sum(1 for v, w in c if v or w) / max(len(c), 1) for i, c in commands.items()}


@pytest.mark.parametrize(('mode', 'domain'), [('lockstep', 107), ('realtime', 108)])
def test_the_readme_node_by_node_recipe_runs_an_episode_to_the_end(tmp_path, mode, domain):
    extra = [] if mode == 'lockstep' else ['-p', 'mode:=realtime', '-p', 'episode_steps:=100']
    code, logs, commands = run_node_by_node(tmp_path, domain, extra)
    assert code == 0, logs['sim']
    steps = 300 if mode == 'lockstep' else 100
    assert f'episode done after {steps} steps' in logs['sim'], logs['sim']
    # realtime: the sim's clock runs from its start, and each robot first drives once it has discovered
    # the sim (one to three seconds here); lockstep waits for every robot
    most = 0.8 if mode == 'lockstep' else 0.5
    share = moving_share(commands)
    if mode == 'realtime' and os.environ.get(OVERSUBSCRIBED):
        # a wall-clock episode on an oversubscribed machine: how much of it the robots catch is not a
        # property of the graph (the robots process alone takes seconds to import); that they drive is
        most = 0.0
    assert all(len(c) >= most * steps for c in commands.values()), {i: len(c) for i, c in commands.items()}
    assert min(share.values()) > most, f'share of non-zero commands per robot: {share}'
    assert 'answered only with zero velocity' not in logs['sim']
    for name, text in logs.items():
        assert 'Traceback' not in text and 'was given' not in text, f'{name}:\n{text}'


def test_robots_on_the_wrong_clock_are_named_not_a_silent_complete_episode(tmp_path):
    code, logs, commands = run_node_by_node(tmp_path, 109, ['-p', 'episode_steps:=30'], use_sim_time=False)
    assert code == 0
    assert max(moving_share(commands).values()) == 0.0, 'robots on wall time must not act on sim-time poses'
    assert 'answered only with zero velocity' in logs['sim'] and 'use_sim_time:=true' in logs['sim'], logs['sim']
    assert "behind the node's clock" in logs['robots'] and 'use_sim_time:=true' in logs['robots'], logs['robots']
