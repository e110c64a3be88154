"""1-D temporal UNet that predicts the noise of an action sequence, FiLM-conditioned.

Layout (as described in the Diffusion Policy paper, written from that description): a sinusoidal
embedding of the diffusion step (then an MLP) is concatenated with the global condition (the
observation features of the To steps); every residual block applies that condition as a per-channel
scale and bias (FiLM) between its two convolutions. Down path: two residual blocks per level and a
stride-2 convolution between levels; a two-block middle; an up path mirroring it with skip
connections and transposed convolutions.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class SinusoidalStepEmbedding(nn.Module):
    """Integer/float diffusion steps [B] -> [B, dim] sin/cos features (Transformer style)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, steps: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(
            -math.log(10000.0) * torch.arange(half, device=steps.device) / max(half - 1, 1)
        )
        angles = steps.float()[:, None] * freqs[None]
        emb = torch.cat([angles.sin(), angles.cos()], -1)
        if self.dim % 2:
            emb = nn.functional.pad(emb, (0, 1))
        return emb


class SequenceConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same weights, same results) that runs as one matrix product at inference.

    Why: a rollout denoises one short sequence (batch 1, 4-16 steps) 16 times per chunk, and for
    such inputs torch's CPU convolution takes its generic im2col path (``thnn_conv2d``), which
    re-packs the whole weight on every call: 94 us per call, 60 % of a cpu-preset chunk. Written as
    ``unfold`` + ``linear`` on a view of the weight it took 46-51 us for the largest layer
    (256 -> 256 channels, kernel 5, 4 steps), the same result to float rounding. With gradients
    enabled (training, GradCAM) it is the plain convolution, which is faster on training batches.

    Examples:
        >>> conv = SequenceConv1d(4, 6, 5, padding=2)
        >>> x = torch.randn(2, 4, 8)
        >>> with torch.no_grad():
        ...     fast = conv(x)
        >>> torch.allclose(fast, nn.Conv1d.forward(conv, x), atol=1e-6)
        True
    """

    def forward(self, x: Tensor) -> Tensor:
        if torch.is_grad_enabled() or self.groups != 1 or self.dilation != (1,):
            return super().forward(x)
        (k,), (stride,), (pad,) = self.kernel_size, self.stride, self.padding
        batch, channels, _ = x.shape
        if pad:
            x = nn.functional.pad(x, (pad, pad))
        # [B, Cin, T', k] -> [B, T', Cin, k]: each output step's window, channel-major like the weight.
        windows = x.unfold(2, k, stride).transpose(1, 2)
        steps = windows.shape[1]
        out = nn.functional.linear(
            windows.reshape(batch * steps, channels * k),
            self.weight.view(self.out_channels, channels * k),
            self.bias,
        )
        return out.view(batch, steps, self.out_channels).transpose(1, 2)


def conv_block(in_ch: int, out_ch: int, kernel_size: int, n_groups: int) -> nn.Sequential:
    """Conv1d ('same' padding) -> GroupNorm -> Mish."""
    return nn.Sequential(
        SequenceConv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
        nn.GroupNorm(n_groups, out_ch),
        nn.Mish(),
    )


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts the channels between them."""

    def __init__(
        self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int
    ) -> None:
        super().__init__()
        self.block1 = conv_block(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = conv_block(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.skip = SequenceConv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        """x [B, in_ch, T], cond [B, cond_dim] -> [B, out_ch, T]."""
        return self.forward_film(x, self.film(cond))

    def forward_film(self, x: Tensor, film: Tensor) -> Tensor:
        """x [B, in_ch, T], precomputed ``self.film(cond)`` [B, 2 * out_ch] -> [B, out_ch, T]."""
        scale, bias = film.unsqueeze(-1).chunk(2, dim=1)
        h = self.block1(x) * scale + bias
        return self.block2(h) + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """Noise predictor eps(x_t, t | cond) over an action sequence.

    Args:
        input_dim: action size (channels of the sequence).
        global_cond_dim: size of the global condition.
        down_dims: channels per level; the horizon must be divisible by
            ``2 ** (len(down_dims) - 1)``.
        kernel_size: temporal kernel (odd).
        n_groups: GroupNorm groups.
        step_embed_dim: size of the diffusion-step embedding.

    Examples:
        >>> net = ConditionalUnet1D(7, 32, down_dims=(16, 32), kernel_size=3, n_groups=4,
        ...                         step_embed_dim=16)
        >>> net(torch.randn(2, 8, 7), torch.tensor([3, 50]), torch.randn(2, 32)).shape
        torch.Size([2, 8, 7])
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = (input_dim, *down_dims)
        pairs = list(zip(dims[:-1], dims[1:]))

        def block(i: int, o: int) -> FiLMResidualBlock:
            return FiLMResidualBlock(i, o, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for level, (i, o) in enumerate(pairs):
            last = level == len(pairs) - 1
            resample = nn.Identity() if last else SequenceConv1d(o, o, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(i, o), block(o, o), resample]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        # Every up level doubles the length back: len(down_dims) - 1 upsamplings in total.
        for i, o in reversed(pairs[1:]):
            upsample = nn.ConvTranspose1d(i, i, 4, stride=2, padding=1)
            self.up.append(nn.ModuleList([block(2 * o, i), block(i, i), upsample]))
        start = down_dims[0]
        self.head = nn.Sequential(
            conv_block(start, start, kernel_size, n_groups), SequenceConv1d(start, input_dim, 1)
        )

    def forward(self, sample: Tensor, timesteps: Tensor, global_cond: Tensor) -> Tensor:
        """sample [B, Tp, A], timesteps [B] (or scalar), global_cond [B, G] -> eps [B, Tp, A]."""
        if timesteps.ndim == 0:
            timesteps = timesteps.expand(sample.shape[0])
        return self.denoise(sample, self.film_params(timesteps, global_cond))

    def blocks(self) -> list[FiLMResidualBlock]:
        """Every FiLM block in the order :meth:`denoise` applies them."""
        out = [b for level in self.down for b in level[:2]]
        out += list(self.mid)
        return out + [b for level in self.up for b in level[:2]]

    def film_params(self, timesteps: Tensor, global_cond: Tensor) -> list[Tensor]:
        """Every block's FiLM scale and bias [..., 2 * C] for steps [...] and conditions [..., G].

        Leading dimensions broadcast, so a sampler can condition all its denoising steps at once
        (steps [S, 1], condition [1, B, G] -> [S, B, 2C] per block) instead of running the step
        MLP and the FiLM layers again at every step: the condition does not change within a chunk.
        """
        sinusoid = self.step_encoder[0](timesteps.reshape(-1)).to(global_cond.dtype)
        embedding = self.step_encoder[1:](sinusoid).view(*timesteps.shape, -1)
        shape = torch.broadcast_shapes(embedding.shape[:-1], global_cond.shape[:-1])
        cond = torch.cat([embedding.expand(*shape, -1), global_cond.expand(*shape, -1)], -1)
        return [block.film(cond) for block in self.blocks()]

    def denoise(self, sample: Tensor, films: list[Tensor]) -> Tensor:
        """sample [B, Tp, A] and :meth:`film_params` of one step ([B, 2C] each) -> eps [B, Tp, A]."""
        film = iter(films)
        x = sample.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2.forward_film(block1.forward_film(x, next(film)), next(film))
            skips.append(x)
            x = downsample(x)
        for mid_block in self.mid:
            x = mid_block.forward_film(x, next(film))
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], 1)
            x = upsample(block2.forward_film(block1.forward_film(x, next(film)), next(film)))
        return self.head(x).transpose(1, 2)
