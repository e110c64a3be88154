"""Per-camera image encoders: trunk -> (spatial attention) -> pooling -> (VIB).

The attention block sits inside the encoder at the trunk's last feature map, before pooling
(after ResNet18's ``layer4``, or after the small CNN's last conv layer), so it weighs the
locations that the pooled feature is built from. Each camera owns its encoder; nothing is shared.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn
from torchvision.models import resnet18

from mmil.policies.attention import SpatialAttention
from mmil.policies.config import PolicyConfig
from mmil.policies.vib import VariationalBottleneck


class SmallCNN(nn.Module):
    """3x3 conv layers with GroupNorm + ReLU (the CPU calibration trunk).

    Examples:
        >>> SmallCNN((16, 32), (2, 2))(torch.zeros(1, 3, 32, 32)).shape
        torch.Size([1, 32, 8, 8])
    """

    def __init__(self, channels: tuple[int, ...], strides: tuple[int, ...], groups: int = 8):
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for out_ch, stride in zip(channels, strides):
            layers += [
                nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1),
                nn.GroupNorm(groups, out_ch),
                nn.ReLU(),
            ]
            in_ch = out_ch
        self.net = nn.Sequential(*layers)
        self.out_channels = in_ch

    def forward(self, image: Tensor) -> Tensor:
        return self.net(image)


def resnet18_gn_trunk() -> nn.Sequential:
    """torchvision ResNet18 without avgpool/fc, GroupNorm(C // 16, C) instead of BatchNorm.

    No pretrained weights (nothing downloads at run time); 11.2M parameters.
    """
    net = resnet18(weights=None, norm_layer=lambda c: nn.GroupNorm(c // 16, c))
    trunk = nn.Sequential(*list(net.children())[:-2])
    trunk.out_channels = 512
    return trunk


class SpatialSoftmax(nn.Module):
    """1x1 conv to K keypoint heatmaps, softmax over locations, expected (x, y) in [-1, 1].

    Written here because neither torchvision nor torchrl ships one.

    Examples:
        >>> SpatialSoftmax(64, 32)(torch.randn(2, 64, 6, 8)).shape
        torch.Size([2, 64])
    """

    def __init__(self, channels: int, num_keypoints: int) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(channels, num_keypoints, 1)
        self.out_dim = 2 * num_keypoints

    def forward(self, feature: Tensor) -> Tensor:
        """feature [N, C, h, w] -> keypoint coordinates [N, 2K] as (x0, y0, x1, y1, ...)."""
        heat = self.keypoints(feature)
        n, k, h, w = heat.shape
        prob = heat.flatten(2).softmax(-1).view(n, k, h, w)
        ys = torch.linspace(-1.0, 1.0, h, device=feature.device, dtype=prob.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=feature.device, dtype=prob.dtype)
        x = (prob.sum(2) * xs).sum(-1)
        y = (prob.sum(3) * ys).sum(-1)
        return torch.stack([x, y], -1).flatten(1)


class EncoderOutput(NamedTuple):
    """What one camera's encoder returns for N images."""

    feature: Tensor
    """[N, feature_dim]"""
    attention: Tensor | None
    """[N, 1, h', w'] in [0, 1] when the encoder has an attention block."""
    kl: Tensor | None
    """[N] KL of the VIB when the encoder has one."""


class ViewEncoder(nn.Module):
    """One camera's encoder built from a :class:`PolicyConfig`.

    Args:
        config: the policy configuration (trunk, pooling, feature size).
        attention: put a :class:`SpatialAttention` block after the trunk.
        vib: put a :class:`VariationalBottleneck` after pooling.

    Examples:
        >>> cfg = PolicyConfig.preset("smoke", method="am")
        >>> enc = ViewEncoder(cfg, attention=True, vib=False)
        >>> out = enc(torch.zeros(3, 3, *cfg.image_shape))
        >>> out.feature.shape, out.attention.shape
        (torch.Size([3, 16]), torch.Size([3, 1, 3, 4]))
    """

    def __init__(self, config: PolicyConfig, attention: bool, vib: bool) -> None:
        super().__init__()
        if config.encoder == "small_cnn":
            self.trunk: nn.Module = SmallCNN(
                config.cnn_channels, config.cnn_strides, config.cnn_groups
            )
        else:
            self.trunk = resnet18_gn_trunk()
        # Why channels_last for the ResNet: oneDNN's NHWC convolutions took a training step of
        # two ResNet18 cameras (batch 64, 88x116) from 7.96 s to 6.88 s on the 2-core CPU
        # (benchmarks/peers.py's architecture); the small CNN gained nothing (0.180 vs 0.178 s
        # per camera), so it stays NCHW. Only strides change: weights and state_dicts are the same.
        self.channels_last = config.encoder == "resnet18_gn"
        if self.channels_last:
            self.trunk.to(memory_format=torch.channels_last)
        channels = self.trunk.out_channels
        self.attention = (
            SpatialAttention(channels, config.attention_kernel_size) if attention else None
        )
        if config.pooling == "spatial_softmax":
            softmax = SpatialSoftmax(channels, config.num_keypoints)
            self.pool: nn.Module = nn.Sequential(
                softmax, nn.Linear(softmax.out_dim, config.feature_dim)
            )
        else:
            # Average pooling keeps the trunk's channels; a Linear adapts them only when asked.
            project = (
                nn.Identity()
                if channels == config.feature_dim
                else nn.Linear(channels, config.feature_dim)
            )
            self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten(), project)
        self.vib = (
            VariationalBottleneck(config.feature_dim, config.vib_hidden_dim, config.vib_latent_dim)
            if vib
            else None
        )

    def forward(self, image: Tensor) -> EncoderOutput:
        """image float [N, 3, h, w] in [-1, 1] -> :class:`EncoderOutput`."""
        if self.channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        feature_map = self.trunk(image)
        weights = None
        if self.attention is not None:
            feature_map, weights = self.attention(feature_map)
        feature = self.pool(feature_map)
        kl = None
        if self.vib is not None:
            feature, kl = self.vib(feature)
        return EncoderOutput(feature, weights, kl)
