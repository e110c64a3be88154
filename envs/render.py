"""Camera images and ground-truth masks from MuJoCo's offscreen renderer.

:class:`CameraRig` renders, per camera, an RGB frame and a segmentation frame; the segmentation
gives (object id, object type) per pixel, from which the task-object mask and the robot's
self-mask follow by table lookup (pixel-accurate: the same rasterisation as the RGB frame).

The OpenGL context is created on the first render, not in the constructor: forking a process
after it owns an EGL context hangs the child, so an env built in a parent and used in a worker
must not have rendered yet.

Both frames of a camera come from one OpenGL context and one scene update (MuJoCo's ``mjr_*`` /
``mjv_*`` calls, not ``mujoco.Renderer``): the RGB pass, then the same scene again with MuJoCo's
segment / id-colour flags, read back as raw bytes and decoded here. ``mujoco.Renderer``'s own
segmentation mode needs a second renderer
(a second context to switch to for every frame) and decodes ids through a per-frame Python pass
over every pixel's three channels; on llvmpipe the context switches alone cost more than the
second pass (``benchmarks/env_step.py``). The decoding follows MuJoCo's convention: a geom of
segment id ``s`` is drawn in colour ``s + 1`` (little-endian RGB), background is 0.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from mmil.errors import SimulationError

# Comparing the type channel with this int, not the enum, is ~500x faster.
_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)
_SITE = int(mujoco.mjtObj.mjOBJ_SITE)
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
        masks: also render the segment pass the masks come from (else the masks are None, which
            saved about 35 % of the rendering time at 128x96 in ``benchmarks/env_step.py``).
        task_sites: site ids drawn as task objects too (a goal marker that is a site, not a geom,
            as Meta-World's).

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
        task_sites: np.ndarray | None = None,
    ) -> None:
        self.model, self.cameras = model, cameras
        self.height, self.width, self.masks = height, width, masks
        # Index 0 is the background (id -1); geom g sits at g + 1.
        self._labels = np.zeros(model.ngeom + 1, dtype=np.uint8)
        self._labels[np.asarray(task_geoms) + 1] = _TASK
        self._labels[np.asarray(robot_geoms) + 1] = _ROBOT
        self._site_labels = np.zeros(model.nsite + 1, dtype=np.uint8)
        if task_sites is not None:
            self._site_labels[np.asarray(task_sites, dtype=int) + 1] = _TASK
        self._gl: mujoco.GLContext | None = None
        self._context: mujoco.MjrContext | None = None
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera_ids = {}
        for cam in cameras:
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
            if cam_id < 0:
                names = [model.camera(i).name for i in range(model.ncam)]
                raise SimulationError(f"camera {cam!r} does not exist. Available cameras: {names}")
            self._camera_ids[cam] = cam_id
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._bytes = np.empty((height, width, 3), dtype=np.uint8)

    def _open(self) -> None:
        # The model's offscreen buffer must be at least the image size.
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, self.width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, self.height)
        try:
            self._gl = mujoco.GLContext(self.width, self.height)
            self._gl.make_current()
            self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        except mujoco.FatalError as error:
            backend = os.environ.get("MUJOCO_GL", "(unset)")
            raise SimulationError(
                f"MuJoCo could not create an OpenGL context (MUJOCO_GL={backend}): {error}. "
                "MuJoCo fixes its backend when first imported; import mmil before mujoco or "
                "torchrl.envs, or set MUJOCO_GL=egl (headless) or glfw (with a display)"
            ) from error
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)

    def _draw(self) -> np.ndarray:
        """Render the current scene and read it back, bottom row first, into ``self._bytes``."""
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._bytes, None, self._rect, self._context)
        return self._bytes

    def _labels_of_pixels(self) -> np.ndarray:
        """Segment pass of the current scene -> per-pixel label (0, _TASK, _ROBOT), top row first."""
        scene = self._scene
        flags = scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            pixels = self._draw()
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        # Colour s + 1 <- scene geom of segment id s; only geoms of the model carry labels.
        by_colour = np.zeros(scene.ngeom + 1, dtype=np.uint8)
        for geom in scene.geoms[: scene.ngeom]:
            if geom.segid >= 0 and geom.objtype == _GEOM:
                by_colour[geom.segid + 1] = self._labels[geom.objid + 1]
            elif geom.segid >= 0 and geom.objtype == _SITE:
                by_colour[geom.segid + 1] = self._site_labels[geom.objid + 1]
        if scene.ngeom < 255:
            colour = pixels[..., 0]
        else:
            colour = pixels[..., 0].astype(np.int64) | (pixels[..., 1].astype(np.int64) << 8)
            colour |= pixels[..., 2].astype(np.int64) << 16
        return by_colour[np.minimum(colour, scene.ngeom)][::-1]

    def blank(self) -> dict[str, tuple]:
        """What :meth:`render` returns, black and empty, without rendering: the frames of a step
        that no policy reads (``render_every`` of the envs)."""
        rgb = np.zeros((3, self.height, self.width), np.uint8)
        mask = np.zeros((1, self.height, self.width), bool) if self.masks else None
        return {cam: (rgb, mask, mask) for cam in self.cameras}

    def render(self, data: mujoco.MjData) -> dict[str, tuple]:
        """Per camera: RGB uint8 [3, H, W], task mask bool [1, H, W], robot mask bool [1, H, W]
        (the masks are None without ``masks``)."""
        if self._gl is None:
            self._open()
        self._gl.make_current()
        out = {}
        for cam in self.cameras:
            self._camera.fixedcamid = self._camera_ids[cam]
            mujoco.mjv_updateScene(
                self.model,
                data,
                self._option,
                None,
                self._camera,
                mujoco.mjtCatBit.mjCAT_ALL,
                self._scene,
            )
            # One copy: flip to top row first and go channels-first at once.
            rgb = np.ascontiguousarray(self._draw()[::-1].transpose(2, 0, 1))
            if not self.masks:
                out[cam] = (rgb, None, None)
                continue
            labels = self._labels_of_pixels()
            out[cam] = (rgb, (labels == _TASK)[None], (labels == _ROBOT)[None])
        return out

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
        if self._gl is not None:
            self._gl.free()
        self._gl = self._context = None
