"""Two-view triangulation of the hand point, with the reprojection error that gates it.

Undistort both detections to normalised image coordinates, solve the linear (DLT) two-view problem
with `cv2.triangulatePoints`, then measure how far the 3D point reprojects from each detection in
pixels (with distortion). A large error means the two detections are not the same physical point
(a wrong blob, a landmark jitter, a desynchronised frame) and the frame must not become a target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration


@dataclass(frozen=True)
class Triangulation:
    """Per-frame 3D points (N, 3), per-view reprojection errors (N, 2) in px, and depth sanity (N,)."""

    points: np.ndarray
    reprojection_error_px: np.ndarray
    in_front: np.ndarray  # True where the point lies in front of both cameras

    @property
    def max_error_px(self) -> np.ndarray:
        return self.reprojection_error_px.max(axis=1)


def _normalised(camera: CameraCalibration, uv: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), camera.K, camera.dist).reshape(-1, 2)


def triangulate(calibration: StereoCalibration, uv_left: np.ndarray, uv_right: np.ndarray) -> Triangulation:
    """Triangulate N pixel correspondences (N, 2) + (N, 2); rows with NaN give NaN points."""
    import cv2

    uv_left = np.asarray(uv_left, dtype=np.float64).reshape(-1, 2)
    uv_right = np.asarray(uv_right, dtype=np.float64).reshape(-1, 2)
    n = len(uv_left)
    points = np.full((n, 3), np.nan)
    errors = np.full((n, 2), np.inf)
    in_front = np.zeros(n, dtype=bool)
    ok = np.isfinite(uv_left).all(axis=1) & np.isfinite(uv_right).all(axis=1)
    if not ok.any():
        return Triangulation(points, errors, in_front)

    left, right = calibration.left, calibration.right
    P_left = left.T_camera_world[:3]
    P_right = right.T_camera_world[:3]
    homogeneous = cv2.triangulatePoints(P_left, P_right, _normalised(left, uv_left[ok]).T, _normalised(right, uv_right[ok]).T)
    with np.errstate(divide="ignore", invalid="ignore"):
        solved = (homogeneous[:3] / homogeneous[3]).T
    points[ok] = solved
    finite = ok.copy()
    finite[ok] = np.isfinite(solved).all(axis=1)
    if finite.any():
        errors[finite, 0] = np.linalg.norm(left.project(points[finite]) - uv_left[finite], axis=1)
        errors[finite, 1] = np.linalg.norm(right.project(points[finite]) - uv_right[finite], axis=1)
        in_front[finite] = (left.depth(points[finite]) > 0) & (right.depth(points[finite]) > 0)
    points[~finite] = np.nan
    return Triangulation(points, errors, in_front)


def default_gate_px(calibration: StereoCalibration) -> float:
    """Reprojection gate that scales with the image: 1% of the larger image diagonal, at least 1 px.

    8 px at 640x480, 1.2 px at 84x84. Detections of the same point agree far better than that; two
    different points almost never reproject that well.
    """
    diagonal = max(np.hypot(cam.width, cam.height) for cam in (calibration.left, calibration.right))
    return max(1.0, 0.01 * float(diagonal))
