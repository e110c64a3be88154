"""GradCAM pixel attribution of the predicted action w.r.t. each camera's encoder feature maps.

As in the paper's qualitative analysis (Selvaraju et al., 2017): for every camera, the gradients
of a scalar target with respect to the encoder trunk's feature map ``A`` (C x h x w, the last of
the To observation steps) are averaged over space into channel weights ``w_c``; the map is
``ReLU(sum_c w_c A_c)``, upsampled to the image and scaled to [0, 1]. The target is the L2 norm
of the executed part of the predicted action chunk (a regression policy has no class score;
the norm responds to whatever drives the motion). The DDIM chain is differentiated end to end
with fixed sampling noise, so the attribution is that of the action actually predicted.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import Tensor

from mmil.policies import DiffusionPolicy


def gradcam(
    policy: DiffusionPolicy,
    obs: TensorDictBase,
    generator: torch.Generator | None = None,
    positive_only: bool = True,
) -> dict[str, Tensor]:
    """GradCAM maps of one observation window.

    Args:
        policy: the policy (put it in ``eval()`` mode).
        obs: batch [1] with ``("observation", cam, "rgb")`` uint8 [1, To, 3, h, w] and
            ``("observation", "proprio")`` [1, To, P] (the policy's input contract).
        generator: sampling noise of the DDIM chain (fixed for reproducible maps).
        positive_only: GradCAM's ReLU; ``False`` keeps negative evidence too (maps in [-1, 1]).

    Returns:
        camera -> float [h, w] map in [0, 1] (all zeros where no pixel pushes the action).

    Examples:
        >>> from mmil.policies import PolicyConfig, random_batch
        >>> policy = DiffusionPolicy(PolicyConfig.preset("smoke", method="am")).eval()
        >>> maps = gradcam(policy, random_batch(policy.config, 1).exclude("action"))
        >>> sorted(maps), tuple(maps["head"].shape) == policy.config.image_shape
        (['head', 'in_hand'], True)
    """
    cfg = policy.config
    features: dict[str, Tensor] = {}
    handles = []

    def keep(cam: str):
        def hook(_module, _inputs, output: Tensor) -> Tensor:
            if not output.requires_grad:
                output = output.detach().requires_grad_(True)
            output.retain_grad()
            features[cam] = output
            return output

        return hook

    for cam, encoder in policy.encoders.items():
        handles.append(encoder.trunk.register_forward_hook(keep(cam)))
    try:
        with torch.enable_grad():
            encoded = policy.encode(obs)
            chunk = policy.normalizer.unnormalize_action(
                policy.sample(encoded.global_cond, generator)
            )
            start = cfg.n_obs_steps - 1
            target = chunk[:, start : start + cfg.n_action_steps].norm()
            target.backward()
    finally:
        for h in handles:
            h.remove()
        policy.zero_grad(set_to_none=True)
    maps = {}
    for cam, feat in features.items():
        # The trunk saw B * To images; attribute the newest observation step.
        a, g = feat[-1].detach(), feat.grad[-1]
        weights = g.mean(dim=(1, 2))
        cam_map = (weights[:, None, None] * a).sum(0)
        if positive_only:
            cam_map = F.relu(cam_map)
        cam_map = F.interpolate(
            cam_map[None, None], size=cfg.image_shape, mode="bilinear", align_corners=False
        )[0, 0]
        peak = cam_map.abs().max()
        maps[cam] = cam_map / peak if peak > 0 else cam_map
    return maps
