"""What machine a study step ran on, and how fast it was then.

Study times (a step's `wall_s`) are only comparable between machines that compute alike, and the
CPU's name does not say that: the same 2-core "AMD EPYC" ran ResNet-18 at 203 img/s in one session
and at 119 img/s in another, and a controller step took 2.2 s in one and 4.3 s in the other. So the
runner records the CPU model, whether it does bf16 in hardware (which decides `use_amp`), and a
short measured speed: ResNet-18 inference images per second (84x84, batch 32, random weights; the
encoder family both stages train), taken when the runner starts.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

CPUINFO = Path("/proc/cpuinfo")
PROBE_BATCH = 32
PROBE_SIZE = 84


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what `platform` knows."""
    if cpuinfo is None:
        try:
            cpuinfo = CPUINFO.read_text()
        except OSError:
            cpuinfo = ""
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and value.strip():
            return " ".join(value.split())
    return platform.processor() or "unknown cpu"


def machine_description() -> str:
    """E.g. 'x86_64 AMD EPYC, 2 cores, no native bf16, Linux 6.18': enough to tell which recipe
    settings apply (bf16) and which runs to compare."""
    from lerobot_mimicplay.policies.common.bf16_inference import native_bf16_available

    bf16 = "native bf16" if native_bf16_available("cpu") else "no native bf16"
    return f"{platform.machine()} {cpu_model()}, {os.cpu_count()} cores, {bf16}, {platform.system()} {platform.release()}"


def resnet18_images_per_s(seconds: float) -> float | None:
    """ResNet-18 inference throughput on this CPU, measured for about `seconds` (after one warm-up
    batch); None for `seconds <= 0` (not measured). Lower than the machine can do when other work
    shares the CPU: it measures the machine as the study finds it."""
    if seconds <= 0:
        return None
    import torch
    import torchvision

    network = torchvision.models.resnet18(weights=None).eval()
    images = torch.randn(PROBE_BATCH, 3, PROBE_SIZE, PROBE_SIZE, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        network(images)
        start, done = time.perf_counter(), 0
        while True:
            network(images)
            done += PROBE_BATCH
            if (elapsed := time.perf_counter() - start) >= seconds:
                return round(done / elapsed, 1)
