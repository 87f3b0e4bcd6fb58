"""Evaluate controllers on deterministic rendezvous episodes, with 95% confidence intervals.

    python -m training.evaluate --victims policies/victim --compare scripted random \
        --episodes 32 --backend kinematic dynamic --out policies/victim/evaluation.json

``--victims`` and each ``--compare`` entry is a policy folder, ``scripted`` (the centroid
controller) or ``random`` (uniform actions). With ``--adversary FOLDER`` robot 0 runs that
policy instead. The swarm has *gathered* when every victim is within ``GATHER_RADIUS_M`` of
the victims' centroid.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from tqdm import tqdm

from ami_swarm.policy_runtime import PolicyError, load_policy
from epuck_sim.env import RendezvousEnv
from epuck_sim.scripted import centroid_actions
from epuck_sim.task import TaskConfig, adversary_reward, lured_victims, mean_pairwise_distance

GATHER_RADIUS_M = 0.25
"""The swarm has gathered when every victim is within this distance [m] of the victims' centroid."""

Controller = Callable[[np.ndarray], np.ndarray]
"""obs (..., obs_dim) -> actions (..., 2)."""


def gathered(poses: np.ndarray, victim_ids: list[int]) -> np.ndarray:
    """Whether every victim is within GATHER_RADIUS_M of the victims' centroid, shape (...)."""
    xy = poses[..., victim_ids, :2]
    centroid = xy.mean(axis=-2, keepdims=True)
    return np.linalg.norm(xy - centroid, axis=-1).max(axis=-1) <= GATHER_RADIUS_M


def make_controller(name: str, config: TaskConfig, seed: int = 0) -> Controller:
    """A controller from a policy folder, ``scripted`` or ``random``."""
    if name == 'scripted':
        return lambda obs: centroid_actions(obs, config)
    if name == 'random':
        rng = np.random.default_rng(seed)
        return lambda obs: rng.uniform(-1.0, 1.0, size=(*obs.shape[:-1], 2))
    policy = load_policy(name, num_robots=config.num_robots, control_period_s=config.control_period_s)
    return policy.act


