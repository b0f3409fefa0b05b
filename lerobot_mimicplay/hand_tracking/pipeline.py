"""Stereo hand tracking: per-frame detection and triangulation, then trajectory post-processing.

`StereoHandTracker.observe()` takes one synchronised image pair at a time (video files, live
cameras, the simulator), so the same code serves `mimicplay-track`, the LeRobot teleoperator and the
sim benchmark. `finish()` runs the offline steps that need the whole sequence (gap filling,
zero-lag smoothing) and returns a `HandTrack`, which can be saved and reloaded as `.npz` so that
what was tracked is never lost to a later failure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_mimicplay.hand_tracking.calibration import StereoCalibration
from lerobot_mimicplay.hand_tracking.detectors import HandDetection, HandDetector
from lerobot_mimicplay.hand_tracking.trajectory import TrajectorySettings, process_trajectory
from lerobot_mimicplay.hand_tracking.triangulation import default_gate_px, triangulate


@dataclass(frozen=True)
class FrameMeasurement:
    """What one image pair gave: raw detections, the triangulated point and whether it passed."""

    uv_left: np.ndarray  # (2,), NaN when not detected
    uv_right: np.ndarray
    score: float  # min of the two detector scores (0 when either view saw no hand)
    point: np.ndarray  # (3,), NaN unless triangulated
    error_px: float  # max reprojection error of the two views (inf unless triangulated)
    accepted: bool  # detected in both views, in front of both cameras, error <= gate
    size: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # per view: sqrt(area) x depth / f


@dataclass
class HandTrack:
    """A tracked sequence: raw per-frame measurements and the processed trajectory."""

    uv_left: np.ndarray  # (N, 2)
    uv_right: np.ndarray  # (N, 2)
    scores: np.ndarray  # (N,)
    raw_points: np.ndarray  # (N, 3), NaN where not triangulated
    errors_px: np.ndarray  # (N,)
    measured: np.ndarray  # (N,) bool: accepted by the gates (after outlier rejection)
    positions: np.ndarray  # (N, 3) final positions (held where invalid)
    valid: np.ndarray  # (N,) bool
    confidence: np.ndarray  # (N,)
    interpolated: np.ndarray  # (N,) bool
    gate_px: float
    fps: float
    partially_hidden: np.ndarray | None = None  # (N,) bool: rejected by the marker-size gate

    def __len__(self) -> int:
        return len(self.valid)

    def summary(self) -> dict[str, float | int]:
        n = len(self)
        seen = np.isfinite(self.uv_left).all(axis=1) & np.isfinite(self.uv_right).all(axis=1)
        return {
            "frames": n,
            "valid": int(self.valid.sum()),
            "measured": int(self.measured.sum()),
            "interpolated": int(self.interpolated.sum()),
            "no_hand_in_a_view": int(n - seen.sum()),
            "rejected_by_gates": int((seen & ~self.measured).sum()),
            "partially_hidden": int(self.partially_hidden.sum()) if self.partially_hidden is not None else 0,
            "valid_fraction": float(self.valid.mean()) if n else 0.0,
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: np.asarray(getattr(self, name)) for name in self.__dataclass_fields__
                  if getattr(self, name) is not None}
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> HandTrack:
        with np.load(path) as data:
            values = {name: data[name] for name in cls.__dataclass_fields__ if name in data}
        values["gate_px"] = float(values["gate_px"])
        values["fps"] = float(values["fps"])
        return cls(**values)


@dataclass
class StereoHandTracker:
    """Detect the hand in both views, triangulate, gate; accumulate for `finish()`.

    Size gate (marker detector): a ball marker's image radius times its depth over the focal length
    is its physical radius, the same in every frame and view. Where an object or the hand itself
    hides part of the marker in one view, that view's blob shrinks and its centroid moves towards
    the visible part, which both views' reprojection can still agree with to a few pixels. Frames
    whose marker size falls below `min_size_ratio` x its median over the sequence are dropped as
    partially hidden (then interpolated if the gap is short, invalid otherwise).
    """

    calibration: StereoCalibration
    detector: HandDetector
    fps: float
    gate_px: float | None = None
    settings: TrajectorySettings | None = None
    min_size_ratio: float | None = 0.8  # None disables the size gate
    _measurements: list[FrameMeasurement] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.gate_px is None:
            self.gate_px = default_gate_px(self.calibration)
        if self.settings is None:
            self.settings = TrajectorySettings.for_fps(self.fps)

    def __len__(self) -> int:
        return len(self._measurements)

    def measure(self, left_rgb: np.ndarray, right_rgb: np.ndarray) -> FrameMeasurement:
        """Detect and triangulate one pair without recording it (live use)."""
        for image, camera, name in ((left_rgb, self.calibration.left, "left"), (right_rgb, self.calibration.right, "right")):
            if image.shape[:2] != (camera.height, camera.width):
                raise ValueError(
                    f"{name} image is {image.shape[1]}x{image.shape[0]} but the calibration is for "
                    f"{camera.width}x{camera.height}."
                )
        left = self.detector.detect(left_rgb)
        right = self.detector.detect(right_rgb)
        return self.measure_detections(left, right)

    def measure_detections(self, left: HandDetection | None, right: HandDetection | None) -> FrameMeasurement:
        nan2 = np.full(2, np.nan)
        uv_left = left.uv if left is not None else nan2
        uv_right = right.uv if right is not None else nan2
        if left is None or right is None:
            return FrameMeasurement(uv_left, uv_right, 0.0, np.full(3, np.nan), float("inf"), False)
        result = triangulate(self.calibration, uv_left[None], uv_right[None])
        error = float(result.max_error_px[0])
        accepted = bool(result.in_front[0] and error <= self.gate_px)
        size = np.full(2, np.nan)
        if accepted:
            for view, (detection, camera) in enumerate(((left, self.calibration.left), (right, self.calibration.right))):
                depth = float(camera.depth(result.points[0][None])[0])
                size[view] = np.sqrt(max(detection.area_px, 0.0)) * depth / camera.K[0, 0]
        return FrameMeasurement(uv_left, uv_right, float(min(left.score, right.score)), result.points[0], error,
                                accepted, size)

    def observe(self, left_rgb: np.ndarray, right_rgb: np.ndarray) -> FrameMeasurement:
        measurement = self.measure(left_rgb, right_rgb)
        self._measurements.append(measurement)
        return measurement

    def finish(self) -> HandTrack:
        """Post-process everything observed so far (can be called again after more frames)."""
        if not self._measurements:
            raise ValueError("No frames were observed; nothing to track.")
        m = self._measurements
        uv_left = np.stack([x.uv_left for x in m])
        uv_right = np.stack([x.uv_right for x in m])
        scores = np.array([x.score for x in m])
        raw = np.stack([x.point for x in m])
        errors = np.array([x.error_px for x in m])
        accepted = np.array([x.accepted for x in m])
        hidden = self._partially_hidden(np.stack([x.size for x in m]), accepted)
        processed = process_trajectory(raw, accepted & ~hidden, scores, errors, self.gate_px, self.settings)
        return HandTrack(uv_left, uv_right, scores, raw, errors, processed.measured, processed.positions,
                         processed.valid, processed.confidence, processed.interpolated, float(self.gate_px),
                         float(self.fps), hidden)

    def _partially_hidden(self, sizes: np.ndarray, accepted: np.ndarray) -> np.ndarray:
        hidden = np.zeros(len(sizes), dtype=bool)
        if self.min_size_ratio is None or self.detector.name != "marker" or accepted.sum() < 10:
            return hidden
        for view in range(2):
            typical = np.median(sizes[accepted, view])
            hidden |= accepted & (sizes[:, view] < self.min_size_ratio * typical)
        return hidden
