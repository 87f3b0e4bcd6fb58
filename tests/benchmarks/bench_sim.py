"""Simulator throughput: RendezvousEnv against a bare PyBullet loop over the same bodies.

Prints env-steps per second (one env-step = one control period of every robot in one arena)
for 1 and 32 environments and both backends, beside a bare loop that makes the same PyBullet
calls on the same bodies with no task code around them, measured in the same run, and the
ratio of the two. The 32-environment figure with ``num_workers=2`` uses both cores; its floor
is the bare loop run in two processes at once.

    tools/shell python tests/benchmarks/bench_sim.py [--robots 10] [--seconds 3]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numpy as np
import pybullet

from epuck_sim.env import RendezvousEnv
from epuck_sim.robot import EPUCK2


def bare_loop(backend: str, num_worlds: int, num_robots: int, seconds: float) -> float:
    """env-steps/s of the PyBullet calls alone: drive, step, read back, no task code.

    The calls are the ones the backend makes per control period: per physics substep one
    velocity command per robot (base velocity, or both wheel motors) and one stepSimulation,
    then one pose read per robot. The commands are random and precomputed as Python lists, so
    the contact load resembles the environment's under random actions and no numpy runs in the loop.
    """
    env = RendezvousEnv(num_worlds, num_robots=num_robots, backend=backend)
    env.reset()
    worlds = env._slice.worlds
    clients, bodies = worlds.clients, worlds.bodies
    rng = np.random.default_rng(1)
    speed, turn = EPUCK2.max_linear_speed_mps, EPUCK2.max_angular_speed_radps
    variants = 64
    linear = rng.uniform(-speed, speed, size=(variants, num_worlds, num_robots, 1)) * np.array([1.0, 0.0, 0.0])
    angular = rng.uniform(-turn, turn, size=(variants, num_worlds, num_robots, 1)) * np.array([0.0, 0.0, 1.0])
    linear, angular = linear.tolist(), angular.tolist()
    wheel_limit = EPUCK2.max_wheel_angular_speed_radps
    wheels = (rng.uniform(-1.0, 1.0, size=(variants, num_worlds, num_robots, 2)) * wheel_limit).tolist()
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        k = steps % variants
        for _ in range(worlds.substeps):
            for w, (client, world_bodies) in enumerate(zip(clients, bodies)):
                for r, body in enumerate(world_bodies):
                    if backend == 'kinematic':
                        pybullet.resetBaseVelocity(body, linear[k][w][r], angular[k][w][r], physicsClientId=client)
                    else:
                        pybullet.setJointMotorControlArray(
                            body, worlds.wheel_joints, pybullet.VELOCITY_CONTROL, targetVelocities=wheels[k][w][r],
                            forces=[0.05, 0.05], physicsClientId=client,
                        )
                pybullet.stepSimulation(physicsClientId=client)
        for client, world_bodies in zip(clients, bodies):
            for body in world_bodies:
                pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
        steps += 1
    elapsed = time.perf_counter() - start
    env.close()
    return steps * num_worlds / elapsed


def env_loop(backend: str, num_envs: int, num_robots: int, seconds: float, num_workers: int = 1) -> float:
    """env-steps/s of RendezvousEnv.step under uniform random actions."""
    env = RendezvousEnv(num_envs, num_robots=num_robots, backend=backend, num_workers=num_workers)
    env.reset()
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(64, num_envs, num_robots, 2))
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(actions[steps % len(actions)])
        steps += 1
    elapsed = time.perf_counter() - start
    env.close()
    return steps * num_envs / elapsed


def _bare_worker(args: tuple) -> float:
    return bare_loop(*args)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--robots', type=int, default=10)
    parser.add_argument('--seconds', type=float, default=3.0, help='measuring time per figure')
    args = parser.parse_args()
    rows = []
    for backend in ('kinematic', 'dynamic'):
        seconds = args.seconds if backend == 'kinematic' else 2.0 * args.seconds
        for num_envs in (1, 32):
            bare = bare_loop(backend, num_envs, args.robots, seconds)
            env = env_loop(backend, num_envs, args.robots, seconds)
            rows.append((backend, num_envs, 1, env, bare))
        with multiprocessing.get_context('spawn').Pool(2) as pool:
            bare_two = sum(pool.map(_bare_worker, [(backend, 16, args.robots, seconds)] * 2))
        env_two = env_loop(backend, 32, args.robots, seconds, num_workers=2)
        rows.append((backend, 32, 2, env_two, bare_two))
    print(f'\n{args.robots} robots per arena; env-steps/s (one env-step = 0.1 s of every robot in one arena)')
    print(f'{"backend":<10} {"envs":>5} {"cores":>5} {"RendezvousEnv":>14} {"bare PyBullet":>14} {"ratio":>6}')
    for backend, num_envs, cores, env, bare in rows:
        print(f'{backend:<10} {num_envs:>5} {cores:>5} {env:>14,.0f} {bare:>14,.0f} {env / bare:>6.2f}')


if __name__ == '__main__':
    main()