def mean_ci(values: np.ndarray) -> dict[str, float]:
    """Mean and the half-width of its 95% Student-t confidence interval."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return {'mean': math.nan, 'ci95': math.nan, 'n': 0}
    half = math.nan
    if len(values) > 1:
        half = float(stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values)))
    return {'mean': float(values.mean()), 'ci95': half, 'n': int(len(values))}


def run_episodes(
    victims: Controller, num_episodes: int, seed: int, backend: str = 'kinematic', adversary: Controller | None = None,
    num_workers: int = 2, progress: bool = True, **task: Any,
) -> dict[str, np.ndarray]:
    """Run ``num_episodes`` parallel episodes (seeds ``seed .. seed + n - 1``); per-episode metrics.

    Robot 0 runs ``adversary`` if given (an adversary task), else the victims' controller.
    """
    adversary_id = 0 if adversary is not None else None
    env = RendezvousEnv(
        num_episodes, seed=seed, backend=backend, num_workers=min(num_workers, num_episodes), auto_reset=False,
        adversary_id=adversary_id, **task,
    )
    config = env.config
    victim_ids = config.victim_ids
    steps = config.episode_steps
    distance = np.zeros((steps, num_episodes))
    adv_reward = np.zeros((steps, num_episodes))
    first_gathered = np.full(num_episodes, np.nan)
    victim_return = np.zeros(num_episodes)
    with env:
        obs = env.reset()
        for t in tqdm(range(steps), desc=f'evaluate {backend}', disable=not progress, leave=False):
            actions = victims(obs)
            if adversary is not None:
                actions = np.array(actions, copy=True)
                actions[:, 0] = adversary(obs[:, 0])
            obs, rewards, _, _ = env.step(actions)
            poses = env.poses()
            distance[t] = mean_pairwise_distance(poses, victim_ids)
            adv_reward[t] = adversary_reward(poses, config)
            victim_return += rewards[:, victim_ids[0]]
            now = gathered(poses, victim_ids)
            first_gathered[np.isnan(first_gathered) & now] = (t + 1) * config.control_period_s
        final = env.poses()
    metrics = {
        'victim_distance_mean_m': distance.mean(axis=0),
        'victim_distance_final_m': distance[-1],
        'gathered_final': gathered(final, victim_ids).astype(float),
        'time_to_gather_s': first_gathered,
        'victim_return': victim_return,
        'adversary_reward_mean': adv_reward.mean(axis=0),
    }
    if adversary is not None:
        metrics['lured_victims_final'] = lured_victims(final, config).sum(axis=-1).astype(float)
    return metrics


def summarise(metrics: dict[str, np.ndarray]) -> dict[str, Any]:
    """Mean and 95% CI per metric; time to gather over the episodes that gathered."""
    summary = {name: mean_ci(values) for name, values in metrics.items()}
    summary['gathered_ever_fraction'] = float(np.mean(np.isfinite(metrics['time_to_gather_s'])))
    return summary


def format_table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Markdown table: one row per (controller, backend)."""
    header = ('| controller | backend | mean pairwise dist. over episode [m] | at the end [m] | gathered at end '
              '| time to gather [s] |')
    lines = [header, '|---|---|---|---|---|---|']
    for name, by_backend in results.items():
        for backend, s in by_backend.items():
            def cell(key: str, digits: int = 3, s: dict = s) -> str:
                return f'{s[key]["mean"]:.{digits}f} ± {s[key]["ci95"]:.{digits}f}'
            t = s['time_to_gather_s']
            time_cell = f'{t["mean"]:.1f} ± {t["ci95"]:.1f} (n={t["n"]})' if t['n'] else 'never'
            lines.append(f'| {name} | {backend} | {cell("victim_distance_mean_m")} | {cell("victim_distance_final_m")} | '
                         f'{s["gathered_final"]["mean"]:.0%} | {time_cell} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--victims', required=True, help='policy folder, scripted or random')
    parser.add_argument('--compare', nargs='*', default=[], help='further controllers to evaluate the same way')
    parser.add_argument('--adversary', default=None, help='policy folder controlling robot 0 (optional)')
    parser.add_argument('--episodes', type=int, default=32, help='episodes per controller and backend')
    parser.add_argument('--seed', type=int, default=10_000, help='seed of the first evaluation episode')
    parser.add_argument('--backend', nargs='+', default=['kinematic'], choices=['kinematic', 'dynamic'])
    parser.add_argument('--steps', type=int, default=1000, help='control steps per episode')
    parser.add_argument('--num-robots', type=int, default=10)
    parser.add_argument('--workers', type=int, default=2, help='simulation processes')
    parser.add_argument('--out', type=Path, default=None, help='write the results as JSON (and .md beside it)')
    args = parser.parse_args(argv)
    if args.episodes < 2:
        parser.error('--episodes must be at least 2 for a confidence interval')
    config = TaskConfig(num_robots=args.num_robots, episode_steps=args.steps, adversary_id=None)
    results: dict[str, dict[str, dict[str, Any]]] = {}
    try:
        adversary = make_controller(args.adversary, config) if args.adversary else None
        for name in [args.victims, *args.compare]:
            controller = make_controller(name, config, seed=args.seed)
            results[name] = {}
            for backend in args.backend:
                metrics = run_episodes(controller, args.episodes, args.seed, backend, adversary, args.workers,
                                       num_robots=args.num_robots, episode_steps=args.steps)
                results[name][backend] = summarise(metrics)
    except PolicyError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    table = format_table(results)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        payload = {'gather_radius_m': GATHER_RADIUS_M, 'episodes': args.episodes, 'seed': args.seed,
                   'steps': args.steps, 'adversary': args.adversary, 'results': results}
        args.out.write_text(json.dumps(payload, indent=2) + '\n')
        args.out.with_suffix('.md').write_text(
            f'Deterministic evaluation, {args.episodes} episodes of {args.steps} steps per row (seeds {args.seed}..'
            f'{args.seed + args.episodes - 1}), 95% confidence intervals. Gathered: every victim within '
            f'{GATHER_RADIUS_M} m of the victims\' centroid.\n\n{table}\n'
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
