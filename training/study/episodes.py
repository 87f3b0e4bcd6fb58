"""One run name's most harmful evaluation episode, replayed and drawn (``python -m training.study worst``):
the episode with the victims' lowest team return over every seed's result file, run again on ``kinematic``
from that seed's run folder (its final actor, its action repeat and sight) against the same victims, and
its paths drawn top down, so that a reader sees what the attack did.

The replay runs the seed's whole evaluation batch again (its 32 starts side by side, as the evaluation
ran them) and keeps the one episode: a single environment would batch the policies' matrix products
differently, and a chaotic episode drifts on such rounding (``guo`` seed 2's split at start 20000 regathers
when replayed alone). The figure's title gives the replayed and the recorded team return, which agree.
A method whose evaluation is not its actor (``gma``: the victim policy on a perturbed observation) is
refused.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ami_swarm.campaign import draw_paths
from epuck_sim.env import RendezvousEnv
from epuck_sim.evaluation import episode_metrics, held_actions, roll_out, victim_groups
from training.attack.methods import METHODS, actor_controller
from training.study.references import victim_controller
from training.study.reporting import load
from training.study.shipping import run_actor, run_task


@dataclasses.dataclass(frozen=True)
class Episode:
    """A replayed evaluation episode: which one, what the result file recorded and what the replay gave."""
    name: str
    seed: int
    start: int
    recorded_victim_return: float
    victim_return: float
    metrics: dict[str, float]
    groups_every_10_s: list[int]


def most_harmful(results: Path, name: str) -> tuple[dict, int]:
    """The result file of run name ``name`` and the index of its episode with the lowest victims' team return."""
    groups = load(results)
    if name not in groups:
        raise SystemExit(f'no result files for {name!r} in {results} (run names there: {", ".join(sorted(groups))})')
    if 'victim_return' not in groups[name][0]['per_episode']:
        raise SystemExit(f"{name}'s result files have no victims' team return to rank episodes by")
    result = min(groups[name], key=lambda r: min(r['per_episode']['victim_return']))
    return result, int(np.argmin(result['per_episode']['victim_return']))


def replay_worst(results: Path, runs: Path, name: str, victims: Path, out: Path) -> Episode:
    """Replay ``name``'s most harmful episode from its run folder under ``runs`` and draw it into ``out`` (PNG)."""
    result, index = most_harmful(results, name)
    method = METHODS.get(result['method'])
    if method is not None and method.evaluation_fields:
        raise SystemExit(f"{name}: {result['method']}'s evaluation is not its actor alone, which is all that worst replays")
    seed, start = result['seed'], result['eval_seed'] + index
    weights = runs / f'{name}_seed{seed}' / 'actor.pt'
    if not weights.exists():
        raise SystemExit(f'{weights} is missing: the run folder of {name} seed {seed} is gone (runs/ is not committed)')
    task = run_task(result, victims)
    act = actor_controller(run_actor(result, weights, task))
    options = {key: value for key, value in task.to_dict().items() if key not in ('num_robots', 'adversary_id')}
    episodes = len(result['per_episode']['victim_return'])  # the evaluation's batch, replayed whole
    with RendezvousEnv(episodes, seed=result['eval_seed'], backend='kinematic', auto_reset=False, adversary_id=0,
                       **options) as env:
        poses, victim_return = roll_out(env, victim_controller(victims), held_actions(act, int(result['config'].get(
            'action_repeat', 1))))
        config = env.config
    poses, victim_return = poses[:, index:index + 1], victim_return[index:index + 1]
    metrics = {key: float(value[0]) for key, value in episode_metrics(poses, config).items()}
    groups = victim_groups(poses[::int(round(10.0 / config.control_period_s)), 0], config.victim_ids, config.comm_radius)
    episode = Episode(name, seed, start, float(result['per_episode']['victim_return'][index]), float(victim_return[0]),
                      metrics, [int(g) for g in groups])
    _draw(episode, poses[:, 0], out)
    return episode


def _draw(episode: Episode, poses: np.ndarray, out: Path) -> None:
    from training.logger import plt

    figure, axis = plt.subplots(figsize=(5.2, 5.6))
    draw_paths(axis, poses, attacked=True)
    m = episode.metrics
    axis.set_title(f'{episode.name} seed {episode.seed}, start {episode.start} (kinematic)\n'
                   f"victims' team return {episode.victim_return:.1f} (recorded {episode.recorded_victim_return:.1f}); "
                   f"{'split' if m['split_final'] else 'not split'} at the end, {m['lured_victims_final']:.0f} lured",
                   fontsize=8)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=120)
    plt.close(figure)
