"""Camera images and ground-truth masks from MuJoCo's offscreen renderer.

:class:`CameraRig` renders, per camera, an RGB frame and a segmentation frame; the segmentation
gives (object id, object type) per pixel, from which the task-object mask and the robot's
self-mask follow by table lookup (pixel-accurate: the same rasterisation as the RGB frame).

The OpenGL context is created on the first render, not in the constructor: forking a process
after it owns an EGL context hangs the child, so an env built in a parent and used in a worker
must not have rendered yet.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from mmil.errors import SimulationError

# Comparing the type channel with this int, not the enum, is ~500x faster.
_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)
_TASK, _ROBOT = 1, 2


class CameraRig:
    """RGB, task-object mask and robot mask for a set of cameras.

    Args:
        model: the physics model.
        cameras: camera names.
        height: image height (pixels).
        width: image width (pixels).
        task_geoms: geom ids of the task objects.
        robot_geoms: geom ids of the robot.
        masks: also render the segmentation frames the masks come from (else the masks are
            None, which saves about 40 % of the rendering time).

    Examples:
        >>> from mmil.envs.scene import build_scene
        >>> from mmil.envs.variants import get_variant
        >>> model = build_scene(get_variant("pick_bottle_from_shelf", "id")).compile()
        >>> rig = CameraRig(model, ("head",), 96, 128, np.array([0]), np.array([1]))
        >>> frames = rig.render(mujoco.MjData(model))
        >>> frames["head"][0].shape, frames["head"][1].dtype
        ((3, 96, 128), dtype('bool'))
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: tuple[str, ...],
        height: int,
        width: int,
        task_geoms: np.ndarray,
        robot_geoms: np.ndarray,
        masks: bool = True,
    ) -> None:
        self.model, self.cameras = model, cameras
        self.height, self.width, self.masks = height, width, masks
        # Index 0 is the background (id -1); geom g sits at g + 1.
        self._labels = np.zeros(model.ngeom + 1, dtype=np.uint8)
        self._labels[np.asarray(task_geoms) + 1] = _TASK
        self._labels[np.asarray(robot_geoms) + 1] = _ROBOT
        self._rgb: mujoco.Renderer | None = None
        self._seg: mujoco.Renderer | None = None

    def _open(self) -> None:
        # The model's offscreen buffer must be at least the image size.
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, self.width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, self.height)
        try:
            self._rgb = mujoco.Renderer(self.model, self.height, self.width)
        except mujoco.FatalError as error:
            backend = os.environ.get("MUJOCO_GL", "(unset)")
            raise SimulationError(
                f"MuJoCo could not create an OpenGL context (MUJOCO_GL={backend}): {error}. "
                "MuJoCo fixes its backend when first imported; import mmil before mujoco or "
                "torchrl.envs, or set MUJOCO_GL=egl (headless) or glfw (with a display)"
            ) from error
        if self.masks:
            self._seg = mujoco.Renderer(self.model, self.height, self.width)
            self._seg.enable_segmentation_rendering()

    def render(self, data: mujoco.MjData) -> dict[str, tuple]:
        """Per camera: RGB uint8 [3, H, W], task mask bool [1, H, W], robot mask bool [1, H, W]
        (the masks are None without ``masks``)."""
        if self._rgb is None:
            self._open()
        out = {}
        for cam in self.cameras:
            self._rgb.update_scene(data, cam)
            rgb = np.ascontiguousarray(self._rgb.render().transpose(2, 0, 1))
            if self._seg is None:
                out[cam] = (rgb, None, None)
                continue
            self._seg.update_scene(data, cam)
            seg = self._seg.render()
            ids = np.where(seg[..., 1] == _GEOM, seg[..., 0] + 1, 0)
            labels = self._labels[ids]
            out[cam] = (
                rgb,
                (labels == _TASK)[None],
                (labels == _ROBOT)[None],
            )
        return out

    def close(self) -> None:
        for renderer in (self._rgb, self._seg):
            if renderer is not None:
                renderer.close()
        self._rgb = self._seg = None
