"""Image encoder used for every camera of both stages: a ResNet conv trunk, spatial-softmax
keypoints and a linear map to a small feature (64-d in the paper).

Spatial softmax keeps *where* things are in the image (expected 2D location of K learned keypoint
maps) rather than averaging space away, which is what a manipulation policy needs. Images arrive as
float in [0, 1] (LeRobot's convention) and are normalised with ImageNet statistics inside, so
pretrained torchvision weights can be used as they are.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
import torchvision
from torch import Tensor, nn

from lerobot_mimicplay.constants import STAND_IN_ACCELERATIONS

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) feature map -> (B, 2K) expected (x, y) in [-1, 1] of K learned keypoint maps."""

    def __init__(self, in_channels: int, num_keypoints: int) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)
        self.num_keypoints = num_keypoints

    def forward(self, feature_map: Tensor) -> Tensor:
        return keypoint_expectation(self.keypoints(feature_map))


def keypoint_expectation(maps: Tensor) -> Tensor:
    """(B, K, h, w) keypoint logits -> (B, 2K): per keypoint the expected (x, y) in [-1, 1] under
    its spatial softmax, interleaved x0, y0, x1, y1, ..."""
    b, k, h, w = maps.shape
    attention = F.softmax(maps.reshape(b, k, h * w), dim=-1)
    ys = torch.linspace(-1.0, 1.0, h, device=maps.device, dtype=maps.dtype)
    xs = torch.linspace(-1.0, 1.0, w, device=maps.device, dtype=maps.dtype)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    expected_x = attention @ grid_x.reshape(h * w, 1)
    expected_y = attention @ grid_y.reshape(h * w, 1)
    return torch.cat([expected_x, expected_y], dim=-1).reshape(b, 2 * k)


def resnet_trunk(backbone: str, pretrained_weights: str | None, stages: int = 4) -> tuple[nn.Sequential, int]:
    """The conv layers of a torchvision ResNet up to residual stage `stages` (1-4; no global pool /
    fc) and their output channels. Fewer stages keep a finer feature map, which small test images
    need: at 32 px the full trunk leaves 1x1 cells and spatial softmax would see no space at all."""
    if not 1 <= stages <= 4:
        raise ValueError(f"A ResNet has residual stages 1-4, got vision_resnet_stages={stages}.")
    factory = getattr(torchvision.models, backbone, None)
    if factory is None or not backbone.startswith("resnet"):
        raise ValueError(f"vision_backbone must name a torchvision ResNet (e.g. 'resnet18'), got '{backbone}'.")
    try:
        model = factory(weights=pretrained_weights)
    except Exception as error:  # torchvision raises several types for unknown / undownloadable weights
        raise ValueError(
            f"Could not load backbone weights '{pretrained_weights}' for {backbone}: {error}. Use a torchvision "
            "weights name already in the local torch cache, or `pretrained_backbone_weights=null` for random init."
        ) from error
    layers = [model.conv1, model.bn1, model.relu, model.maxpool]
    layers += [getattr(model, f"layer{i}") for i in range(1, stages + 1)]
    last_block = layers[-1][-1]
    channels = (last_block.bn3 if hasattr(last_block, "bn3") else last_block.bn2).num_features
    return nn.Sequential(*layers), channels


class ImageEncoder(nn.Module):
    """One camera's encoder: (B, 3, H, W) in [0, 1] -> (B, feature_dim)."""

    def __init__(
        self,
        feature_dim: int,
        backbone: str = "resnet18",
        pretrained_weights: str | None = None,
        num_keypoints: int = 32,
        stages: int = 4,
    ) -> None:
        super().__init__()
        self.trunk, channels = resnet_trunk(backbone, pretrained_weights, stages)
        self.pool = SpatialSoftmax(channels, num_keypoints)
        self.project = nn.Linear(2 * num_keypoints, feature_dim)
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.feature_dim = feature_dim

    def forward(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"Expected images of shape (B, 3, H, W), got {tuple(images.shape)}.")
        x = (images - self.pixel_mean) / self.pixel_std
        return self.project(self.pool(self.trunk(x)))


class _ChannelsLast(nn.Module):
    """Feeds channels-last images to a module prepared for that layout."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module

    def forward(self, images: Tensor) -> Tensor:
        return self.module(images.contiguous(memory_format=torch.channels_last))


def fused_inference_copy(encoder: ImageEncoder) -> nn.Module:
    """A frozen copy of `encoder` for gradient-free use, with BatchNorm folded into the preceding
    convolutions and channels-last layout: same outputs (to float rounding), ~15-25% less latency
    on CPU at batch 1. The trained encoder is untouched."""
    from torch.fx.experimental.optimization import fuse

    fused = copy.deepcopy(encoder).eval()
    fused.trunk = fuse(fused.trunk)
    for parameter in fused.parameters():
        parameter.requires_grad_(False)
    return _ChannelsLast(fused.to(memory_format=torch.channels_last))


def compiled_inference_copy(module: nn.Module) -> nn.Module:
    """A frozen copy compiled with TorchInductor with weight freezing (constant-folds BatchNorm,
    fuses convolution epilogues). Compiles on its first call (tens of seconds per module on a
    2-core CPU; needs a C++ compiler), and again if the input shape changes."""
    import torch._inductor.config as inductor_config

    inductor_config.freezing = True  # global inductor setting; only affects gradient-free graphs
    frozen = copy.deepcopy(module).eval()
    for parameter in frozen.parameters():
        parameter.requires_grad_(False)
    return torch.compile(frozen, dynamic=False)


def inference_copy(module: nn.Module, acceleration: str) -> nn.Module:
    """The gradient-free stand-in for `module` under `acceleration` (none | fused | compile)."""
    if acceleration not in STAND_IN_ACCELERATIONS:
        raise ValueError(
            f"inference_copy builds one of {STAND_IN_ACCELERATIONS}, got '{acceleration}': resolve 'auto' first "
            "(bf16_inference.resolve_acceleration); 'bf16' is built for the whole policy, not per module."
        )
    if acceleration == "compile":
        return compiled_inference_copy(module)
    if acceleration == "fused" and isinstance(module, ImageEncoder):
        return fused_inference_copy(module)
    return module
