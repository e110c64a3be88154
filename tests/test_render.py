"""CameraRig: one context and one scene update per camera give MuJoCo's own images and segments."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mmil.envs import make_env
from mmil.envs.render import CameraRig
from mmil.errors import SimulationError
from mmil.keys import CAMERAS


@pytest.mark.parametrize("task", ["pick_bottle_from_shelf", "place_banana_on_plate"])
def test_frames_and_masks_equal_mujocos_renderer_pixel_for_pixel(task):
    env = make_env(task, "id", seed=0)
    env.reset()
    base = env.base_env
    model, data = base.sim.model, base.sim.data
    rig = base.cameras
    frames = rig.render(data)
    reference = mujoco.Renderer(model, *base.image_size)
    segments = mujoco.Renderer(model, *base.image_size)
    segments.enable_segmentation_rendering()
    task_ids, robot_ids = set(base.task.task_geoms.tolist()), set(base.task.robot_geoms.tolist())
    try:
        for cam in CAMERAS:
            reference.update_scene(data, cam)
            np.testing.assert_array_equal(frames[cam][0], reference.render().transpose(2, 0, 1))
            segments.update_scene(data, cam)
            seg = segments.render()
            geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
            task_mask = np.isin(geom, list(task_ids))
            robot_mask = np.isin(geom, list(robot_ids))
            assert task_mask.any() or cam == "in_hand"
            np.testing.assert_array_equal(frames[cam][1][0], task_mask)
            np.testing.assert_array_equal(frames[cam][2][0], robot_mask)
    finally:
        reference.close()
        segments.close()
        env.close()


def test_unknown_camera_lists_the_available_ones():
    env = make_env("pick_bottle_from_shelf", "id", seed=0)
    try:
        with pytest.raises(SimulationError, match="camera 'wrist' does not exist. Available"):
            CameraRig(env.base_env.sim.model, ("wrist",), 96, 128, np.array([0]), np.array([1]))
    finally:
        env.close()
