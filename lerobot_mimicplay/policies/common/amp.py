"""Training under bf16 autocast only where it is faster.

`use_amp: true` in a `cpu` recipe trades precision for speed on CPUs that do bf16 in hardware
(AMX, AVX512-BF16). Elsewhere PyTorch emulates bf16 and a training step gets many times slower
(measured on an AVX2-only AMD EPYC: the stage-1 `cpu` recipe ~40 s/step instead of 1.9), so the
setting is switched off there, with a warning, the way LeRobot switches it off where autocast is
not available at all.
"""

from __future__ import annotations

import logging

import torch

from .bf16_inference import native_bf16_available

logger = logging.getLogger(__name__)


def disable_emulated_cpu_amp(config) -> None:
    """Set `config.use_amp = False` when it would train in emulated bf16 on this CPU."""
    if not getattr(config, "use_amp", False) or torch.device(config.device).type != "cpu":
        return
    if native_bf16_available("cpu"):
        return
    logger.warning(
        "use_amp=true asks for bf16 autocast, but this CPU has no native bf16 (no AMX or AVX512-BF16): "
        "emulated bf16 trains many times slower than float32. Training in float32 instead."
    )
    config.use_amp = False
