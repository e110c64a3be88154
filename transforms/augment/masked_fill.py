"""Background masking: every pixel outside the kept masks becomes one fixed colour.

Beyond the paper. Fractal PixMix teaches the policy to ignore the non-task pixels by showing it
many random ones; masking removes them instead, in training **and** at test time, so the policy
never sees a background at all (ARRO, "Augmented Reality for RObots", Mirjalili et al. 2025,
masks everything but the gripper and the task objects at both times). What the policy then
depends on is the mask: at test time it comes from the same t=0 detection and tracking as in
training (:class:`~mmil.transforms.MaskTracker` running online on the evaluation env), or, to
measure what tracking errors cost, from the simulator's ground truth.

The pixels kept are the task mask united with a keep mask (the robot's own pixels, so that the
policy still sees its gripper: ``keep_keys``); everything else is set to ``fill``. The transform
is deterministic, so one implementation serves a replay buffer's batches and a live env alike.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"rgb": torch.full((3, 2, 2), 200, dtype=torch.uint8),
    ...                  "mask": torch.tensor([[[True, False], [False, False]]])}, [])
    >>> MaskedFill(in_keys=["rgb"], mask_keys=["mask"], fill=(0, 0, 0))(td)["rgb"][0].tolist()
    [[200, 0], [0, 0]]
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from .._base import MaskedImageTransform, check_fill

#: The fill of the masked-out pixels: black, the colour no scene of the benchmark is made of.
DEFAULT_FILL: tuple[int, int, int] = (0, 0, 0)


class MaskedFill(MaskedImageTransform):
    """Set every non-kept pixel of camera images to one fixed RGB colour.

    Key contract: ``in_keys = [("observation", cam, "rgb") ...]`` (uint8 ``[..., 3, H, W]``),
    reading the bool ``[..., 1, H, W]`` mask beside each (``mask_keys``, default the sibling
    ``("observation", cam, "mask")``) and optionally a keep mask (``keep_keys``, e.g.
    ``("observation", cam, "robot_mask")``); ``out_keys`` default to ``in_keys``. Shapes and
    dtypes are unchanged. Works on any batch shape, in a replay buffer (``forward``) and on a
    ``TransformedEnv`` (reset and step alike).

    Args:
        in_keys: Image keys; default the RGB keys of both cameras.
        out_keys: Where to write; default ``in_keys``.
        mask_keys: Task mask key per image key (True = kept).
        keep_keys: Optional second mask per image key whose True pixels are kept too.
        fill: The RGB colour of every other pixel, three integers in [0, 255].

    Raises:
        ConfigError: ``fill`` is not three integers in [0, 255], or the keys do not pair up.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from mmil.keys import mask_key, rgb_key, robot_mask_key
        >>> td = TensorDict({rgb_key("head"): torch.full((2, 3, 4, 4), 90, dtype=torch.uint8),
        ...                  mask_key("head"): torch.zeros(2, 1, 4, 4, dtype=torch.bool),
        ...                  robot_mask_key("head"): torch.ones(2, 1, 4, 4, dtype=torch.bool)}, [2])
        >>> t = MaskedFill(in_keys=[rgb_key("head")], keep_keys=[robot_mask_key("head")])
        >>> int(t(td)[rgb_key("head")].min())  # all robot pixels: nothing filled
        90
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        *,
        mask_keys: Sequence[NestedKey] | None = None,
        keep_keys: Sequence[NestedKey] | None = None,
        fill: Sequence[int] = DEFAULT_FILL,
    ) -> None:
        fill = check_fill("MaskedFill", fill)
        super().__init__(
            in_keys, out_keys, mask_keys, keep_keys, seed=0, generator=None, sample_dims=None
        )
        self.fill = fill

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for out_key, image, mask in self.masked_images(next_tensordict):
            colour = torch.tensor(self.fill, dtype=torch.uint8, device=image.device)
            next_tensordict.set(out_key, torch.where(mask, image, colour.view(3, 1, 1)))
        return next_tensordict
