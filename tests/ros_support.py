"""Helpers for the ROS graph tests: artifacts, isolated environments, processes, waiting.

Every ROS participant a test starts uses ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
test's own ``ROS_DOMAIN_ID``; processes start in their own process group and are killed with
it; waiting is on conditions with timeouts, never bare sleeps.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path

import torch

from epuck_sim.task import TaskConfig
from training.export import export_policy
from training.networks import GaussianActor


OVERSUBSCRIBED = 'AMI_SWARM_OVERSUBSCRIBED'
"""Set by ``tools/oversubscribe.py`` (``make test-load``): wall-clock throughput checks then only ask that robots drive."""


def make_artifacts(folder: Path, num_robots: int, seed: int = 0, **task_options) -> tuple[Path, Path]:
    """Small victim and adversary artifacts (random actors with a visible gain) on a task with ``task_options``."""
    torch.manual_seed(seed)
    task = TaskConfig(num_robots=num_robots, adversary_id=0, **task_options)
    paths = []
    for role, method in (('victim', 'mappo'), ('adversary', 'ami')):
        actor = GaussianActor(task.obs_dim, 2, hidden_dim=16, gain=1.0)
        name = 'victim' if role == 'victim' else f'adversary_{method}'
        paths.append(export_policy(actor, folder / name, role=role, method=method, task=task,
                                   training_config={'note': 'test'}, seed=seed))
    return paths[0], paths[1]


def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.update(extra)
    return env


def executable(package: str, name: str) -> str:
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix(package)) / 'lib' / package / name)


def start(package: str, name: str, ros_args: list[str], domain_id: int, log: Path | None = None, **env) -> subprocess.Popen:
    """Start an installed executable (where ``ros2 run`` looks) in its own process group."""
    out = open(log, 'w') if log else subprocess.DEVNULL  # noqa: SIM115 - closed with the process
    return subprocess.Popen([executable(package, name), '--ros-args', *ros_args], env=ros_env(domain_id, **env),
                            stdout=out, stderr=subprocess.STDOUT, start_new_session=True)


def kill_group(proc: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


@contextlib.contextmanager
def processes():
    """Collect started processes; every one's group is killed on exit, whatever happens."""
    started: list[subprocess.Popen] = []
    try:
        yield started
    finally:
        for proc in started:
            kill_group(proc)
            proc.wait(timeout=10)


@contextlib.contextmanager
def ros_context(domain_id: int):
    """rclpy's default context on ``domain_id`` (discovery limited to this host), shut down after."""
    import rclpy

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    rclpy.init(domain_id=domain_id)
    try:
        yield
    finally:
        rclpy.try_shutdown()


def spin_until(executor, condition, timeout_s: float, what: str = 'condition'):
    """Spin ``executor`` until ``condition()`` is truthy; returns it, or fails after the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        executor.spin_once(timeout_sec=0.05)
    raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')


def wait_exit(proc: subprocess.Popen, timeout_s: float) -> int:
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f'process {proc.args[0]} still running after {timeout_s} s') from None
