"""Camera calibration of the two-camera rig, in the format of `meta/mimicplay.json`.

One format for the sim and for real rigs (docs/architecture.md): per camera `width`, `height`,
`K` (3x3 intrinsics), `dist` (OpenCV distortion coefficients) and `T_world_camera` (4x4 pose of the
camera in the world, OpenCV camera axes: x right, y down, z forward). Keeping one format means a
planner trained on sim play and a tracker run on real video read the same file.

A calibration file is either that per-camera mapping itself, or a `meta/mimicplay.json` (or any
JSON) holding it under a `calibration` key, so a dataset's metadata can be passed where a
calibration is expected.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, MIMICPLAY_META_FILE


class CalibrationError(ValueError):
    """A calibration that is malformed or does not fit the images it is used with."""


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole camera with OpenCV distortion, posed in the world frame."""

    width: int
    height: int
    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (N,) OpenCV order: k1 k2 p1 p2 [k3 ...]
    T_world_camera: np.ndarray  # (4, 4), OpenCV camera axes

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        T = np.asarray(self.T_world_camera, dtype=np.float64)
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise CalibrationError(f"K must be 3x3 and T_world_camera 4x4, got {K.shape} and {T.shape}.")
        if dist.size not in (0, 4, 5, 8, 12, 14):
            raise CalibrationError(f"dist must have 0, 4, 5, 8, 12 or 14 OpenCV coefficients, got {dist.size}.")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f"width and height must be positive, got {self.width}x{self.height}.")
        rotation = T[:3, :3]
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise CalibrationError("T_world_camera must be a rigid transform (orthonormal rotation, last row 0 0 0 1).")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist if dist.size else np.zeros(5))
        object.__setattr__(self, "T_world_camera", T)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ---- geometry ----------------------------------------------------------------------------
    @property
    def T_camera_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_camera)

    @property
    def rvec_tvec(self) -> tuple[np.ndarray, np.ndarray]:
        """World->camera rotation (Rodrigues) and translation, as OpenCV's projectPoints wants."""
        import cv2

        T = self.T_camera_world
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        return rvec.reshape(3), T[:3, 3].copy()

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points (N, 3), with distortion."""
        import cv2

        points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        rvec, tvec = self.rvec_tvec
        uv, _ = cv2.projectPoints(points, rvec, tvec, self.K, self.dist)
        return uv.reshape(-1, 2)

    def depth(self, points_world: np.ndarray) -> np.ndarray:
        """Distance along the optical axis (N,); negative means behind the camera."""
        points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        T = self.T_camera_world
        return points @ T[2, :3] + T[2, 3]

    # ---- size ----------------------------------------------------------------------------------
    def resized(self, width: int, height: int) -> CameraCalibration:
        """The same camera seen through an image resized to `width` x `height`.

        Resizing scales pixel coordinates by (width / self.width, height / self.height); with pixel
        centres at integer coordinates (OpenCV's convention) the principal point maps as
        c' = (c + 0.5) * s - 0.5. Distortion coefficients act on normalised coordinates and are kept.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraCalibration(width, height, K, self.dist.copy(), self.T_world_camera.copy())

    # ---- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "T_world_camera": self.T_world_camera.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], name: str = "camera") -> CameraCalibration:
        missing = [key for key in ("width", "height", "K", "dist", "T_world_camera") if key not in data]
        if missing:
            raise CalibrationError(f"Calibration of camera '{name}' lacks {missing}.")
        try:
            return cls(data["width"], data["height"], np.asarray(data["K"]), np.asarray(data["dist"]),
                       np.asarray(data["T_world_camera"]))
        except CalibrationError as err:
            raise CalibrationError(f"Calibration of camera '{name}': {err}") from err


@dataclass(frozen=True)
class StereoCalibration:
    """The two third-person cameras the planner sees, `left` and `right`."""

    left: CameraCalibration
    right: CameraCalibration

    @property
    def cameras(self) -> dict[str, CameraCalibration]:
        return {CAMERA_LEFT: self.left, CAMERA_RIGHT: self.right}

    def resized(self, width: int, height: int) -> StereoCalibration:
        return StereoCalibration(self.left.resized(width, height), self.right.resized(width, height))

    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.left.T_world_camera[:3, 3] - self.right.T_world_camera[:3, 3]))

    def to_dict(self) -> dict[str, Any]:
        return {name: camera.to_dict() for name, camera in self.cameras.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StereoCalibration:
        if "calibration" in data and isinstance(data["calibration"], dict):
            data = data["calibration"]
        missing = [name for name in (CAMERA_LEFT, CAMERA_RIGHT) if name not in data]
        if missing:
            raise CalibrationError(
                f"Calibration lacks camera(s) {missing}; expected keys '{CAMERA_LEFT}' and '{CAMERA_RIGHT}' "
                "(each with width, height, K, dist, T_world_camera)."
            )
        return cls(
            CameraCalibration.from_dict(data[CAMERA_LEFT], CAMERA_LEFT),
            CameraCalibration.from_dict(data[CAMERA_RIGHT], CAMERA_RIGHT),
        )

    def equals(self, other: StereoCalibration, atol: float = 1e-6) -> bool:
        for mine, theirs in ((self.left, other.left), (self.right, other.right)):
            if (mine.width, mine.height) != (theirs.width, theirs.height):
                return False
            if not (np.allclose(mine.K, theirs.K, atol=atol) and np.allclose(mine.T_world_camera, theirs.T_world_camera, atol=atol)):
                return False
            n = max(mine.dist.size, theirs.dist.size)
            if not np.allclose(np.pad(mine.dist, (0, n - mine.dist.size)), np.pad(theirs.dist, (0, n - theirs.dist.size)), atol=atol):
                return False
        return True


def save_calibration(calibration: StereoCalibration, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(calibration.to_dict(), indent=2) + "\n")
    return path


def load_calibration(path: str | Path) -> StereoCalibration:
    """Read a calibration JSON, a dataset's `meta/mimicplay.json`, or a dataset folder holding one."""
    path = Path(path).expanduser()
    if path.is_dir():
        path = path / MIMICPLAY_META_FILE
    if not path.is_file():
        raise CalibrationError(
            f"No calibration file at '{path}'. Pass the JSON written by `mimicplay-track calibrate` or a "
            f"dataset folder with {MIMICPLAY_META_FILE}."
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CalibrationError(f"'{path}' is not valid JSON: {err}") from err
    try:
        return StereoCalibration.from_dict(data)
    except CalibrationError as err:
        raise CalibrationError(f"'{path}': {err}") from err


def check_image_size(camera: CameraCalibration, name: str, width: int, height: int, source: str) -> None:
    """Refuse to use a calibration on images of another size: K would be wrong by the scale factor."""
    if (camera.width, camera.height) == (width, height):
        return
    same_aspect = abs(camera.width / camera.height - width / height) < 1e-3
    hint = (
        " The aspect ratio matches: if the video is a resized copy of the calibrated stream, pass "
        "--rescale-calibration to scale K to it."
        if same_aspect
        else " Calibrate the cameras at the resolution they record at (`mimicplay-track calibrate`)."
    )
    raise CalibrationError(
        f"{source} is {width}x{height} (width x height) but the calibration of camera '{name}' is for "
        f"{camera.width}x{camera.height}.{hint}"
    )
