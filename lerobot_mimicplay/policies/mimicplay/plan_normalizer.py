"""Per-dimension standardisation of the frozen planner's latent plan before stage 2 reads it.

The plan is an unnormalised ReLU output (RMS norm ~15-18 in the study) in which the trained
tasks differ by ~3 (docs/benchmark.md, "Controller diagnosis"): most of what varies is common to
all tasks. Standardising every dimension (mean 0, std 1 over the training plans) puts the
task-telling directions on the same footing as the rest and the plan on the scale of the other
token parts. Like LeRobot's dataset statistics, the statistics are fixed once known; unlike them
they are not in the dataset (the plan depends on the planner and on the sampled goals), so they
are gathered from the first `steps` training batches and then frozen. They are buffers: saved in
the checkpoint, restored by --resume, used as they are at inference.

The buffers are float32 (Apple's MPS has no float64); each batch is merged in float64 (on the CPU
where the device has none). Under torch.distributed every rank merges the moments of all ranks'
batches, so the statistics are the same everywhere and cover every rank's data.

Once the statistics are frozen, a forward pass does not wait on the device: whether it still
gathers and whether it has statistics are mirrored on the host (read from the buffers once, again
after each gathering step and after a state dict is loaded), so a GPU step is not stalled by a
`.item()` per call.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import Tensor, nn

# A dimension's std is floored at this fraction of the mean std over dimensions: a ReLU unit that
# was (almost) never active in training must not blow up when a new scene activates it.
STD_FLOOR_FRACTION = 0.1


class PlanStandardizer(nn.Module):
    """(x - mean) / std per dimension, with statistics accumulated over the first `steps` training
    calls (all positions of each batch's windows, exact running moments), then fixed."""

    def __init__(self, dim: int, steps: int) -> None:
        super().__init__()
        if steps < 1:
            raise ValueError(f"PlanStandardizer needs at least one training batch to gather statistics; got steps={steps}.")
        self.steps = steps
        self.register_buffer("batches_seen", torch.zeros((), dtype=torch.long))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("m2", torch.zeros(dim))
        self._forget_host_mirrors()

    @property
    def gathering(self) -> bool:
        if self._batches_seen_on_host is None:
            self._batches_seen_on_host = int(self.batches_seen)
        return self._batches_seen_on_host < self.steps

    @property
    def has_statistics(self) -> bool:
        if self._has_statistics_on_host is None:
            self._has_statistics_on_host = bool(self.count > 0)
        return self._has_statistics_on_host

    def forward(self, plan: Tensor) -> Tensor:
        if self.training and torch.is_grad_enabled() and self.gathering:
            self._accumulate(plan.detach())
        if not self.has_statistics:
            return plan  # never trained: nothing known yet, so leave the plan as it is
        mean, std = self.statistics()
        # In float32: under bf16 autocast the plan comes as bf16, whose ~3 significant digits would
        # lose much of a difference between two numbers of the plan's size.
        return ((plan.float() - mean) / std).to(plan.dtype)

    def statistics(self) -> tuple[Tensor, Tensor]:
        """Per-dimension mean and floored std (float32) of the plans seen so far."""
        variance = self.m2 / self.count.clamp(min=1)
        std = variance.sqrt()
        floor = STD_FLOOR_FRACTION * std.mean()
        return self.mean.float(), torch.maximum(std, floor).clamp(min=1e-6).float()

    def _accumulate(self, plan: Tensor) -> None:
        """Merge the batch's moments (all ranks' under torch.distributed) into the running ones
        (Chan et al.'s parallel update), in float64."""
        wide = plan.device if plan.device.type != "mps" else torch.device("cpu")
        flat = plan.reshape(-1, plan.shape[-1]).to(wide, torch.float64)
        sums = torch.cat([flat.new_tensor([flat.shape[0]]), flat.sum(0)])  # [n, sum per dimension]
        distributed = dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1
        if distributed:
            dist.all_reduce(sums)
        n, batch_mean = sums[0], sums[1:] / sums[0]
        batch_m2 = ((flat - batch_mean) ** 2).sum(0)  # about the (global) batch mean
        if distributed:
            dist.all_reduce(batch_m2)
        count = self.count.to(wide, torch.float64)
        mean, m2 = self.mean.to(wide, torch.float64), self.m2.to(wide, torch.float64)
        total = count + n
        delta = batch_mean - mean
        self.mean.copy_(mean + delta * (n / total))
        self.m2.copy_(m2 + batch_m2 + delta**2 * (count * n / total))
        self.count.copy_(total.round().long())
        self.batches_seen += 1
        self._forget_host_mirrors()  # read again at the next call: syncs only while gathering, none after

    def _forget_host_mirrors(self) -> None:
        self._batches_seen_on_host: int | None = None
        self._has_statistics_on_host: bool | None = None

    def _load_from_state_dict(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003 (torch's signature)
        super()._load_from_state_dict(*args, **kwargs)
        self._forget_host_mirrors()  # the buffers were just replaced (load_state_dict, --resume)
