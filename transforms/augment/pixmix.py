"""Fractal PixMix of the non-task regions of images: the function and its TorchRL transform.

The algorithm is PixMix (Hendrycks et al., CVPR 2022) with procedural fractals as the mixing set:
start from ``augment(orig)`` with probability ``start_augment_p`` (0.5) else ``orig``; then run
``randint(0, k)`` rounds (inclusive), each mixing in ``augment(orig)`` (probability
``mix_augment_p``, 0.5) or the image's fractal (one per image, as the original's ``mixing_pic``)
with ``add`` or ``multiply`` at random; weights ``a ~ Beta(beta, 1), b ~ Beta(1, beta)`` or
``a = 1 + Beta(1, beta), b = -Beta(1, beta)`` with equal probability; clip to [0, 1] after each
round. Only pixels whose mask is False are replaced: task pixels are copied bit-exact.

How it is fast (docs/CALIBRATION.md, "PixMix of the non-task pixels"): the random plan (ops,
levels, weights, which picture each round mixes) is drawn for the whole batch first, on a CPU
generator. Two backends then execute it:

- ``kernel`` (default on CPU): a small C library built with gcc at first use (``pixmix_kernel``)
  runs the augment ops (one op per requested picture, uint8 to uint8) and then the fused mixing
  rounds plus masked write-back per image, in cache-sized blocks, addressing every picture by
  pointer so nothing is gathered. Measured 6-7x the per-image PIL loop at 96x128 and 240x320 on
  one thread of this (busy) CPU, see ``benchmarks/pixmix.py``.
- ``torch`` (GPU, or no compiler): the augment ops as op-grouped batched torchvision/torch ops
  (``augment_ops``), then the rounds grouped by identical op sequences so only the chosen op runs,
  in chunks of about 1 MB of pictures. Fine on a GPU; on a CPU it only matches the PIL loop
  (about 0.9x, dominated by gathers and uint8/float conversions), hence the kernel.

Why this and not ``torch.compile`` or ``cpp_extension.load_inline``: compiled graphs are tied to
shapes and op sequences (per-round kernels hit the recompile limit and silently fell back to eager
in the calibration) and take tens of seconds to build; a torch C++ extension needs the torch
headers (about a minute of gcc on two cores). Plain C through ``ctypes`` builds in under a second,
is cached per source/flags/CPU, and any failure simply selects the torch backend; both backends
compute the same formulas (outputs agree to +-1 grey level) and are tested.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from mmil.errors import ConfigError, check_choice

from .._base import MaskedImageTransform
from .augment_ops import AugmentParams, apply_augment, op_coefficients, sample_augment_params
from .fractals import FractalBank
from .pixmix_kernel import (
    augment_kernel,
    kernel_available,
    mix_kernel,
    mix_torch,
    row_addresses,
)

#: Implementations of the mixing step: the fused C kernel (CPU) or torch (any device).
BACKENDS = ("auto", "kernel", "torch")
#: Largest ``k``: the C kernel keeps one 256-entry table per round.
MAX_ROUNDS = 8

#: Target size in bytes of one torch-path group's uint8 pictures (keeps float temporaries small).
_TORCH_CHUNK_BYTES = 1 << 20


def _beta_weights(shape: tuple[int, ...], beta: float, generator: torch.Generator):
    """PixMix's ``get_ab``; Beta(beta, 1) = U^(1/beta) and Beta(1, beta) = 1 - U^(1/beta)."""
    u = torch.rand(5, *shape, generator=generator)
    low = u[0] < 0.5
    a = torch.where(low, u[1].pow(1 / beta), 2 - u[2].pow(1 / beta))
    b = torch.where(low, 1 - u[3].pow(1 / beta), u[4].pow(1 / beta) - 1)
    return a, b


