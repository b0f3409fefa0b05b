"""Gaussian-mixture heads: the paper models both the future effector trajectory (stage 1) and the
action (stage 2) with a K-mode mixture of diagonal Gaussians, because one goal can be reached in
several ways and a unimodal regression averages those ways into an invalid one.

The likelihood is written out (not via `torch.distributions`) so that it can marginalise masked
dimensions exactly: with diagonal components, dropping a dimension from every component is the
marginal of the mixture. Stage 1 needs that for trajectory points past the end of an episode or
where hand tracking was lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

STD_ACTIVATIONS = ("softplus", "exp")
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass
class MixtureParams:
    """Parameters of a batch of diagonal Gaussian mixtures: `logits` (..., K), `means`/`stds` (..., K, D)."""

    logits: Tensor
    means: Tensor
    stds: Tensor

    @property
    def num_modes(self) -> int:
        return self.logits.shape[-1]


class GaussianMixtureHead(nn.Module):
    """Linear maps from a feature vector to the parameters of a K-mode diagonal mixture over D dims.

    `min_std` is added after the positive activation so no mode can collapse to a delta (the NLL of
    a collapsed mode is unbounded below). `tanh_means` keeps means inside [-1, 1] for targets that
    are normalised to that range (stage-2 actions).
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        num_modes: int,
        min_std: float,
        std_activation: str = "softplus",
        tanh_means: bool = False,
    ) -> None:
        super().__init__()
        if std_activation not in STD_ACTIVATIONS:
            raise ValueError(f"std_activation must be one of {STD_ACTIVATIONS}, got '{std_activation}'.")
        if num_modes < 1:
            raise ValueError(f"A mixture needs at least one mode, got num_modes={num_modes}.")
        self.out_dim = out_dim
        self.num_modes = num_modes
        self.min_std = min_std
        self.std_activation = std_activation
        self.tanh_means = tanh_means
        self.logits = nn.Linear(in_dim, num_modes)
        self.means = nn.Linear(in_dim, num_modes * out_dim)
        self.scales = nn.Linear(in_dim, num_modes * out_dim)

    def forward(self, features: Tensor) -> MixtureParams:
        """Always in float32, also under mixed precision (`--policy.use_amp=true`): log-likelihoods
        with standard deviations down to `min_std` (1e-4 in the planner) do not survive bfloat16."""
        with torch.autocast(device_type=features.device.type, enabled=False):
            return self._params(features.float())

    def _params(self, features: Tensor) -> MixtureParams:
        lead = features.shape[:-1]
        means = self.means(features).view(*lead, self.num_modes, self.out_dim)
        if self.tanh_means:
            means = torch.tanh(means)
        raw = self.scales(features).view(*lead, self.num_modes, self.out_dim)
        stds = (F.softplus(raw) if self.std_activation == "softplus" else torch.exp(raw)) + self.min_std
        return MixtureParams(logits=self.logits(features), means=means, stds=stds)


def mixture_log_prob(params: MixtureParams, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """log p(target) under the mixture, shape `target.shape[:-1]`.

    `mask` (same shape as `target`, 1 = observed) marginalises the unobserved dimensions out.
    """
    target = target.unsqueeze(-2)  # (..., 1, D) against (..., K, D)
    z = (target - params.means) / params.stds
    per_dim = -0.5 * z.square() - torch.log(params.stds) - _LOG_SQRT_2PI
    if mask is not None:
        per_dim = per_dim * mask.unsqueeze(-2).to(per_dim.dtype)
    component = per_dim.sum(-1)  # (..., K)
    return torch.logsumexp(F.log_softmax(params.logits, dim=-1) + component, dim=-1)


def _mode_mean_std(params: MixtureParams, mode: Tensor) -> tuple[Tensor, Tensor]:
    """Mean and std (..., D) of mode `mode` (...) of each mixture."""
    index = mode[..., None, None].expand(*mode.shape, 1, params.means.shape[-1])
    return params.means.gather(-2, index).squeeze(-2), params.stds.gather(-2, index).squeeze(-2)


def mixture_most_likely_mean(params: MixtureParams) -> Tensor:
    """The mean of the heaviest mode: a deterministic point estimate that stays on one mode
    (the mixture mean would average modes, which is exactly what the GMM is there to avoid)."""
    return _mode_mean_std(params, params.logits.argmax(dim=-1))[0]


def sample_modes(params: MixtureParams, generator: torch.Generator | None = None) -> Tensor:
    """One mode index per mixture (...), drawn by the modes' weights."""
    probs = F.softmax(params.logits.float(), dim=-1)
    return torch.multinomial(probs.reshape(-1, params.num_modes), 1, generator=generator).view(probs.shape[:-1])


def mixture_sampled_mode_mean(params: MixtureParams, generator: torch.Generator | None = None) -> Tensor:
    """The mean of a mode drawn by its weight (robomimic's low-noise GMM evaluation): a mode the
    mixture gives 30% is taken 30% of the time instead of never, without the Gaussian's noise."""
    return _mode_mean_std(params, sample_modes(params, generator))[0]


def mixture_sample(params: MixtureParams, generator: torch.Generator | None = None) -> Tensor:
    """One sample per mixture: pick a mode by its weight, then sample that Gaussian."""
    mean, std = _mode_mean_std(params, sample_modes(params, generator))
    noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return mean + std * noise
