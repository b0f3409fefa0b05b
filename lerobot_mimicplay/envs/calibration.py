"""Pinhole calibration of the sim cameras in OpenCV conventions, as `meta/mimicplay.json` stores it.

MuJoCo cameras look down their -z axis with +y up; OpenCV cameras look down +z with +y down. So
`T_world_camera` (the camera's pose in the world, OpenCV axes) is MuJoCo's camera frame with its y
and z axes flipped. MuJoCo renders square pixels with a vertical field of view `fovy`:
f = (H / 2) / tan(fovy / 2) for both axes; with OpenCV's convention that pixel (0, 0) is the *centre*
of the top-left pixel, the principal point is ((W - 1) / 2, (H - 1) / 2). The images are undistorted
(`dist` all zeros).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

MUJOCO_TO_OPENCV_AXES = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics `K` (3x3), distortion `dist` (5,), pose `T_world_camera` (4x4, OpenCV axes), image size."""

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    T_world_camera: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, dtype=float).tolist(),
            "dist": np.asarray(self.dist, dtype=float).tolist(),
            "T_world_camera": np.asarray(self.T_world_camera, dtype=float).tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraCalibration:
        missing = [key for key in ("width", "height", "K", "dist", "T_world_camera") if key not in data]
        if missing:
            raise ValueError(f"Camera calibration lacks {missing}; expected width, height, K, dist, T_world_camera.")
        K = np.asarray(data["K"], dtype=float)
        T = np.asarray(data["T_world_camera"], dtype=float)
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise ValueError(f"Calibration K must be 3x3 and T_world_camera 4x4; got {K.shape} and {T.shape}.")
        return cls(int(data["width"]), int(data["height"]), K, np.asarray(data["dist"], dtype=float), T)

    @property
    def T_camera_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_camera)

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 2) pixel coordinates (u right, v down); points behind give NaN."""
        points = np.atleast_2d(np.asarray(points_world, dtype=float))
        T = self.T_camera_world
        cam = points @ T[:3, :3].T + T[:3, 3]
        uv = cam @ np.asarray(self.K).T
        with np.errstate(divide="ignore", invalid="ignore"):
            pixels = uv[:, :2] / uv[:, 2:3]
        pixels[cam[:, 2] <= 0] = np.nan
        return pixels


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    focal = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def calibration_from_mujoco(model: Any, data: Any, camera: str, width: int, height: int) -> CameraCalibration:
    """Calibration of a MuJoCo camera after `mj_forward` (or any step) for images of `width` x `height`."""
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
