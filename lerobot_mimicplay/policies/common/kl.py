"""The human/robot visual-gap term of stage 1 (paper Sec. 3.2).

Each domain's encoder features in a batch are summarised as an independent Gaussian per feature
dimension (batch mean, batch variance); the loss is KL(Q_robot || Q_human) in closed form. Human
and robot frames need not be paired: only these batch statistics are compared.
"""

from __future__ import annotations

import torch
from torch import Tensor

VARIANCE_EPS = 1e-6  # keeps the KL finite when a feature is constant within a batch


def feature_statistics(features: Tensor, eps: float = VARIANCE_EPS) -> tuple[Tensor, Tensor]:
    """Per-dimension mean and (biased) variance over the batch dimension 0; `features` is (N, D)."""
    if features.shape[0] < 2:
        raise ValueError(
            f"Feature statistics need at least 2 frames per domain, got {features.shape[0]}: raise the "
            "batch size or `kl_batch_size`."
        )
    features = features.float()  # batch variances in bfloat16 (mixed precision) lose the KL's signal
    mean = features.mean(dim=0)
    var = features.var(dim=0, unbiased=False) + eps
    return mean, var


def gaussian_kl(mean_p: Tensor, var_p: Tensor, mean_q: Tensor, var_q: Tensor) -> Tensor:
    """KL(N(mean_p, var_p) || N(mean_q, var_q)) per dimension (diagonal Gaussians)."""
    return 0.5 * (torch.log(var_q / var_p) + (var_p + (mean_p - mean_q).square()) / var_q - 1.0)


def domain_feature_kl(robot_features: Tensor, human_features: Tensor) -> Tensor:
    """KL(Q_robot || Q_human) averaged over feature dimensions (a scalar).

    Averaging (not summing) keeps the scale of `kl_weight` independent of the feature size.
    """
    mean_r, var_r = feature_statistics(robot_features)
    mean_h, var_h = feature_statistics(human_features)
    return gaussian_kl(mean_r, var_r, mean_h, var_h).mean()
