"""The victim trainer through its real entry point, with a tiny budget."""

import csv
import subprocess
import sys

import pytest
import torch

from training.train_victims import Args

TINY = dict(total_env_steps=2 * 2 * 50, num_envs=2, episode_steps=50, num_robots=4, num_workers=1, torch_threads=1)


def tiny_args(run_dir, **extra):
    from training.ppo import PPOConfig
    return Args(run_dir=run_dir, ppo=PPOConfig(num_minibatches=4, epochs=2), **{**TINY, **extra})


def test_help_documents_the_options():
    out = subprocess.run([sys.executable, '-m', 'training.train_victims', '--help'], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0
    for option in ('--total-env-steps', '--ppo.actor-lr', '--resume', '--export-to', '--tracking-position-noise-m'):
        assert option in out.stdout


def test_smoke_run_through_the_cli(tmp_path):
    cmd = [sys.executable, '-m', 'training.train_victims', '--run-dir', str(tmp_path / 'run'), '--total-env-steps', '200',
           '--num-envs', '2', '--episode-steps', '50', '--num-robots', '4', '--num-workers', '2',
           '--ppo.num-minibatches', '4', '--export-to', str(tmp_path / 'policy'), '--eval-episodes', '2']
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = list(csv.DictReader(open(tmp_path / 'run' / 'metrics.csv')))
    assert [int(r['iteration']) for r in rows] == [0, 1]
    assert (tmp_path / 'run' / 'learning_curve.png').stat().st_size > 1000
    assert (tmp_path / 'policy' / 'policy.pt').exists()
    assert 'kinematic' in open(tmp_path / 'policy' / 'policy.json').read()


def train(run_dir, *extra):
    """One tiny run in a fresh process (bitwise reproducibility is promised per process)."""
    cmd = [sys.executable, '-m', 'training.train_victims', '--run-dir', str(run_dir), '--num-envs', '2',
           '--episode-steps', '50', '--num-robots', '4', '--num-workers', '1', '--torch-threads', '1',
           '--ppo.num-minibatches', '4', '--ppo.epochs', '2', *extra]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return torch.load(run_dir / 'actor.pt', weights_only=True)


def test_equal_seeds_give_identical_runs(tmp_path):
    a = train(tmp_path / 'a', '--total-env-steps', '200')
    b = train(tmp_path / 'b', '--total-env-steps', '200')
    c = train(tmp_path / 'c', '--total-env-steps', '200', '--seed', '2')
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    assert (tmp_path / 'a' / 'metrics.csv').read_text().splitlines()[1].split(',')[:5] == \
        (tmp_path / 'b' / 'metrics.csv').read_text().splitlines()[1].split(',')[:5]


def test_resume_after_interruption_matches_an_uninterrupted_run(tmp_path):
    full = train(tmp_path / 'full', '--total-env-steps', '300')
    train(tmp_path / 'cut', '--total-env-steps', '100')
    cut = train(tmp_path / 'cut', '--total-env-steps', '300', '--resume')
    assert all(torch.equal(full[k], cut[k]) for k in full)
    rows = list(csv.DictReader(open(tmp_path / 'cut' / 'metrics.csv')))
    assert [int(float(r['iteration'])) for r in rows] == [0, 1, 2]


@pytest.mark.parametrize('extra, message', [
    (dict(total_env_steps=10), 'less than one rollout'),
    (dict(num_workers=5), 'num_workers'),
    (dict(seed=-1), 'seed'),
])
def test_impossible_configs_are_rejected(tmp_path, extra, message):
    with pytest.raises(ValueError, match=message):
        tiny_args(tmp_path, **extra)
