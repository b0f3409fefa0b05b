"""The GMM head and likelihood shared by both stages."""

from __future__ import annotations

import math

import pytest
import torch
from torch import distributions as D

from lerobot_mimicplay.policies.common.gmm import (
    GaussianMixtureHead,
    MixtureParams,
    mixture_log_prob,
    mixture_most_likely_mean,
    mixture_sample,
    mixture_sampled_mode_mean,
)


def _reference(params: MixtureParams) -> D.MixtureSameFamily:
    return D.MixtureSameFamily(
        D.Categorical(logits=params.logits), D.Independent(D.Normal(params.means, params.stds), 1)
    )


def _random_params(batch: tuple[int, ...], modes: int, dim: int, seed: int = 0) -> MixtureParams:
    g = torch.Generator().manual_seed(seed)
    return MixtureParams(
        logits=torch.randn(*batch, modes, generator=g, dtype=torch.float64),
        means=torch.randn(*batch, modes, dim, generator=g, dtype=torch.float64),
        stds=torch.rand(*batch, modes, dim, generator=g, dtype=torch.float64) + 0.05,
    )


@pytest.mark.parametrize("batch", [(7,), (3, 4)])
def test_log_prob_equals_torch_distributions(batch):
    params = _random_params(batch, modes=5, dim=30)
    target = torch.randn(*batch, 30, dtype=torch.float64)
    ours = mixture_log_prob(params, target)
    assert ours.shape == batch
    torch.testing.assert_close(ours, _reference(params).log_prob(target), rtol=1e-10, atol=1e-10)


def test_masked_log_prob_is_the_exact_marginal():
    params = _random_params((6,), modes=4, dim=9, seed=1)
    target = torch.randn(6, 9, dtype=torch.float64)
    keep = torch.tensor([0, 1, 2, 5, 8])
    mask = torch.zeros(6, 9, dtype=torch.float64)
    mask[:, keep] = 1.0
    marginal = MixtureParams(params.logits, params.means[..., keep], params.stds[..., keep])
    torch.testing.assert_close(
        mixture_log_prob(params, target, mask), _reference(marginal).log_prob(target[:, keep]), rtol=1e-10, atol=1e-10
    )


def test_fully_masked_sample_has_zero_log_likelihood():
    params = _random_params((2,), modes=3, dim=4)
    assert torch.allclose(mixture_log_prob(params, torch.randn(2, 4, dtype=torch.float64), torch.zeros(2, 4)),
                          torch.zeros(2, dtype=torch.float64))


def test_head_respects_min_std_and_tanh_means():
    torch.manual_seed(0)
    head = GaussianMixtureHead(in_dim=8, out_dim=7, num_modes=5, min_std=0.01, std_activation="softplus", tanh_means=True)
    with torch.no_grad():
        head.scales.bias.fill_(-50.0)  # softplus(-50) ~ 0: only the floor is left
        head.means.bias.fill_(10.0)
    params = head(torch.randn(3, 2, 8))
    assert params.logits.shape == (3, 2, 5) and params.means.shape == (3, 2, 5, 7)
    assert torch.all(params.stds >= 0.01) and torch.allclose(params.stds, torch.full_like(params.stds, 0.01))
    assert torch.all(params.means.abs() <= 1.0)


def test_exp_activation_and_bad_activation():
    head = GaussianMixtureHead(4, 3, 2, min_std=1e-4, std_activation="exp")
    # Zero features leave the bias: std = exp(bias) + floor (softplus(bias) + floor would differ).
    expected = torch.exp(head.scales.bias.detach()).view(2, 3) + 1e-4
    torch.testing.assert_close(head(torch.zeros(1, 4)).stds[0], expected)
    assert not torch.allclose(expected, torch.nn.functional.softplus(head.scales.bias.detach()).view(2, 3) + 1e-4)
    with pytest.raises(ValueError, match="std_activation"):
        GaussianMixtureHead(4, 3, 2, min_std=1e-4, std_activation="relu")


def test_most_likely_mean_picks_the_heaviest_mode():
    means = torch.arange(3 * 2, dtype=torch.float32).view(1, 3, 2)
    params = MixtureParams(torch.tensor([[0.0, 5.0, 1.0]]), means, torch.ones(1, 3, 2))
    assert torch.equal(mixture_most_likely_mean(params), means[:, 1])


def _two_modes_weighted_quarter_and_three_quarters() -> MixtureParams:
    """20000 copies of a 1-d mixture: mean -5 with weight 0.25, mean +5 with weight 0.75."""
    return MixtureParams(
        logits=torch.log(torch.tensor([0.25, 0.75])).expand(20000, 2),
        means=torch.tensor([[-5.0], [5.0]]).expand(20000, 2, 1),
        stds=torch.full((20000, 2, 1), 0.1),
    )


def test_sampling_follows_the_mixture():
    params = _two_modes_weighted_quarter_and_three_quarters()
    samples = mixture_sample(params, torch.Generator().manual_seed(0))
    assert samples.shape == (20000, 1)
    assert abs((samples > 0).float().mean().item() - 0.75) < 0.02


def test_sampled_mode_mean_takes_each_mode_by_its_weight_without_noise():
    params = _two_modes_weighted_quarter_and_three_quarters()
    picked = mixture_sampled_mode_mean(params, torch.Generator().manual_seed(0))
    assert picked.shape == (20000, 1)
    assert set(picked.unique().tolist()) == {-5.0, 5.0}  # exactly a mode's mean: no Gaussian noise
    assert abs((picked > 0).float().mean().item() - 0.75) < 0.02


def test_training_the_head_fits_a_bimodal_target():
    """A GMM head recovers two modes a unimodal fit would average (the reason the paper uses one)."""
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: a second thread only adds synchronisation on a busy machine
    head = GaussianMixtureHead(1, 1, num_modes=2, min_std=1e-3)
    optimizer = torch.optim.Adam(head.parameters(), lr=0.1)
    target = torch.cat([torch.full((128, 1), -1.0), torch.full((128, 1), 1.0)]) + 0.05 * torch.randn(256, 1)
    features = torch.ones(256, 1)
    for _ in range(150):
        loss = -mixture_log_prob(head(features), target).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    torch.set_num_threads(threads)
    means = head(features[:1]).means.flatten().sort().values
    assert torch.allclose(means, torch.tensor([-1.0, 1.0]), atol=0.1)
    assert loss.item() < -math.log(2.0)  # far better than a single wide Gaussian


def test_head_stays_float32_under_bf16_autocast():
    """`--policy.use_amp=true` runs the trunks in bf16; the mixture (min std 1e-4) must not."""
    torch.manual_seed(0)
    head = GaussianMixtureHead(in_dim=8, out_dim=3, num_modes=4, min_std=1e-4)
    features = torch.randn(5, 8)
    target = torch.randn(5, 3)
    expected = mixture_log_prob(head(features), target)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        params = head(features.to(torch.bfloat16))
        got = mixture_log_prob(params, target)
    assert params.means.dtype == params.stds.dtype == params.logits.dtype == torch.float32
    # Only the bf16 rounding of the *input* features differs.
    torch.testing.assert_close(got, expected, rtol=0.05, atol=0.05)
