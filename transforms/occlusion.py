"""A camera that shows nothing: whole images replaced by one colour, at test time.

The paper's claim for several cameras is that when one view is disturbed the policy still has
another. :class:`OccludeCameras` is the intervention that tests it: the named cameras' images
become one fixed colour (black by default, the fill of the background masks, so that a masked
policy sees an occluded camera as a view with neither task nor robot in it) before the policy
reads them. ``python -m mmil.eval --occlude CAM`` appends it to the evaluation env after the
test-time masks, so a tracker still follows the real images.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from mmil.keys import rgb_key
    >>> td = TensorDict({rgb_key("head"): torch.full((3, 2, 2), 90, dtype=torch.uint8),
    ...                  rgb_key("in_hand"): torch.full((3, 2, 2), 90, dtype=torch.uint8)}, [])
    >>> out = OccludeCameras(["in_hand"])(td)
    >>> int(out[rgb_key("in_hand")].max()), int(out[rgb_key("head")].min())
    (0, 90)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from mmil.errors import ConfigError, TransformInputError
from mmil.keys import check_camera_name, rgb_key

from ._base import ImageTransform, check_fill, get_checked
from .augment.masked_fill import DEFAULT_FILL


class OccludeCameras(ImageTransform):
    """Set every pixel of the named cameras' RGB images to ``fill``.

    Key contract: reads and writes ``("observation", cam, "rgb")`` (uint8 ``[..., 3, H, W]``) of
    each camera in ``cameras``; shapes and dtypes unchanged, other keys untouched. Works on a
    ``TransformedEnv`` (reset and step) and on a batch alike.

    Args:
        cameras: the cameras to occlude (at least one).
        fill: their colour, three integers in [0, 255].

    Raises:
        ConfigError: no camera, a camera name that cannot be one, a repeated camera, or a bad
            ``fill``.
    """

    def __init__(self, cameras: Sequence[str], fill: Sequence[int] = DEFAULT_FILL) -> None:
        cameras = tuple(cameras)
        if not cameras:
            raise ConfigError("OccludeCameras needs at least one camera to occlude")
        for cam in cameras:
            check_camera_name("camera to occlude", cam)
        if len(set(cameras)) != len(cameras):
            raise ConfigError(f"cameras to occlude repeat a name: {', '.join(cameras)}")
        fill = check_fill("OccludeCameras", fill)
        keys = [rgb_key(cam) for cam in cameras]
        super().__init__(in_keys=keys, out_keys=keys)
        self.cameras = cameras
        self.fill = fill

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for key in self.in_keys:
            image = get_checked(next_tensordict, key, "image", "OccludeCameras")
            if image.dtype != torch.uint8 or image.ndim < 3 or image.shape[-3] != 3:
                raise TransformInputError(
                    f"OccludeCameras: image {key!r} has dtype {image.dtype} and shape "
                    f"{tuple(image.shape)}; expected uint8 [..., 3, H, W]"
                )
            colour = torch.tensor(self.fill, dtype=torch.uint8, device=image.device)
            next_tensordict.set(key, colour.view(3, 1, 1).expand(image.shape).clone())
        return next_tensordict
