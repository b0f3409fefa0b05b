"""Several camera encoders run as one network for inference: the "bf16" inference acceleration.

At batch 1 a ResNet-18 on an 84x84 image is too small a job to keep a CPU's matrix units busy:
three encoders called one after another cost three times one. Stacking the three trunks into one
network whose convolutions have `groups = number of views` computes exactly the same thing (each
group sees only its own view's channels) with a third of the calls and three times wider
convolutions. In float32 that alone gains nothing here; in bfloat16 on a CPU with native bf16
matrix instructions (AMX / AVX512-BF16) the wide grouped convolutions run about twice as fast as
three float32 encoders (docs/policies.md has the figures). BatchNorm is folded into the
convolutions first; spatial softmax and the projections stay in float32.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .vision import ImageEncoder, keypoint_expectation


def native_bf16_available(device: torch.device | str = "cpu") -> bool:
    """True where bf16 matrix products are done in hardware: CUDA with bf16 support, or a CPU with
    AMX tiles or AVX512-BF16 (elsewhere bf16 is emulated and slower than float32)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, probe, lambda: False)()) for probe in probes)


def _grouped_conv(pairs: Sequence[tuple[nn.Conv2d, nn.BatchNorm2d]], dtype: torch.dtype) -> nn.Conv2d:
    """One conv with `groups = len(pairs)` equal to the BN-folded convs side by side."""
    fused = [fuse_conv_bn_eval(conv.eval(), bn.eval()) for conv, bn in pairs]
    first = fused[0]
    if first.groups != 1:
        raise ValueError("Grouping needs ungrouped source convolutions.")
    grouped = nn.Conv2d(
        first.in_channels * len(fused),
        first.out_channels * len(fused),
        first.kernel_size,
        first.stride,
        first.padding,
        first.dilation,
        groups=len(fused),
        bias=True,
    )
    grouped.weight.data = torch.cat([conv.weight.data for conv in fused]).to(dtype)
    grouped.bias.data = torch.cat([conv.bias.data for conv in fused]).to(dtype)
    return grouped


class _GroupedBasicBlock(nn.Module):
    """torchvision's BasicBlock (conv-bn-relu-conv-bn + shortcut, relu) for grouped channels."""

    def __init__(self, blocks: Sequence[nn.Module], dtype: torch.dtype) -> None:
        super().__init__()
        if not all(hasattr(block, "conv2") and not hasattr(block, "conv3") for block in blocks):
            raise ValueError("Grouped encoders support ResNet BasicBlocks (resnet18 / resnet34).")
        self.conv1 = _grouped_conv([(b.conv1, b.bn1) for b in blocks], dtype)
        self.conv2 = _grouped_conv([(b.conv2, b.bn2) for b in blocks], dtype)
        has_shortcut = blocks[0].downsample is not None
        self.shortcut = (
            _grouped_conv([(b.downsample[0], b.downsample[1]) for b in blocks], dtype) if has_shortcut else None
        )

    def forward(self, x: Tensor) -> Tensor:
        out = self.conv2(torch.relu(self.conv1(x)))
        return torch.relu(out + (self.shortcut(x) if self.shortcut is not None else x))


def can_group(encoders: Sequence[nn.Module]) -> bool:
    """Whether `encoders` share one architecture that the grouped network reproduces."""
    if not encoders or not all(isinstance(e, ImageEncoder) for e in encoders):
        return False

    def signature(encoder: ImageEncoder) -> tuple:  # the projection may differ per view
        blocks = [type(m).__name__ for m in encoder.trunk.modules()]
        shapes = [tuple(p.shape) for p in (*encoder.trunk.parameters(), *encoder.pool.parameters())]
        return (*blocks, *shapes)

    first = signature(encoders[0])
    has_bottleneck = any(hasattr(m, "conv3") for m in encoders[0].trunk.modules())
    return not has_bottleneck and all(signature(e) == first for e in encoders[1:])


