"""Random-shift augmentation of the wrist images (policies/common/augment.py)."""

from __future__ import annotations

import pytest
import torch

from lerobot_mimicplay.policies.common.augment import random_shift


def _dot_images(b: int, t: int, size: int = 16) -> torch.Tensor:
    """(B, T, 1, size, size) zeros with a single 1 at the centre, moving one pixel right per frame."""
    images = torch.zeros(b, t, 1, size, size)
    for frame in range(t):
        images[:, frame, 0, size // 2, size // 2 - t // 2 + frame] = 1.0
    return images


def _dot_positions(images: torch.Tensor) -> torch.Tensor:
    """(B, T, 2) (row, column) of the brightest pixel of every frame."""
    flat = images[:, :, 0].flatten(2).argmax(-1)
    return torch.stack([flat // images.shape[-1], flat % images.shape[-1]], dim=-1)


def test_each_window_moves_as_one_by_at_most_the_shift():
    images = _dot_images(b=64, t=4)
    shifted = random_shift(images, max_shift=3, generator=torch.Generator().manual_seed(0))
    assert shifted.shape == images.shape
    moved = _dot_positions(shifted) - _dot_positions(images)  # (B, T, 2)
    assert (moved == moved[:, :1]).all(), "frames of one window were shifted differently"
    assert moved.abs().max() <= 3
    assert len({tuple(m) for m in moved[:, 0].tolist()}) > 10, "shifts do not vary between samples"
    assert torch.allclose(shifted.sum((2, 3, 4)), images.sum((2, 3, 4)))  # the dot stays inside


def test_border_repeats_the_edge_and_single_images_work():
    images = torch.arange(1.0, 17.0).reshape(1, 1, 4, 4).repeat(8, 1, 1, 1)  # no zero: padding would show
    shifted = random_shift(images, max_shift=2, generator=torch.Generator().manual_seed(1))
    assert shifted.shape == images.shape
    # Every value comes from the original image (replicated edges, no zeros from padding).
    assert set(shifted.unique().tolist()) <= set(images.unique().tolist())
    assert (shifted != 0).all()
    assert not torch.equal(shifted, images)


def test_zero_shift_is_identity_and_bad_input_is_refused():
    images = torch.rand(2, 3, 3, 8, 8)
    assert random_shift(images, 0) is images
    with pytest.raises(ValueError, match="max_shift must be >= 0"):
        random_shift(images, -1)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\) or \(B, T, C, H, W\)"):
        random_shift(torch.rand(3, 8, 8), 2)
