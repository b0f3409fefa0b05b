"""Synthetic stereo footage with known ground truth, for tests and for trying the tracker.

A coloured ball (the "marker") moves along a known 3D path and is drawn, anti-aliased by
supersampling, into two cameras with known K and pose; a board can be drawn the same way. Because
the truth is known exactly, the recovered 3D path and calibration can be checked numerically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration


def look_at(eye: np.ndarray, target: np.ndarray, world_up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """T_world_camera (OpenCV axes) of a camera at `eye` looking at `target`, image up = world up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, world_up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def stereo_rig(width: int = 320, height: int = 240, fovy_deg: float = 50.0, baseline_m: float = 0.8,
               distance_m: float = 1.0, target=(0.0, 0.0, 0.0), dist=None) -> StereoCalibration:
    """Two cameras `baseline_m` apart, both `distance_m` from `target`, looking at it from above-front."""
    f = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    target = np.asarray(target, float)
    half = baseline_m / 2
    depth = np.sqrt(max(distance_m**2 - half**2, 1e-6))
    eyes = [target + np.array([side * half, -depth * 0.8, depth * 0.6]) for side in (-1, 1)]
    coefficients = np.zeros(5) if dist is None else np.asarray(dist, float)
    left, right = (CameraCalibration(width, height, K, coefficients, look_at(eye, target)) for eye in eyes)
    return StereoCalibration(left, right)


def _background(height: int, width: int, seed: int) -> np.ndarray:
    """A textured, colour-neutral background (greys and browns), never the marker colour."""
    rng = np.random.default_rng(seed)
    import cv2

    noise = rng.integers(60, 200, (height // 8 + 1, width // 8 + 1, 1), dtype=np.uint8)
    grey = cv2.resize(noise, (width, height), interpolation=cv2.INTER_LINEAR)[..., None]
    tint = np.array([1.0, 0.9, 0.75])
    return np.clip(grey * tint, 0, 255).astype(np.uint8)


def render_marker(camera: CameraCalibration, point: np.ndarray | None, radius_m: float, background: np.ndarray,
                  colour=(30, 200, 40), supersample: int = 8) -> np.ndarray:
    """RGB image of a ball at `point` (None: no ball) over `background`, anti-aliased by supersampling."""
    import cv2

    image = background.copy()
    if point is None or camera.depth(point[None])[0] <= radius_m:
        return image
    # The ball's outline is (to first order) a disc around the projected centre with radius f r / z.
    centre = camera.project(point[None])[0]
    radius_px = camera.K[0, 0] * radius_m / camera.depth(point[None])[0]
    pad = int(np.ceil(radius_px + 2))
    x0, y0 = int(np.floor(centre[0])) - pad, int(np.floor(centre[1])) - pad
    size = 2 * pad + 2
    s = supersample
    # Supersampled patch: sub-pixel (i, j) covers pixel (x0 + i // s, y0 + j // s); centres at (k + 0.5)/s - 0.5.
    offsets = (np.arange(size * s) + 0.5) / s - 0.5
    xs, ys = np.meshgrid(x0 + offsets, y0 + offsets)
    inside = ((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius_px**2).astype(np.float32)
    coverage = cv2.resize(inside, (size, size), interpolation=cv2.INTER_AREA)
    h, w = image.shape[:2]
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x0 + size, w), min(y0 + size, h)
    if ix0 >= ix1 or iy0 >= iy1:
        return image
    alpha = coverage[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0, None]
    patch = image[iy0:iy1, ix0:ix1].astype(np.float32)
    image[iy0:iy1, ix0:ix1] = np.clip(patch * (1 - alpha) + np.array(colour, np.float32) * alpha, 0, 255).astype(np.uint8)
    return image


def helix_path(frames: int, centre=(0.0, 0.0, 0.05), radius_m: float = 0.12, height_m: float = 0.15,
               turns: float = 1.5) -> np.ndarray:
    """A smooth 3D path (frames, 3): a rising helix, so all three axes move."""
    t = np.linspace(0.0, 1.0, frames)
    angle = 2 * np.pi * turns * t
    return np.asarray(centre) + np.stack([radius_m * np.cos(angle), radius_m * np.sin(angle), height_m * t], axis=1)


def write_stereo_videos(directory: str | Path, calibration: StereoCalibration, path: np.ndarray, fps: float = 20.0,
                        radius_m: float = 0.02, hidden: set[int] | frozenset[int] = frozenset(),
                        right_frames: int | None = None, right_fps: float | None = None) -> tuple[Path, Path]:
    """Write left.mp4 / right.mp4 of the marker along `path`; frames in `hidden` show no marker.

    `right_frames` / `right_fps` make a deliberately mismatched pair, for the error paths.
    """
    from lerobot_mimicplay.hand_tracking.video_io import VideoWriter

    directory = Path(directory)
    outputs = []
    for name, camera, frames, rate in (
        ("left", calibration.left, len(path), fps),
        ("right", calibration.right, right_frames or len(path), right_fps or fps),
    ):
        background = _background(camera.height, camera.width, seed=0 if name == "left" else 1)
        with VideoWriter(directory / f"{name}.mp4", rate, camera.width, camera.height) as writer:
            for index in range(frames):
                point = None if index in hidden or index >= len(path) else path[index]
                writer.write(render_marker(camera, point, radius_m, background))
        outputs.append(directory / f"{name}.mp4")
    return outputs[0], outputs[1]


def render_board(camera: CameraCalibration, board_image: np.ndarray, metres_per_pixel: float,
                 T_world_board: np.ndarray, margin_px: int = 0) -> np.ndarray:
    """RGB image of a planar board (board frame: OpenCV's, z = 0 on the face) posed in the world."""
    import cv2

    # Warped at four times the size and area-averaged down, so board edges are anti-aliased like a real image.
    big = camera.resized(4 * camera.width, 4 * camera.height)
    T_camera_board = camera.T_camera_world @ T_world_board
    R, t = T_camera_board[:3, :3], T_camera_board[:3, 3]
    # Board-image pixel (u, v) (centres at integers) -> board point ((u + 0.5 - margin) m, (v + 0.5 - margin) m, 0).
    A = np.array([[metres_per_pixel, 0, (0.5 - margin_px) * metres_per_pixel],
                  [0, metres_per_pixel, (0.5 - margin_px) * metres_per_pixel], [0, 0, 1]])
    H = big.K @ np.stack([R[:, 0], R[:, 1], t], axis=1) @ A
    grey = cv2.warpPerspective(board_image, H, (big.width, big.height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=150)
    grey = cv2.resize(grey, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    if np.any(camera.dist):
        grey = _distort(camera, grey)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)


def _distort(camera: CameraCalibration, image: np.ndarray) -> np.ndarray:
    """Apply the camera's lens distortion to an ideal pinhole image (for distorted test footage)."""
    import cv2

    h, w = image.shape[:2]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    distorted = np.stack([xs.ravel(), ys.ravel()], axis=1)
    # For each output (distorted) pixel, the ideal pixel it shows: undistort, then re-project without distortion.
    normalised = cv2.undistortPoints(distorted.reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    ideal = normalised @ camera.K[:2, :2].T + camera.K[:2, 2]
    map_x = ideal[:, 0].reshape(h, w).astype(np.float32)
    map_y = ideal[:, 1].reshape(h, w).astype(np.float32)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=150)
