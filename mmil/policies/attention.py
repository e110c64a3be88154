"""Spatial attention block of the paper (its Table "Architecture of spatial attention").

#0 feature c x h x w -> #1 Conv2d + ReLU (c x h x w) -> #2 Conv2d + Sigmoid (1 x h x w)
-> #3 expand over channels -> elementwise product with the feature.
"""

from __future__ import annotations

from torch import Tensor, nn


class SpatialAttention(nn.Module):
    """Re-weights every location of a feature map by a learnt weight in (0, 1).

    Args:
        channels: c, the feature map's channels (kept by the first convolution).
        kernel_size: kernel of the first convolution (odd; 'same' padding). The second
            convolution, c -> 1, is 1x1.

    Examples:
        >>> import torch
        >>> block = SpatialAttention(16)
        >>> out, weights = block(torch.randn(2, 16, 6, 8))
        >>> out.shape, weights.shape
        (torch.Size([2, 16, 6, 8]), torch.Size([2, 1, 6, 8]))
    """

    def __init__(self, channels: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.hidden = nn.Sequential(
            nn.Conv2d(channels, channels, kernel_size, padding=kernel_size // 2), nn.ReLU()
        )
        self.weight = nn.Sequential(nn.Conv2d(channels, 1, 1), nn.Sigmoid())

    def forward(self, feature: Tensor) -> tuple[Tensor, Tensor]:
        """feature [N, c, h, w] -> (weighted feature [N, c, h, w], weights [N, 1, h, w])."""
        weights = self.weight(self.hidden(feature))
        return feature * weights.expand_as(feature), weights
