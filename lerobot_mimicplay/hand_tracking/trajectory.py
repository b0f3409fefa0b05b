"""From raw per-frame triangulations to the hand trajectory the planner trains on.

Order of operations, each step one function:

1. `reject_outliers`: a measured point far from the median of its neighbours is a mismatch that
   slipped through the reprojection gate (two wrong blobs that happen to agree); drop it.
2. `fill_short_gaps`: gaps of at most `max_gap` frames between measured frames are interpolated
   by a cubic spline through the neighbouring frames (the hand does not teleport in 0.15 s); longer gaps stay invalid, because an interpolated line
   across a second of unseen motion would teach the planner a trajectory that never happened.
3. `smooth_valid_runs`: a centred Savitzky-Golay filter on each contiguous valid run. Centred
   means zero phase, so the smoothed trajectory does not lag the motion (a causal filter would
   shift every target backwards in time).
4. `frame_confidence`: measured frames get min(detector scores) x (1 - error / gate); interpolated
   frames inherit the smaller confidence of their two ends, decaying with distance from them;
   invalid frames get 0.
5. `hold_invalid`: invalid frames carry the nearest valid position, so dataset statistics (the
   planner's min/max normalisation) are not dragged towards a placeholder such as 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrajectorySettings:
    """Post-processing settings; frame counts, so they are chosen for the video's rate."""

    max_gap: int = 3  # frames; longer gaps stay invalid
    smoothing_window: int = 7  # frames, odd; 1 disables smoothing
    smoothing_polyorder: int = 2
    outlier_window: int = 7  # frames (odd); 1 disables outlier rejection
    outlier_distance_m: float = 0.05

    @classmethod
    def for_fps(cls, fps: float, max_gap_s: float = 0.15, smoothing_s: float = 0.25, **kwargs) -> TrajectorySettings:
        window = max(1, int(round(smoothing_s * fps)) | 1)
        return cls(max_gap=max(0, int(round(max_gap_s * fps))), smoothing_window=window, **kwargs)


