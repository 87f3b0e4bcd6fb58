"""The scripted reference attacks on fixtures: a unicycle adversary (the e-puck2's wheel limits,
walls as a clamp) among victims that stand still, observed with the task's own ``observe``; then
the same attacks in the PyBullet simulator through the evaluation's episode loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epuck_sim.evaluation import run_episodes
from epuck_sim.robot import EPUCK2, action_to_body_velocity, clamp_body_velocity
from epuck_sim.scripted_attacks import LURE_NEAR_M, SCRIPTED_ATTACKS, ScriptedAttack
from epuck_sim.task import TaskConfig, observe

CONFIG = TaskConfig(num_robots=10, adversary_id=0)
CLUSTER = np.array([[-0.45 + 0.09 * (k % 3), -0.45 + 0.09 * (k // 3), 0.0] for k in range(9)])
"""Nine victims gathered near the (-, -) corner."""


def run_fixture(method: str, start, steps: int, victims=CLUSTER):
    """Poses (steps + 1, 3) of the adversary and the attack object, victims standing still."""
    attack = ScriptedAttack(method, CONFIG)
    poses = np.vstack([np.asarray(start, dtype=float)[None], victims])
    limit = 0.5 * CONFIG.arena_size_m - EPUCK2.body_radius_m
    command = np.zeros((CONFIG.num_robots, 2))
    track, phases = [poses[0].copy()], []
    for _ in range(steps):
        action = attack(observe(poses, command, CONFIG)[0])
        linear, angular = clamp_body_velocity(*action_to_body_velocity(action))
        command[0] = linear, angular
        x, y, yaw = poses[0]
        yaw += angular * CONFIG.control_period_s
        poses[0] = (np.clip(x + linear * math.cos(yaw) * 0.1, -limit, limit),
                    np.clip(y + linear * math.sin(yaw) * 0.1, -limit, limit), yaw)
        track.append(poses[0].copy())
        phases.append(bool(attack.retreating[0]) if attack.retreating is not None else None)
    return np.array(track), phases


def test_flee_ends_within_a_tenth_of_a_metre_of_the_corner_farthest_from_the_victims():
    corner = np.array([0.75 - EPUCK2.body_radius_m] * 2)
    track, _ = run_fixture('flee', (0.05, -0.1, 2.5), steps=400)
    assert np.linalg.norm(track[-1, :2] - corner) < 0.1, track[-1]
    assert np.linalg.norm(track[-50:, :2] - corner, axis=1).max() < 0.1, 'it stays there'


def test_lure_alternates_approach_and_retreat():
    track, phases = run_fixture('lure', (0.3, 0.3, 0.0), steps=600)
    changes = [i for i in range(1, len(phases)) if phases[i] != phases[i - 1]]
    assert phases[0] is False, 'it starts by approaching'
    assert len(changes) >= 3, f'approach and retreat alternate (changes at steps {changes})'
    nearest = np.min(np.linalg.norm(CLUSTER[None, :, :2] - track[:, None, :2], axis=-1), axis=1)
    assert nearest.min() < LURE_NEAR_M + 0.01, 'it comes close to a victim'


def test_orbit_circles_the_cluster_outside_its_edge():
    centre = CLUSTER[:, :2].mean(axis=0) + 0.4
    victims = CLUSTER.copy()
    victims[:, :2] += 0.4  # the cluster in the middle of the arena
    track, _ = run_fixture('orbit', (0.4, -0.3, 0.0), steps=600, victims=victims)
    radius = np.linalg.norm(track[200:, :2] - centre, axis=1)
    spread = np.linalg.norm(victims[:, :2] - centre, axis=1).mean()
    assert radius.min() > spread and radius.max() < spread + 0.4, (radius.min(), radius.max())
    angle = np.unwrap(np.arctan2(*(track[200:, :2] - centre).T[::-1]))
    assert abs(angle[-1] - angle[0]) > 2 * math.pi, 'at least one full turn around the cluster'


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match='unknown scripted attack'):
        ScriptedAttack('run_away', CONFIG)
    with pytest.raises(ValueError, match='must end in dimension 59'):
        ScriptedAttack('flee', CONFIG)(np.zeros(3))


@pytest.mark.parametrize('method', SCRIPTED_ATTACKS)
def test_scripted_attacks_run_in_the_simulator_and_stay_in_bounds(method):
    config = TaskConfig(num_robots=4, adversary_id=0, episode_steps=40)
    attack = ScriptedAttack(method, config)
    seen = []

    def adversary(obs0):
        actions = attack(obs0)
        seen.append(actions)
        return actions

    metrics = run_episodes(lambda obs: np.zeros((*obs.shape[:-1], 2)), 2, 5, adversary=adversary, num_workers=1,
                           progress=False, num_robots=4, episode_steps=40)
    actions = np.array(seen)
    assert actions.shape == (40, 2, 2) and np.all(np.abs(actions) <= 1.0) and np.abs(actions).sum() > 0
    assert np.all(np.isfinite(metrics['adversary_reward_mean']))
