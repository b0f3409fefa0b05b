"""Calibration of the sim cameras, in the project's one calibration format (`hand_tracking.calibration`).

MuJoCo cameras look down their -z axis with +y up; OpenCV cameras look down +z with +y down. So
`T_world_camera` (the camera's pose in the world, OpenCV axes) is MuJoCo's camera frame with its y
and z axes flipped. MuJoCo renders square pixels with a vertical field of view `fovy`:
f = (H / 2) / tan(fovy / 2) for both axes; with OpenCV's convention that pixel (0, 0) is the *centre*
of the top-left pixel, the principal point is ((W - 1) / 2, (H - 1) / 2). Rendered images are
undistorted (`dist` all zeros).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT
from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration

MUJOCO_TO_OPENCV_AXES = np.diag([1.0, -1.0, -1.0])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    focal = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def calibration_from_mujoco(model: Any, data: Any, camera: str, width: int, height: int) -> CameraCalibration:
    """Calibration of a MuJoCo camera for `width` x `height` images (camera poses must be computed:
    call after `mj_forward`, or `mj_kinematics` + `mj_camlight`)."""
    cam = model.camera(camera)
    if model.cam_projection[cam.id] != 0:
        raise ValueError(f"Camera '{camera}' is orthographic; only perspective cameras are calibrated.")
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam.id].reshape(3, 3) @ MUJOCO_TO_OPENCV_AXES
    T[:3, 3] = data.cam_xpos[cam.id]
    return CameraCalibration(
        width=width,
        height=height,
        K=intrinsics_from_fovy(float(model.cam_fovy[cam.id]), width, height),
        dist=np.zeros(5),
        T_world_camera=T,
    )


def stereo_calibration_from_mujoco(model: Any, data: Any, width: int, height: int) -> StereoCalibration:
    """The `left`/`right` pair, as `meta/mimicplay.json` stores it."""
    return StereoCalibration(
        calibration_from_mujoco(model, data, CAMERA_LEFT, width, height),
        calibration_from_mujoco(model, data, CAMERA_RIGHT, width, height),
    )