def contiguous_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True values."""
    mask = np.asarray(mask, dtype=bool)
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def reject_outliers(points: np.ndarray, valid: np.ndarray, window: int, distance_m: float) -> np.ndarray:
    """Valid mask with isolated far-off points removed: far from the median of the valid neighbours
    within the window that belong to the same unbroken run of valid frames.

    Frames across a gap are left out because the hand moved while it was unseen: a fast hand seen
    again after a gap would otherwise be compared with where it was before and dropped. A run too
    short to judge (fewer than 3 frames in the window) is kept.
    """
    valid = np.asarray(valid, dtype=bool).copy()
    if window <= 1:
        return valid
    half = window // 2
    indices = np.flatnonzero(valid)
    run_of = np.concatenate([[0], np.cumsum(np.diff(indices) > 1)]) if len(indices) else indices
    keep = valid.copy()
    for position, frame in enumerate(indices):
        lo, hi = max(0, position - half), min(len(indices), position + half + 1)
        neighbours = indices[lo:hi][run_of[lo:hi] == run_of[position]]
        if len(neighbours) < 3:
            continue
        median = np.median(points[neighbours], axis=0)
        if np.linalg.norm(points[frame] - median) > distance_m:
            keep[frame] = False
    return keep


def fill_short_gaps(points: np.ndarray, valid: np.ndarray, max_gap: int,
                    context: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate interior gaps of <= max_gap frames; returns (points, interpolated mask).

    A natural cubic spline through up to `context` valid frames on each side follows curved motion
    (a straight chord across a fast turn cuts the corner by millimetres; a monotone PCHIP curve
    flattens the turn by ~5 mm on the test helix). With noisy neighbours a spline can swing out, by
    up to 5 cm across 0.25 s gaps on simulated play at 84x84, which is why gaps are kept short
    (0.15 s by default: 18 mm worst case there). With fewer neighbours the gap is bridged linearly.
    """
    from scipy.interpolate import CubicSpline

    points = np.array(points, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    interpolated = np.zeros(len(points), dtype=bool)
    if max_gap <= 0 or valid.sum() < 2:
        return points, interpolated
    for start, stop in contiguous_runs(~valid):
        if start == 0 or stop == len(points) or stop - start > max_gap:
            continue  # leading/trailing gaps have one end only; long gaps stay invalid
        before = np.flatnonzero(valid[:start])[-context:]
        after = stop + np.flatnonzero(valid[stop:])[:context]
        known = np.concatenate([before, after])
        frames = np.arange(start, stop)
        if len(before) >= 2 and len(after) >= 2:
            points[start:stop] = CubicSpline(known, points[known], axis=0, bc_type="natural")(frames)
        else:
            a, b = start - 1, stop
            t = (frames - a) / (b - a)
            points[start:stop] = points[a] + t[:, None] * (points[b] - points[a])
        interpolated[start:stop] = True
    return points, interpolated


def smooth_valid_runs(points: np.ndarray, valid: np.ndarray, window: int, polyorder: int) -> np.ndarray:
    """Zero-phase Savitzky-Golay smoothing of each valid run (runs shorter than the window shrink it)."""
    from scipy.signal import savgol_filter

    points = np.array(points, dtype=np.float64)
    if window <= 1:
        return points
    for start, stop in contiguous_runs(valid):
        length = stop - start
        run_window = min(window, length if length % 2 else length - 1)
        if run_window <= polyorder:
            continue
        points[start:stop] = savgol_filter(points[start:stop], run_window, polyorder, axis=0, mode="interp")
    return points


def frame_confidence(measured: np.ndarray, scores: np.ndarray, errors_px: np.ndarray, gate_px: float,
                     interpolated: np.ndarray) -> np.ndarray:
    """Per-frame confidence in [0, 1] (see the module docstring)."""
    measured = np.asarray(measured, dtype=bool)
    confidence = np.zeros(len(measured), dtype=np.float64)
    quality = np.clip(1.0 - np.asarray(errors_px, dtype=np.float64) / gate_px, 0.0, 1.0)
    confidence[measured] = np.clip(scores[measured], 0.0, 1.0) * quality[measured]
    for start, stop in contiguous_runs(interpolated):
        ends = min(confidence[start - 1], confidence[stop])
        gap = stop - start
        distance = np.minimum(np.arange(1, gap + 1), np.arange(gap, 0, -1))
        confidence[start:stop] = ends * (1.0 - distance / (gap + 1))
    return confidence


def hold_invalid(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Invalid frames take the nearest valid frame's position; all zeros if nothing is valid."""
    points = np.array(points, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if not valid.any():
        return np.zeros_like(points)
    valid_idx = np.flatnonzero(valid)
    frames = np.arange(len(points))
    after = np.searchsorted(valid_idx, frames)  # first valid frame at or after each frame
    right = valid_idx[np.minimum(after, len(valid_idx) - 1)]
    left = valid_idx[np.maximum(after - 1, 0)]
    nearest = np.where(np.abs(frames - left) <= np.abs(right - frames), left, right)
    out = points.copy()
    out[~valid] = points[nearest[~valid]]
    return out


@dataclass(frozen=True)
class ProcessedTrajectory:
    positions: np.ndarray  # (N, 3) float, world frame, metres; invalid frames hold the nearest valid
    valid: np.ndarray  # (N,) bool
    confidence: np.ndarray  # (N,) float in [0, 1]
    measured: np.ndarray  # (N,) bool: passed the gates (not interpolated)
    interpolated: np.ndarray  # (N,) bool


def process_trajectory(points: np.ndarray, measured: np.ndarray, scores: np.ndarray, errors_px: np.ndarray,
                       gate_px: float, settings: TrajectorySettings) -> ProcessedTrajectory:
    """Run steps 1-5 on raw triangulations; `measured` = frames that passed the reprojection gate."""
    points = np.asarray(points, dtype=np.float64)
    measured = reject_outliers(points, measured, settings.outlier_window, settings.outlier_distance_m)
    filled, interpolated = fill_short_gaps(np.where(measured[:, None], points, np.nan), measured, settings.max_gap)
    valid = measured | interpolated
    smoothed = smooth_valid_runs(filled, valid, settings.smoothing_window, settings.smoothing_polyorder)
    confidence = frame_confidence(measured, scores, errors_px, gate_px, interpolated)
    return ProcessedTrajectory(hold_invalid(smoothed, valid), valid, confidence, measured, interpolated)
