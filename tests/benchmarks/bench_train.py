"""Training throughput: every trainer end to end, against the bare simulator, in the same run (prints, asserts nothing).

    make bench-train [ARGS='--iterations 2 --methods ami gleave']

For MAPPO victims and each attack method, with the paper's settings (32 arenas x 1000 steps per
rollout, 5 epochs, 40 minibatches) and the trainers' defaults for parallelism (2 simulation
workers, 2 torch threads), it runs ``--iterations`` iterations in a scratch folder and reads the
run's own ``metrics.csv``: end-to-end env-steps/s (rollout and update), the rollout's rate, and
the update's seconds per iteration. Beside them it prints the bare ``RendezvousEnv`` rate of the
same 32 arenas with the same workers, measured in this run, under two contact loads: random
actions (robots spread out) and the shipped victims' mean actions (the swarm gathers, as during
attack training: the robots touch and PyBullet's steps cost about twice as much); and the ratio
of each rollout to the bare env under its own load (the victims' for the attacks, random for
MAPPO from scratch). The machine's load average is printed first: other processes share
the cores. ``--profile METHOD`` adds the top functions (cProfile, cumulative) of one iteration.
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from ami_swarm.policy_runtime import shipped_policy  # noqa: E402
from epuck_sim.env import RendezvousEnv  # noqa: E402
from training import train_attack, train_victims  # noqa: E402

ARENAS, STEPS = 32, 1000
TARGETS = {'mappo': 5000, 'ami': 6000, 'gleave': 8000}
"""End-to-end env-steps/s targets of the throughput issue (one run on both cores)."""


def bare_env_rate(num_workers: int, seconds: float, victims_policy: bool = False) -> float:
    """env-steps/s of RendezvousEnv alone, 32 arenas, as a rollout steps them.

    Random actions for ``seconds`` (the robots spread out); or, with ``victims_policy``, one whole
    1000-step episode from reset in which robots 1-9 sample the shipped victims' actions and robot 0
    acts at random: the contact load of an attack rollout, without the adversary's networks (one
    victim forward pass per step, about 0.13 ms of it, is included).
    """
    import torch

    from training.attack.victims import FrozenVictims

    env = RendezvousEnv(ARENAS, num_robots=10, seed=0, num_workers=num_workers, adversary_id=0, episode_steps=STEPS)
    rng = np.random.default_rng(0)
    random_actions = rng.uniform(-1.0, 1.0, size=(64, ARENAS, 10, 2))
    obs = env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    if victims_policy:
        victims = FrozenVictims(shipped_policy('victim'), 10, env.config.control_period_s)
        torch.manual_seed(0)
        torch.set_num_threads(1)  # as the trainers' rollouts do: the workers keep the cores
        for steps in range(1, STEPS + 1):
            actions = victims.sample(torch.from_numpy(obs)).numpy()
            actions[:, 0] = random_actions[steps % 64, :, 0]
            obs, *_ = env.step(actions)
            env.state()
    else:
        while time.perf_counter() - start < seconds:
            env.step(random_actions[steps % 64])
            env.state()
            steps += 1
    rate = steps * ARENAS / (time.perf_counter() - start)
    env.close()
    return rate


def run_trainer(name: str, iterations: int, folder: Path) -> list[dict]:
    """Run ``iterations`` of a trainer (``mappo`` or an attack method); the rows of its metrics.csv."""
    budget = iterations * ARENAS * STEPS
    run_dir = folder / name
    if name == 'mappo':
        train_victims.main(train_victims.Args(run_dir=run_dir, total_env_steps=budget))
    else:
        train_attack.main(train_attack.Args(method=name, run_dir=run_dir, total_env_steps=budget, eval_episodes=2))
    with open(run_dir / 'metrics.csv', newline='') as handle:
        return list(csv.DictReader(handle))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--iterations', type=int, default=2)
    parser.add_argument('--methods', nargs='+', default=['mappo', 'ami', 'gleave', 'wu', 'guo', 'gma'])
    parser.add_argument('--env-seconds', type=float, default=5.0, help='how long the bare env is stepped')
    parser.add_argument('--profile', default=None, help='a method to profile for one iteration (cProfile)')
    args = parser.parse_args(argv)
    print(f'load average {" ".join(f"{v:.2f}" for v in os.getloadavg())} on {os.cpu_count()} cores')
    bare = {workers: bare_env_rate(workers, args.env_seconds) for workers in (2, 1)}
    gathered = bare_env_rate(2, args.env_seconds, victims_policy=True)
    print(f'bare RendezvousEnv, {ARENAS} arenas: random actions {bare[2]:,.0f} env-steps/s with 2 workers, '
          f'{bare[1]:,.0f} with 1; an episode of the shipped victims (robot 0 random) {gathered:,.0f} with 2 workers')
    header = (f'{"run":8}{"end to end":>14}{"rollout":>12}{"update [s/it]":>15}{"bare env (same load)":>22}'
              f'{"rollout / bare":>16}   target')
    lines = [header]
    with tempfile.TemporaryDirectory(prefix='bench_train_') as tmp:
        for name in args.methods:
            rows = run_trainer(name, args.iterations, Path(tmp))
            iteration_s = np.array([float(r['time/iteration_s']) for r in rows])
            rollout_rate = np.array([float(r['time/env_steps_per_s']) for r in rows])
            rollout_s = ARENAS * STEPS / rollout_rate
            end_to_end = ARENAS * STEPS / iteration_s.mean()
            target = TARGETS.get(name)
            floor = bare[2] if name == 'mappo' else gathered
            lines.append(f'{name:8}{end_to_end:>14,.0f}{rollout_rate.mean():>12,.0f}'
                         f'{(iteration_s - rollout_s).mean():>15.1f}{floor:>22,.0f}'
                         f'{rollout_rate.mean() / floor:>16.2f}'
                         f'   {(f"{target:,}" + (" met" if end_to_end >= target else " not met")) if target else "—"}')
            print(lines[-1], flush=True)
        if args.profile:
            profiler = cProfile.Profile()
            profiler.enable()
            run_trainer(args.profile, 1, Path(tmp) / 'profile')
            profiler.disable()
            print(f'\nprofile of one {args.profile} iteration (cumulative, top 20):')
            pstats.Stats(profiler).sort_stats('cumulative').print_stats(20)
    print('\n' + '\n'.join(lines))
    print(f'load average {" ".join(f"{v:.2f}" for v in os.getloadavg())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