def fractal_pixmix(
    images: torch.Tensor,
    masks: torch.Tensor,
    fractals: torch.Tensor,
    generator: torch.Generator,
    *,
    k: int = 4,
    beta: float = 3.0,
    severity: float = 3.0,
    p: float = 1.0,
    start_augment_p: float = 0.5,
    mix_augment_p: float = 0.5,
    backend: str = "auto",
    groups: torch.Tensor | None = None,
) -> torch.Tensor:
    """PixMix the non-task pixels of uint8 ``images`` [N, C, H, W] (``masks`` bool [N, 1, H, W]).

    Args:
        images: Contiguous uint8 images; not modified.
        masks: True where a pixel is task-related (kept bit-exact).
        fractals: uint8 [F, C, H, W] mixing pictures on the images' device.
        generator: CPU generator drawing the random plan (so results do not depend on device).
        k: Maximum number of mixing rounds.
        beta: Beta-distribution parameter of the mixing weights.
        severity: Augment-op severity; levels are drawn from U(0.1, severity).
        p: Probability that an image is augmented at all (others are returned unchanged).
        start_augment_p: Probability that the chain starts from ``augment(orig)``.
        mix_augment_p: Probability that a round mixes ``augment(orig)`` rather than the fractal.
        backend: ``"auto"`` (C kernel on CPU when it builds, else torch), ``"kernel"`` or
            ``"torch"``.
        groups: int64 [N] group id (0..G-1) per image; images of one group share the whole
            random plan (whether they are augmented, the ops and their levels, the weights,
            the fractal), e.g. the frames of one observation window. None: one group per
            image (the same draws as ``groups = arange(N)``).

    Returns:
        A new uint8 tensor shaped like ``images``.
    """
    if not 0 <= k <= MAX_ROUNDS:
        raise ConfigError(f"fractal_pixmix: k={k} is out of range [0, {MAX_ROUNDS}]")
    check_choice("backend", backend, BACKENDS)
    n_all = images.shape[0]
    groups = _check_groups(groups, n_all)
    n_groups = int(groups.max()) + 1 if n_all else 0
    # The plan is drawn per group, then read by every image through its group.
    chosen_groups = (torch.rand(n_groups, generator=generator) < p).nonzero().flatten()
    position = torch.full((n_groups,), -1)
    position[chosen_groups] = torch.arange(chosen_groups.numel())
    chosen = position[groups] >= 0
    rows = chosen.nonzero().flatten()
    n = rows.numel()
    # Chosen rows are written completely by the mixing step: copy only the others.
    out = torch.empty_like(images)
    if n < n_all:
        skipped = (~chosen).to(images.device)
        out[skipped] = images[skipped]
    if n == 0:
        return out
    g = chosen_groups.numel()
    start_aug_g = torch.rand(g, generator=generator) < start_augment_p
    rounds = torch.randint(0, k + 1, (g,), generator=generator)
    used = torch.arange(k) < rounds[:, None]
    mix_aug_g = (torch.rand(g, k, generator=generator) < mix_augment_p) & used
    op = torch.where(used, torch.randint(0, 2, (g, k), generator=generator), -1)
    a, b = _beta_weights((g, k), beta, generator)
    fractal = torch.randint(0, fractals.shape[0], (g,), generator=generator)
    # Augment requests per group: starts first, then mixers (the pool's order below).
    group_start = torch.full((g,), -1)
    group_start[start_aug_g] = torch.arange(int(start_aug_g.sum()))
    group_mix = torch.full((g, k), -1)
    group_mix[mix_aug_g] = int(start_aug_g.sum()) + torch.arange(int(mix_aug_g.sum()))
    group_params = sample_augment_params(
        int(start_aug_g.sum() + mix_aug_g.sum()), severity, generator
    )
    of_row = position[groups[rows]]
    start_aug, mix_aug = start_aug_g[of_row], mix_aug_g[of_row]
    op, a, b, fractal = op[of_row], a[of_row], b[of_row], fractal[of_row]
    # Every augmented picture the plan asks for, as rows of one pool: starts first, then mixers
    # (each image augments its own pixels with its group's request).
    start_slot = torch.full((n,), -1)
    start_slot[start_aug] = torch.arange(int(start_aug.sum()))
    mix_slot = torch.full((n, k), -1)
    mix_slot[mix_aug] = int(start_aug.sum()) + torch.arange(int(mix_aug.sum()))
    sources = torch.cat([rows[start_aug], rows[:, None].expand(n, k)[mix_aug]])
    request = torch.cat([group_start[of_row][start_aug], group_mix[of_row][mix_aug]])
    params = AugmentParams(
        group_params.op[request], group_params.level[request], group_params.sign[request]
    )

    use_kernel = backend != "torch" and images.device.type == "cpu" and kernel_available()
    if backend == "kernel" and not use_kernel:
        raise ConfigError(
            f"backend 'kernel' needs CPU tensors and a C compiler (device {images.device}, "
            f"kernel built: {kernel_available()}). Valid choices: auto, kernel, torch"
        )
    if use_kernel:
        pool = images.new_empty((sources.numel(), *images.shape[1:]))
        if pool.numel():
            augment_kernel(
                tuple(images.shape[1:]),
                row_addresses(images, sources),
                row_addresses(pool, torch.arange(sources.numel())),
                params.op,
                op_coefficients(params, images.shape[-2], images.shape[-1]),
            )
        _run_kernel(
            images, masks, out, pool, fractals, rows, start_slot, mix_slot, fractal, op, a, b
        )
    else:
        pool = apply_augment(images[sources.to(images.device)], params)
        _run_torch(
            images, masks, out, pool, fractals, rows, start_slot, mix_slot, fractal, op, a, b
        )
    return out


