"""Random-shift image augmentation for training (DrQ's pad-and-crop; robomimic's crop randomizer
does the same at 76/84 px).

A few demos per task give an image policy few distinct views of each state; shifting the image by
a few pixels keeps the content and breaks pixel-exact memorisation. A whole window (B, T, C, H, W)
shares one shift per sample, so the motion between its frames is kept.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def random_shift(images: Tensor, max_shift: int, generator: torch.Generator | None = None) -> Tensor:
    """`images` (B, C, H, W) or (B, T, C, H, W), each sample moved by an integer (dx, dy) drawn
    uniformly from [-max_shift, max_shift]; the border is filled by repeating the edge pixels."""
    if max_shift < 0:
        raise ValueError(f"max_shift must be >= 0, got {max_shift}.")
    if images.ndim not in (4, 5):
        raise ValueError(f"random_shift takes (B, C, H, W) or (B, T, C, H, W) images, got {tuple(images.shape)}.")
    if max_shift == 0:
        return images
    window = images if images.ndim == 5 else images[:, None]
    b, t, c, h, w = window.shape
    padded = F.pad(window.flatten(1, 2), (max_shift,) * 4, mode="replicate").unflatten(1, (t, c))
    offsets = torch.randint(0, 2 * max_shift + 1, (b, 2), generator=generator).tolist()
    shifted = torch.stack([padded[i, :, :, y : y + h, x : x + w] for i, (x, y) in enumerate(offsets)])
    return shifted if images.ndim == 5 else shifted[:, 0]
