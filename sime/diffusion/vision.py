"""Image conditioning as in the authors' released code: one ResNet-18 per camera, trained from
scratch, with GroupNorm in place of BatchNorm, a 64-d feature per camera, concatenated with
the low-dim state into the conditioning vector z (paper, Experimental Result, "Image-based").

torchvision's ResNet-18 is the reference shape; it is written out here because PyPI's
torchvision does not load beside this project's pinned CPU torch. Parameter shapes match
``torchvision.models.resnet18`` with ``norm_layer=GroupNorm``, up to the last layer.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with 16 channels per group, robomimic's replacement for BatchNorm."""
    return nn.GroupNorm(channels // 16, channels)


class BasicBlock(nn.Module):
    """ResNet's two-conv residual block."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = group_norm(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = group_norm(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), group_norm(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class ResNet18(nn.Module):
    """ResNet-18 with GroupNorm; ``fc`` maps the pooled 512 features to ``feature_dim``."""

    def __init__(self, feature_dim: int = 64):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = group_norm(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths = (64, 128, 256, 512)
        layers, inplanes = [], 64
        for i, planes in enumerate(widths):
            layers.append(nn.Sequential(BasicBlock(inplanes, planes, 1 if i == 0 else 2), BasicBlock(planes, planes)))
            inplanes = planes
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


class ImageEncoder(nn.Module):
    """ψ for cameras and state: z = [f_cam1(o), f_cam2(o), ..., state] over the history, flattened.

    Takes the observation history as a mapping: each camera key (B, To, H, W, 3) uint8 and
    ``state`` (B, To, state_dim), already normalized; returns (B, To · (64 · cameras + state_dim)).
    Images are scaled to [0, 1] and normalized with ImageNet's mean and std, with no crop
    augmentation, as in the released code. ``slices()`` names each part of z, for
    per-modality σ (:func:`sime.exploration.scales_by_slice`).

    Example:
        >>> encoder = ImageEncoder(["agentview_image"], state_dim=9, n_obs_steps=1)
        >>> obs = {"agentview_image": torch.zeros(2, 1, 84, 84, 3, dtype=torch.uint8), "state": torch.zeros(2, 1, 9)}
        >>> encoder(obs).shape
        torch.Size([2, 73])
    """

    def __init__(self, cameras: Sequence[str], state_dim: int, n_obs_steps: int, feature_dim: int = 64):
        super().__init__()
        if not cameras:
            raise ValueError("ImageEncoder needs at least one camera key")
        self.cameras = list(cameras)
        self.backbones = nn.ModuleDict({key: ResNet18(feature_dim) for key in self.cameras})
        self.state_dim, self.n_obs_steps, self.feature_dim = state_dim, n_obs_steps, feature_dim
        self.step_dim = feature_dim * len(self.cameras) + state_dim
        self.output_dim = self.step_dim * n_obs_steps
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        missing = [k for k in [*self.cameras, "state"] if k not in obs]
        if missing:
            raise KeyError(f"ImageEncoder needs observation keys {missing}; got {sorted(obs)}")
        batch, steps = obs["state"].shape[:2]
        features = []
        for key in self.cameras:
            images = obs[key]
            if images.ndim != 5 or images.shape[-1] != 3 or tuple(images.shape[:2]) != (batch, steps):
                raise ValueError(f"{key} must be (B={batch}, To={steps}, H, W, 3), got {tuple(images.shape)}")
            x = images.flatten(0, 1).permute(0, 3, 1, 2).to(self.mean.dtype) / 255.0
            x = (x - self.mean) / self.std
            features.append(self.backbones[key](x).view(batch, steps, self.feature_dim))
        features.append(obs["state"].to(self.mean.dtype))
        return torch.cat(features, dim=-1).flatten(1)

    def slices(self) -> dict[str, list[slice]]:
        """Where each camera's features and the state sit in z, per observation step."""
        out: dict[str, list[slice]] = {key: [] for key in [*self.cameras, "state"]}
        for step in range(self.n_obs_steps):
            start = step * self.step_dim
            for i, key in enumerate(self.cameras):
                out[key].append(slice(start + i * self.feature_dim, start + (i + 1) * self.feature_dim))
            begin = start + len(self.cameras) * self.feature_dim
            out["state"].append(slice(begin, begin + self.state_dim))
        return out