class GroupedEncoders(nn.Module):
    """Frozen copies of N `ImageEncoder`s with the same trunk as one grouped network:
    N images (B, 3, H, W) in [0, 1] -> N float32 features (B, feature_dim_i), in the given order.

    `dtype` is the trunk's compute type: bfloat16 for speed (features differ from float32 by
    ~1e-2 relative), float32 to check the grouping (equal to the separate encoders to rounding).
    """

    def __init__(self, encoders: Sequence[ImageEncoder], dtype: torch.dtype = torch.bfloat16) -> None:
        super().__init__()
        if not can_group(encoders):
            raise ValueError("GroupedEncoders needs ImageEncoders with identical ResNet BasicBlock architectures.")
        trunks = [encoder.trunk for encoder in encoders]
        self.views = len(encoders)
        self.dtype = dtype
        self.stem = _grouped_conv([(t[0], t[1]) for t in trunks], dtype)
        self.stem_pool = trunks[0][3]
        self.blocks = nn.Sequential(
            *[
                _GroupedBasicBlock([t[stage][i] for t in trunks], dtype)
                for stage in range(4, len(trunks[0]))
                for i in range(len(trunks[0][stage]))
            ]
        )
        keypoint_convs = [encoder.pool.keypoints for encoder in encoders]
        self.keypoints = nn.Conv2d(
            keypoint_convs[0].in_channels * self.views,
            keypoint_convs[0].out_channels * self.views,
            kernel_size=1,
            groups=self.views,
        )
        self.keypoints.weight.data = torch.cat([c.weight.data for c in keypoint_convs]).to(dtype)
        self.keypoints.bias.data = torch.cat([c.bias.data for c in keypoint_convs]).to(dtype)
        self.num_keypoints = encoders[0].pool.num_keypoints
        self.projections = nn.ModuleList([copy.deepcopy(encoder.project).float() for encoder in encoders])
        self.register_buffer("pixel_mean", encoders[0].pixel_mean.repeat(1, self.views, 1, 1).clone())
        self.register_buffer("pixel_std", encoders[0].pixel_std.repeat(1, self.views, 1, 1).clone())
        self.to(memory_format=torch.channels_last)
        self.eval()
        for parameter in self.parameters():
            parameter.requires_grad_(False)

    def forward(self, images: Sequence[Tensor]) -> list[Tensor]:
        if len(images) != self.views:
            raise ValueError(f"GroupedEncoders was built for {self.views} views, got {len(images)} images.")
        x = (torch.cat(list(images), dim=1) - self.pixel_mean) / self.pixel_std
        x = x.to(self.dtype).contiguous(memory_format=torch.channels_last)
        maps = self.keypoints(self.blocks(self.stem_pool(torch.relu(self.stem(x)))))
        # Spatial softmax in float32, per view: (B, N*K, h, w) -> (B, N, 2K), SpatialSoftmax's order.
        keypoints = keypoint_expectation(maps.float()).reshape(maps.shape[0], self.views, 2 * self.num_keypoints)
        return [project(keypoints[:, i]) for i, project in enumerate(self.projections)]


class Bf16Copy(nn.Module):
    """A frozen bfloat16 copy of `module` that takes and returns float32 tensors (for the
    transformer, whose inference at batch 1 is bound by reading its ~80 MB of float32 weights)."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = copy.deepcopy(module).eval().to(torch.bfloat16)
        for parameter in self.module.parameters():
            parameter.requires_grad_(False)

    def forward(self, x: Tensor, *args, **kwargs) -> Tensor:
        return self.module(x.to(torch.bfloat16), *args, **kwargs).float()


def resolve_acceleration(requested: str, device: torch.device | str) -> str:
    """"auto" -> "bf16" where `device` does bf16 in hardware, else "fused"; others as given."""
    if requested == "auto":
        return "bf16" if native_bf16_available(device) else "fused"
    return requested