def _check_groups(groups: torch.Tensor | None, n: int) -> torch.Tensor:
    if groups is None:
        return torch.arange(n)
    groups = torch.as_tensor(groups)
    if groups.shape != (n,) or groups.dtype != torch.int64 or (n and int(groups.min()) < 0):
        raise ConfigError(
            f"fractal_pixmix: groups must be int64 [{n}] with ids >= 0, got "
            f"{groups.dtype} {list(groups.shape)}"
        )
    return groups.cpu()


def _run_kernel(images, masks, out, pool, fractals, rows, start_slot, mix_slot, fractal, op, a, b):
    # Every picture a chain reads is addressed by raw pointer: nothing is gathered or copied.
    orig_p = row_addresses(images, rows)
    start_p = orig_p.copy()
    from_pool = start_slot >= 0
    if from_pool.any():
        start_p[from_pool.numpy()] = row_addresses(pool, start_slot[from_pool])
    mix_p = np.repeat(row_addresses(fractals, fractal)[:, None], op.shape[1], axis=1)
    mixes_pool = mix_slot >= 0
    if mixes_pool.any():
        mix_p[mixes_pool.numpy()] = row_addresses(pool, mix_slot[mixes_pool])
    pointers = {
        "orig": orig_p,
        "start": start_p,
        "mask": row_addresses(masks.view(torch.uint8), rows),
        "out": row_addresses(out, rows),
        "mix": mix_p,
    }
    mix_kernel(tuple(images.shape[1:]), pointers, op, a, b)


