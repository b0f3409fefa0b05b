"""Stereo calibration of the two-camera rig from images of a ChArUco board or a checkerboard.

Both cameras look at the same board, moved around the workspace; from those image pairs OpenCV
gives each camera's intrinsics and distortion (`calibrateCamera`) and the pose of the right camera
relative to the left (`stereoCalibrate` with the intrinsics fixed). The result is written in the
sim's calibration format (`calibration.py`), in one of two world frames:

- `board` (default): the board in the first pair both cameras see, origin at its outer top-left
  corner (as printed), x along its top row, y towards the top edge, z out of the printed face. Put
  that board flat on the table and the world is z-up on the table, like the sim kitchen.
- `left`: the left camera's frame (OpenCV axes), when no board pose means anything.

ChArUco boards are recommended: corners are identified individually, so partial views count and
the two views are matched corner by corner.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration

WORLD_FRAMES = ("board", "left")

# OpenCV's board frame has z into the board (x along a row, y down a column); rotating it half a
# turn about x keeps x and makes z point out of the printed face.
_FLIP_Z = np.diag([1.0, -1.0, -1.0, 1.0])


class BoardCalibrationError(ValueError):
    """Too few usable board views to calibrate."""


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board. `squares_x` x `squares_y` squares of `square_size_m` metres.

    Checkerboard: the inner corners, (squares_x - 1) x (squares_y - 1), are detected.
    ChArUco: also `marker_size_m` and the ArUco dictionary name (as in `cv2.aruco`).
    """

    kind: Literal["charuco", "checkerboard"]
    squares_x: int
    squares_y: int
    square_size_m: float
    marker_size_m: float | None = None
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.kind not in ("charuco", "checkerboard"):
            raise ValueError(f"Board kind must be 'charuco' or 'checkerboard', got '{self.kind}'.")
        if self.squares_x < 3 or self.squares_y < 3 or self.square_size_m <= 0:
            raise ValueError("A board needs at least 3x3 squares of positive size.")
        if self.kind == "charuco" and not (self.marker_size_m and 0 < self.marker_size_m < self.square_size_m):
            raise ValueError("A ChArUco board needs marker_size_m between 0 and square_size_m.")
        if self.kind == "checkerboard" and (self.squares_x - self.squares_y) % 2 == 0:
            raise ValueError(
                f"A {self.squares_x}x{self.squares_y} checkerboard looks the same turned half round, so two cameras "
                "may number its corners differently. Use one odd and one even number of squares (e.g. 8x5 "
                "or 9x6), or a ChArUco board."
            )

    def charuco_board(self):
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_size_m, self.marker_size_m, dictionary)

    def corner_points(self) -> np.ndarray:
        """3D board coordinates (OpenCV board frame) of every detectable corner, by corner id."""
        if self.kind == "charuco":
            return np.asarray(self.charuco_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        nx, ny = self.squares_x - 1, self.squares_y - 1
        grid = np.stack(np.meshgrid(np.arange(1, nx + 1), np.arange(1, ny + 1)), axis=-1).reshape(-1, 2)
        return np.concatenate([grid * self.square_size_m, np.zeros((len(grid), 1))], axis=1)

    def image(self, pixels_per_square: int, margin_px: int = 0) -> np.ndarray:
        """A printable (or renderable) grey image of the board, exactly `pixels_per_square` per square."""
        width = self.squares_x * pixels_per_square + 2 * margin_px
        height = self.squares_y * pixels_per_square + 2 * margin_px
        if self.kind == "charuco":
            return self.charuco_board().generateImage((width, height), marginSize=margin_px, borderBits=1)
        image = np.full((height, width), 255, np.uint8)
        for y in range(self.squares_y):
            for x in range(self.squares_x):
                if (x + y) % 2 == 0:
                    y0, x0 = margin_px + y * pixels_per_square, margin_px + x * pixels_per_square
                    image[y0:y0 + pixels_per_square, x0:x0 + pixels_per_square] = 0
        return image


def detect_board(image: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """Corner ids (K,) and sub-pixel image points (K, 2) of the board in one image, or None."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if board.kind == "charuco":
        detector = cv2.aruco.CharucoDetector(board.charuco_board())
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < 6:
            return None
        # The ChArUco detector's corners sit half a pixel off OpenCV's pixel-centre convention
        # (measured on rendered boards); a plain cornerSubPix pass puts them where calibrateCamera expects.
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
        corners = cv2.cornerSubPix(gray, corners.astype(np.float32).reshape(-1, 1, 2), (5, 5), (-1, -1), criteria)
        return ids.reshape(-1).astype(int), corners.reshape(-1, 2).astype(np.float64)
    pattern = (board.squares_x - 1, board.squares_y - 1)
    found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    corners = _canonical_checkerboard_order(gray, corners.reshape(pattern[1], pattern[0], 2))
    return np.arange(pattern[0] * pattern[1]), corners.reshape(-1, 2).astype(np.float64)


def _canonical_checkerboard_order(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Reorder detected inner corners (rows, cols, 2) so corner 0 touches the black outer corner square.

    OpenCV may return the grid starting from either end of the printed pattern. Numbering corners as
    `BoardSpec.corner_points` does puts the board (world) frame where it is documented, the same in
    every view. Of the orderings that keep the printed face's handedness (identity and a half turn),
    keep the one whose first outer square is dark, as `BoardSpec.image` draws it.
    """
    def first_square_value(candidate: np.ndarray) -> float:
        c0 = candidate[0, 0]
        centre = c0 - 0.5 * (candidate[0, 1] - c0) - 0.5 * (candidate[1, 0] - c0)
        x = int(np.clip(round(centre[0]), 0, gray.shape[1] - 1))
        y = int(np.clip(round(centre[1]), 0, gray.shape[0] - 1))
        return float(gray[y, x])

    candidates = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]

    def handedness(candidate: np.ndarray) -> float:
        dx, dy = candidate[0, 1] - candidate[0, 0], candidate[1, 0] - candidate[0, 0]
        return float(dx[0] * dy[1] - dx[1] * dy[0])

    keep = [c for c in candidates if handedness(c) > 0]
    return min(keep, key=first_square_value)


@dataclass(frozen=True)
class CalibrationReport:
    views_left: int
    views_right: int
    stereo_pairs: int
    rms_left_px: float
    rms_right_px: float
    rms_stereo_px: float

    def __str__(self) -> str:
        return (f"left: {self.views_left} views, RMS {self.rms_left_px:.3f} px; right: {self.views_right} views, "
                f"RMS {self.rms_right_px:.3f} px; stereo: {self.stereo_pairs} pairs, RMS {self.rms_stereo_px:.3f} px")


def _image_size(images: Sequence[np.ndarray]) -> tuple[int, int]:
    sizes = {(img.shape[1], img.shape[0]) for img in images}
    if len(sizes) != 1:
        raise BoardCalibrationError(f"All images of one camera must have the same size, got {sorted(sizes)}.")
    return sizes.pop()


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def calibrate_stereo(left_images: Sequence[np.ndarray], right_images: Sequence[np.ndarray], board: BoardSpec,
                     world: str = "board", fix_k3: bool = True,
                     min_views: int = 4) -> tuple[StereoCalibration, CalibrationReport]:
    """Calibrate both cameras from synchronised image pairs (i-th left with i-th right)."""
    import cv2

    if world not in WORLD_FRAMES:
        raise ValueError(f"world must be one of {WORLD_FRAMES}, got '{world}'.")
    if len(left_images) != len(right_images):
        raise BoardCalibrationError(
            f"Got {len(left_images)} left and {len(right_images)} right images; calibration needs pairs taken "
            "at the same instant (same count, same order)."
        )
    size_left, size_right = _image_size(left_images), _image_size(right_images)
    corners = board.corner_points()
    detections = [(detect_board(l, board), detect_board(r, board)) for l, r in zip(left_images, right_images, strict=True)]

    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    intrinsics = []
    for side, size in ((0, size_left), (1, size_right)):
        views = [d[side] for d in detections if d[side] is not None]
        if len(views) < min_views:
            name = ("left", "right")[side]
            raise BoardCalibrationError(
                f"The board was found in {len(views)} {name} images; at least {min_views} are needed. Take more "
                "pictures with the whole board (or, for ChArUco, at least 6 corners) sharp and well lit, tilted "
                "at different angles."
            )
        object_points = [corners[ids].astype(np.float32) for ids, _ in views]
        image_points = [uv.astype(np.float32) for _, uv in views]
        rms, K, dist, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None, flags=flags)
        intrinsics.append((float(rms), K, dist.reshape(-1), len(views)))

    pairs = []
    for left, right in detections:
        if left is None or right is None:
            continue
        common, in_left, in_right = np.intersect1d(left[0], right[0], return_indices=True)
        if len(common) >= 6:
            pairs.append((corners[common], left[1][in_left], right[1][in_right]))
    if len(pairs) < 1:
        raise BoardCalibrationError(
            "No image pair shows the board in both cameras at once; the extrinsics need such pairs. Hold the "
            "board where both cameras see it."
        )
    (_, K_left, dist_left, n_left), (_, K_right, dist_right, n_right) = intrinsics
    rms_stereo, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
        [p[0].astype(np.float32) for p in pairs], [p[1].astype(np.float32) for p in pairs],
        [p[2].astype(np.float32) for p in pairs], K_left, dist_left, K_right, dist_right, size_left,
        flags=cv2.CALIB_FIX_INTRINSIC,
    )
    T_right_left = _pose(R, T)

    if world == "left":
        T_world_left = np.eye(4)
    else:
        object_points, uv_left, _ = pairs[0]
        ok, rvec, tvec = cv2.solvePnP(object_points, uv_left, K_left, dist_left, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise BoardCalibrationError("Could not estimate the board pose in the first stereo pair.")
        T_left_board = _pose(cv2.Rodrigues(rvec)[0], tvec)
        T_world_left = _FLIP_Z @ np.linalg.inv(T_left_board)
    T_world_right = T_world_left @ np.linalg.inv(T_right_left)

    calibration = StereoCalibration(
        CameraCalibration(size_left[0], size_left[1], K_left, dist_left, T_world_left),
        CameraCalibration(size_right[0], size_right[1], K_right, dist_right, T_world_right),
    )
    report = CalibrationReport(n_left, n_right, len(pairs), intrinsics[0][0], intrinsics[1][0], float(rms_stereo))
    return calibration, report
