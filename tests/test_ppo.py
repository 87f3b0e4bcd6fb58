"""GAE, value normalisation and the PPO losses against hand-computed answers."""

import math

import pytest
import torch

from training.ppo import (
    PPOConfig,
    ValueNorm,
    clipped_policy_loss,
    clipped_value_loss,
    compute_gae,
    huber,
    minibatch_indices,
    normalize_advantages,
)


def reference_gae(rewards, values, dones, last_value, gamma, lam):
    """Plain-Python GAE, written out term by term."""
    steps = len(rewards)
    advantages = [0.0] * steps
    for t in range(steps):
        total, discount = 0.0, 1.0
        for k in range(t, steps):
            next_value = last_value if k == steps - 1 else values[k + 1]
            delta = rewards[k] + gamma * next_value * (1 - dones[k]) - values[k]
            total += discount * delta
            if dones[k]:
                break
            discount *= gamma * lam
        advantages[t] = total
    return advantages


@pytest.mark.parametrize('gamma', [1.0, 0.99])
@pytest.mark.parametrize('lam', [1.0, 0.95, 0.0])
@pytest.mark.parametrize('dones', [[0, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 1]])
def test_gae_matches_hand_computation(gamma, lam, dones):
    rewards = [1.0, -0.5, 2.0, 0.25, -1.0]
    values = [0.3, -0.2, 0.5, 1.0, 0.1]
    last_value = 0.7
    advantages, returns = compute_gae(torch.tensor(rewards), torch.tensor(values), torch.tensor(dones, dtype=torch.float),
                                      torch.tensor(last_value), gamma, lam)
    expected = reference_gae(rewards, values, dones, last_value, gamma, lam)
    assert torch.allclose(advantages, torch.tensor(expected), atol=1e-6)
    assert torch.allclose(returns, advantages + torch.tensor(values))


def test_gae_monte_carlo_returns_with_constant_value():
    """lambda = 1 and a zero critic give discounted reward-to-go, cut at the episode end."""
    rewards = torch.tensor([1.0, 1.0, 1.0, 1.0])
    dones = torch.tensor([0.0, 1.0, 0.0, 0.0])
    _, returns = compute_gae(rewards, torch.zeros(4), dones, torch.tensor(10.0), 0.5, 1.0)
    assert torch.allclose(returns, torch.tensor([1.5, 1.0, 1.0 + 0.5 * (1.0 + 0.5 * 10.0), 1.0 + 0.5 * 10.0]))


def test_gae_batched_over_envs():
    rewards = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    advantages, _ = compute_gae(rewards, torch.zeros(2, 2), torch.zeros(2, 2), torch.zeros(2), 1.0, 1.0)
    assert torch.allclose(advantages, torch.tensor([[1.0, 2.0], [0.0, 2.0]]))


def test_value_norm_tracks_mean_and_variance():
    norm = ValueNorm(beta=0.9)
    data = torch.tensor([2.0, 4.0, 6.0, 8.0])
    for _ in range(200):
        norm.update(data)
    mean, var = norm.mean_var()
    assert float(mean) == pytest.approx(5.0, rel=1e-6)
    assert float(var) == pytest.approx(5.0, rel=1e-5)  # population variance of 2, 4, 6, 8
    x = torch.tensor([5.0, 5.0 + math.sqrt(5.0)])
    assert torch.allclose(norm.normalize(x), torch.tensor([0.0, 1.0]), atol=1e-5)
    assert torch.allclose(norm.denormalize(norm.normalize(x)), x, atol=1e-5)


def test_value_norm_debias_after_one_update_and_variance_floor():
    norm = ValueNorm()  # beta 0.99999: the debias term makes one update exact
    norm.update(torch.tensor([3.0, 3.0]))
    mean, var = norm.mean_var()
    assert float(mean) == pytest.approx(3.0, rel=1e-6)
    assert float(var) == pytest.approx(1e-2)  # zero variance floored
    fresh = ValueNorm()
    assert torch.allclose(fresh.denormalize(torch.tensor([1.0])), torch.tensor([0.1]))


def test_clipped_policy_loss_on_a_hand_made_batch():
    """Two samples, two action dims; per-dimension ratios clipped at 1 +- 0.2 and summed."""
    old = torch.zeros(2, 2)
    new = torch.log(torch.tensor([[1.5, 0.9], [0.5, 1.1]]))
    advantages = torch.tensor([1.0, -2.0])
    entropy = torch.tensor([[0.3, 0.1], [0.3, 0.1]])
    out = clipped_policy_loss(new, old, advantages, entropy, clip=0.2, entropy_coef=0.01)
    # sample 0 (A=+1): min(1.5, 1.2) + min(0.9, 0.9) = 2.1
    # sample 1 (A=-2): min(-1.0, -1.6) + min(-2.2, -2.2) = -3.8
    assert float(out.surrogate) == pytest.approx((2.1 - 3.8) / 2)
    assert float(out.entropy) == pytest.approx(0.2)
    assert float(out.loss) == pytest.approx(-(2.1 - 3.8) / 2 - 0.01 * 0.2)
    assert float(out.clip_fraction) == pytest.approx(0.5)  # 1.5 and 0.5 lie outside [0.8, 1.2]


def test_clipped_policy_loss_gradient_vanishes_outside_the_clip():
    new = torch.log(torch.tensor([[1.5]])).requires_grad_()
    out = clipped_policy_loss(new, torch.zeros(1, 1), torch.tensor([1.0]), torch.zeros(1, 1), 0.2, 0.0)
    out.loss.backward()
    assert float(new.grad) == 0.0


def test_huber_and_clipped_value_loss():
    assert torch.allclose(huber(torch.tensor([0.5, -3.0]), 1.0), torch.tensor([0.125, 2.5]))
    values = torch.tensor([1.0, 0.0])
    old = torch.tensor([0.0, 0.0])
    targets = torch.tensor([2.0, 0.1])
    # sample 0: e = 1, clipped V = 0.2 so e_clip = 1.8 -> max(0.5, 1.62) = 1.62; sample 1: 0.005
    loss = clipped_value_loss(values, old, targets, clip=0.2, huber_delta=10.0)
    assert float(loss) == pytest.approx((1.62 + 0.005) / 2)


def test_advantage_normalisation_and_minibatches():
    adv = normalize_advantages(torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert float(adv.mean()) == pytest.approx(0.0, abs=1e-6)
    assert float(adv.std()) == pytest.approx(1.0, rel=1e-4)
    parts = minibatch_indices(10, 3, torch.Generator().manual_seed(0))
    assert sorted(torch.cat(parts).tolist()) == list(range(10))
    with pytest.raises(ValueError, match='minibatches'):
        minibatch_indices(2, 3, torch.Generator())


@pytest.mark.parametrize('field, value', [('actor_lr', 0.0), ('critic_lr', -1.0), ('epochs', 0), ('gamma', 1.5),
                                          ('num_minibatches', 2.5), ('clip', float('nan')), ('entropy_coef', -0.1)])
def test_ppo_config_rejects_impossible_values(field, value):
    with pytest.raises(ValueError, match=field):
        PPOConfig(**{field: value})