def _run_torch(images, masks, out, pool, fractals, rows, start_slot, mix_slot, fractal, op, a, b):
    device = images.device
    picture_bytes = images[0].numel()
    chunk = max(1, _TORCH_CHUNK_BYTES // picture_bytes)
    a, b = a.to(device), b.to(device)
    # Images with the same op sequence run the same kernels: one group per distinct sequence.
    if op.shape[1] == 0:  # k = 0: one group, no rounds (unique cannot take a 0-wide dim)
        sequences, group_of = op[:1], torch.zeros(op.shape[0], dtype=torch.long)
    else:
        sequences, group_of = torch.unique(op, dim=0, return_inverse=True)
    for g, sequence in enumerate(sequences):
        members_all = (group_of == g).nonzero().flatten()
        rounds = int((sequence >= 0).sum())
        for s in range(0, members_all.numel(), chunk):
            members = members_all[s : s + chunk]
            dev_rows = rows[members].to(device)
            start = images[dev_rows]
            from_pool = start_slot[members] >= 0
            if from_pool.any():
                start[from_pool.to(device)] = pool[start_slot[members][from_pool].to(device)]
            mixers = []
            for j in range(rounds):
                y = fractals[fractal[members].to(device)]
                slot = mix_slot[members, j]
                if (slot >= 0).any():
                    y[(slot >= 0).to(device)] = pool[slot[slot >= 0].to(device)]
                mixers.append(y)
            out[dev_rows] = mix_torch(
                images[dev_rows], masks[dev_rows], start, mixers, sequence[:rounds],
                a[members.to(device)], b[members.to(device)],
            )  # fmt: skip


class FractalPixMix(MaskedImageTransform):
    """Replace the non-task pixels of camera images by fractal PixMix (task pixels bit-exact).

    For each image key (uint8 [..., 3, H, W], any batch/time dims) it reads the mask key (bool
    [..., 1, H, W], True = task-related) and writes the augmented image to the out key (default:
    in place). Works on a ``TransformedEnv`` (specs unchanged), inside ``Compose``, and as the
    ``transform=`` of a replay buffer, where each sample sees fresh textures. Tensors stay on
    their device; the random plan comes from a CPU generator, so a seed gives the same images on
    CPU and GPU (up to +-1 grey level between the C and torch backends).

    Args:
        in_keys: Image keys; default the RGB keys of both cameras.
        out_keys: Where to write; default ``in_keys``.
        mask_keys: Mask key per image key; default the sibling ``mask`` key (``mmil.keys``).
        keep_keys: Optional second bool mask per image key whose True pixels are kept too (the
            union with the task mask is left unaugmented), e.g. the robot's own pixels
            (``mmil.keys.robot_mask_key``) so the policy still sees where its hand is
            (:func:`~mmil.transforms._base.kept_mask`).
        k: Maximum number of mixing rounds (PixMix k, 0..8).
        beta: Beta parameter of the mixing weights (PixMix beta).
        severity: Augment-op severity (levels ~ U(0.1, severity)).
        p: Probability that an image is augmented at all.
        start_augment_p: Probability that the chain starts from an augmented copy.
        mix_augment_p: Probability that a round mixes an augmented copy instead of the fractal.
        fractals: A :class:`FractalBank` or uint8 pictures [F, 3, S, S]; default a bank of
            ``num_fractals`` generated at first use.
        num_fractals: Size of the default bank.
        fractal_size: Side of the default bank's pictures.
        fractal_seed: Seed of the default bank.
        cache_dir: Folder caching the default bank on disk.
        seed: Seed of the plan generator (ignored if ``generator`` is given).
        generator: CPU generator for the random plan.
        backend: ``"auto"``, ``"kernel"`` (fused C kernel, CPU) or ``"torch"``.
        sample_dims: Leading dims that index independent samples; the images of the dims after
            them (the time steps of an observation window) share their sample's random plan, so
            the frames of a window get the same texture, as a camera would see them (and as
            :class:`~mmil.transforms.RandomCrop` shares its offset). None: every image draws its
            own plan.
        region: ``background`` (default, the paper's): PixMix the non-task pixels; ``task``
            (beyond the paper): PixMix the task mask's pixels instead and keep the rest (and the
            keep mask's pixels) bit-exact, a new surface for the task objects
            (``TrainConfig``'s ``aug_object_p``).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict(
        ...     {("observation", "head", "rgb"): torch.zeros(2, 3, 8, 8, dtype=torch.uint8),
        ...      ("observation", "head", "mask"): torch.zeros(2, 1, 8, 8, dtype=torch.bool)},
        ...     batch_size=[2])
        >>> t = FractalPixMix(in_keys=[("observation", "head", "rgb")], num_fractals=4,
        ...                   fractal_size=16, seed=0)
        >>> t(td)["observation", "head", "rgb"].shape
        torch.Size([2, 3, 8, 8])
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        *,
        mask_keys: Sequence[NestedKey] | None = None,
        keep_keys: Sequence[NestedKey] | None = None,
        k: int = 4,
        beta: float = 3.0,
        severity: float = 3.0,
        p: float = 1.0,
        start_augment_p: float = 0.5,
        mix_augment_p: float = 0.5,
        fractals: FractalBank | torch.Tensor | None = None,
        num_fractals: int = 256,
        fractal_size: int = 256,
        fractal_seed: int = 0,
        cache_dir: str | None = None,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        backend: str = "auto",
        sample_dims: int | None = None,
        region: str = "background",
    ) -> None:
        check_choice("backend", backend, BACKENDS)
        for name, value, lo, hi in (
            ("k", k, 0, MAX_ROUNDS),
            ("beta", beta, 1e-3, 1e3),
            ("severity", severity, 0.1, 10),
            ("p", p, 0, 1),
            ("start_augment_p", start_augment_p, 0, 1),
            ("mix_augment_p", mix_augment_p, 0, 1),
        ):
            if not lo <= value <= hi:
                raise ConfigError(f"FractalPixMix: {name}={value!r} is out of range [{lo}, {hi}]")
        super().__init__(
            in_keys, out_keys, mask_keys, keep_keys,
            seed=seed, generator=generator, sample_dims=sample_dims, region=region,
        )  # fmt: skip
        self.k, self.beta, self.severity, self.p = k, beta, severity, p
        self.start_augment_p, self.mix_augment_p = start_augment_p, mix_augment_p
        self.backend = backend
        if fractals is not None and not isinstance(fractals, FractalBank):
            fractals = FractalBank.from_images(fractals)  # checks the user's pictures
        self._bank = fractals
        self._bank_args = (num_fractals, fractal_size, fractal_seed, cache_dir)

    @property
    def bank(self) -> FractalBank:
        """The fractal bank (generated on first use: a few seconds for the default 256)."""
        if self._bank is None:
            n, size, seed, cache_dir = self._bank_args
            self._bank = FractalBank(n, size, seed=seed, cache_dir=cache_dir)
        return self._bank

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for out_key, image, mask in self.masked_images(next_tensordict):
            next_tensordict.set(out_key, self.augment(image, mask))
        return next_tensordict

    def augment(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """PixMix one uint8 image tensor [..., 3, H, W] given its bool mask [..., 1, H, W]."""
        shape = image.shape
        flat = image.reshape(-1, *shape[-3:]).contiguous()
        flat_mask = mask.reshape(-1, 1, *shape[-2:]).contiguous()
        fractals = self.bank.resized(shape[-2], shape[-1], image.device)
        out = fractal_pixmix(
            flat, flat_mask, fractals, self.generator,
            k=self.k, beta=self.beta, severity=self.severity, p=self.p,
            start_augment_p=self.start_augment_p, mix_augment_p=self.mix_augment_p,
            backend=self.backend, groups=self._groups(shape[:-3]),
        )  # fmt: skip
        return out.view(shape)

    def _groups(self, lead: torch.Size) -> torch.Tensor | None:
        if self.sample_dims is None:
            return None
        samples, frames = self.sample_layout(lead)
        return torch.arange(samples).repeat_interleave(frames)
