"""Variational information bottleneck on one camera's feature (the paper's VIB table).

Input D -> Linear + ReLU 256 -> Linear + ReLU 256 -> mu (Linear, 128) and sigma
(Linear + Softplus, 128) -> z = mu + sqrt(sigma) * randn -> Linear back to D. The paper's table
has D = 512 (an average-pooled ResNet18 feature); here D is the per-camera ``feature_dim``, so the
paper's exact table is ``PolicyConfig.preset("paper", pooling="avgpool", feature_dim=512)`` and the
64-d spatial-softmax presets keep the same layers with 64-d ends.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F


class VariationalBottleneck(nn.Module):
    """Stochastic bottleneck whose KL to N(0, I) is returned for the loss.

    ``sigma`` is a variance (the latent adds ``sqrt(sigma) * eps``), so the KL per sample is
    ``0.5 * sum(sigma + mu ** 2 - 1 - log sigma)``. In ``eval()`` mode the latent is ``mu``
    (deterministic rollouts); in training it is sampled.

    Args:
        feature_dim: D, size of the input and of the decoded output.
        hidden_dim: encoder width (256 in the paper).
        latent_dim: latent size (128 in the paper).

    Examples:
        >>> vib = VariationalBottleneck(64)
        >>> out, kl = vib(torch.randn(5, 64))
        >>> out.shape, kl.shape
        (torch.Size([5, 64]), torch.Size([5]))
    """

    def __init__(self, feature_dim: int, hidden_dim: int = 256, latent_dim: int = 128) -> None:
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Linear(feature_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, hidden_dim),
            nn.ReLU(),
        )
        self.mu = nn.Linear(hidden_dim, latent_dim)
        self.sigma = nn.Linear(hidden_dim, latent_dim)
        self.decoder = nn.Linear(latent_dim, feature_dim)

    def forward(self, feature: Tensor) -> tuple[Tensor, Tensor]:
        """feature [N, D] -> (decoded [N, D], KL [N])."""
        hidden = self.encoder(feature)
        mu = self.mu(hidden)
        # The floor keeps log(sigma) finite when softplus underflows.
        sigma = F.softplus(self.sigma(hidden)) + 1e-6
        z = mu + sigma.sqrt() * torch.randn_like(mu) if self.training else mu
        kl = 0.5 * (sigma + mu.square() - 1.0 - sigma.log()).sum(-1)
        return self.decoder(z), kl
