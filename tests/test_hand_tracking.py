"""Hand tracking from two calibrated views, on synthetic footage with known ground truth."""

from __future__ import annotations

import builtins
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lerobot_mimicplay.hand_tracking.board_calibration import (
    BoardCalibrationError,
    BoardSpec,
    calibrate_stereo,
    detect_board,
)
from lerobot_mimicplay.hand_tracking.calibration import (
    CalibrationError,
    CameraCalibration,
    StereoCalibration,
    check_image_size,
    load_calibration,
    save_calibration,
)
from lerobot_mimicplay.hand_tracking.detectors import (
    ColorMarkerDetector,
    HandDetectorError,
    MediaPipeHandDetector,
    make_detector,
)
from lerobot_mimicplay.hand_tracking.pipeline import HandTrack, StereoHandTracker
from lerobot_mimicplay.hand_tracking.synthetic import _background, helix_path, render_board, render_marker, stereo_rig
from lerobot_mimicplay.hand_tracking.trajectory import (
    TrajectorySettings,
    fill_short_gaps,
    frame_confidence,
    hold_invalid,
    reject_outliers,
    smooth_valid_runs,
)
from lerobot_mimicplay.hand_tracking.triangulation import triangulate

DISTORTION = [-0.12, 0.03, 0.001, -0.001, 0.0]


# ---- calibration format ---------------------------------------------------------------------------

def test_calibration_round_trip_and_dataset_meta(tmp_path):
    rig = stereo_rig(320, 240, dist=DISTORTION)
    path = save_calibration(rig, tmp_path / "calib.json")
    assert load_calibration(path).equals(rig)
    # A dataset folder (meta/mimicplay.json with a `calibration` key) is accepted too.
    (tmp_path / "ds" / "meta").mkdir(parents=True)
    (tmp_path / "ds" / "meta" / "mimicplay.json").write_text(json.dumps({"kind": "human_play", "calibration": rig.to_dict()}))
    assert load_calibration(tmp_path / "ds").equals(rig)


def test_calibration_errors_name_the_problem(tmp_path):
    with pytest.raises(CalibrationError, match="No calibration file"):
        load_calibration(tmp_path / "missing.json")
    (tmp_path / "one.json").write_text(json.dumps({"left": stereo_rig().left.to_dict()}))
    with pytest.raises(CalibrationError, match="right"):
        load_calibration(tmp_path / "one.json")
    bad = stereo_rig().left.to_dict()
    bad["T_world_camera"] = (np.eye(4) * 2).tolist()
    with pytest.raises(CalibrationError, match="rigid"):
        CameraCalibration.from_dict(bad)
    camera = stereo_rig(320, 240).left
    with pytest.raises(CalibrationError, match="--rescale-calibration"):
        check_image_size(camera, "left", 640, 480, "The left video")
    with pytest.raises(CalibrationError, match="Calibrate the cameras at the resolution"):
        check_image_size(camera, "left", 640, 360, "The left video")


# ---- triangulation ----------------------------------------------------------------------------------

def test_triangulation_is_exact_with_distortion_and_gates_mismatches():
    rig = stereo_rig(640, 480, dist=DISTORTION)
    points = helix_path(50)
    result = triangulate(rig, rig.left.project(points), rig.right.project(points))
    np.testing.assert_allclose(result.points, points, atol=1e-6)
    assert result.max_error_px.max() < 1e-3 and result.in_front.all()
    # A detection of another point in the right view cannot be explained by one 3D point.
    wrong = rig.right.project(points + np.array([0.0, 0.0, 0.05]))
    assert np.median(triangulate(rig, rig.left.project(points), wrong).max_error_px) > 8.0
    # Missing detections give NaN points, not garbage.
    uv = rig.left.project(points)
    uv[3] = np.nan
    assert np.isnan(triangulate(rig, uv, rig.right.project(points)).points[3]).all()


# ---- detectors ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("size", [(320, 240), (84, 84)])
def test_marker_detector_is_subpixel(size):
    width, height = size
    camera = stereo_rig(width, height).left
    detector = ColorMarkerDetector()
    background = _background(height, width, seed=3)
    errors = []
    for point in helix_path(30):
        detection = detector.detect(render_marker(camera, point, 0.015, background))
        assert detection is not None and detection.score == pytest.approx(1.0)
        errors.append(np.linalg.norm(detection.uv - camera.project(point[None])[0]))
    assert np.median(errors) < 0.15 and max(errors) < 0.4


def test_marker_detector_no_hand_and_distractors():
    camera = stereo_rig(320, 240).left
    detector = make_detector("marker", marker_colour="green")
    background = _background(240, 320, seed=0)
    assert detector.detect(background) is None
    two = render_marker(camera, np.array([0.0, 0.0, 0.05]), 0.02, background)
    two = render_marker(camera, np.array([0.15, 0.05, 0.05]), 0.01, two)
    detection = detector.detect(two)
    assert detection is not None and 0.5 < detection.score < 1.0  # the bigger blob wins, with less confidence
    np.testing.assert_allclose(detection.uv, camera.project(np.array([[0.0, 0.0, 0.05]]))[0], atol=0.3)
    with pytest.raises(ValueError, match="low <= high"):
        ColorMarkerDetector(hsv_low=(90, 0, 0), hsv_high=(10, 255, 255))
    with pytest.raises(ValueError, match="Unknown marker colour"):
        make_detector("marker", marker_colour="teal")


def test_mediapipe_missing_model_file_is_explained(tmp_path):
    with pytest.raises(HandDetectorError, match="hand_landmarker.task") as err:
        make_detector("mediapipe", model_path=tmp_path / "hand_landmarker.task")
    assert str(tmp_path / "hand_landmarker.task") in str(err.value)
    assert "downloaded" in str(err.value)
    with pytest.raises(HandDetectorError, match="not found"):
        MediaPipeHandDetector(None)


def test_mediapipe_missing_package_is_explained(tmp_path, monkeypatch):
    model = tmp_path / "hand_landmarker.task"
    model.write_bytes(b"placeholder")
    real_import = builtins.__import__

    def no_mediapipe(name, *args, **kwargs):
        if name.startswith("mediapipe"):
            raise ImportError("No module named 'mediapipe'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mediapipe)
    with pytest.raises(HandDetectorError, match="pip install mediapipe"):
        MediaPipeHandDetector(model)


def _fake_mediapipe(monkeypatch, landmarker) -> None:
    """A stand-in `mediapipe` package (it is not installed here, and no model file can be
    downloaded): enough of the tasks API for MediaPipeHandDetector, with `landmarker` as what
    `HandLandmarker.create_from_options` returns (or raises, if it is an exception)."""
    import sys
    import types
    from types import SimpleNamespace

    def create_from_options(options):
        assert options.base_options.model_asset_path.endswith("hand_landmarker.task") and options.num_hands == 1
        if isinstance(landmarker, Exception):
            raise landmarker
        return landmarker

    vision = types.ModuleType("mediapipe.tasks.python.vision")
    vision.HandLandmarker = SimpleNamespace(create_from_options=create_from_options)
    vision.HandLandmarkerOptions = lambda **kwargs: SimpleNamespace(**kwargs)
    vision.RunningMode = SimpleNamespace(IMAGE="IMAGE")
    python = types.ModuleType("mediapipe.tasks.python")
    python.BaseOptions = lambda **kwargs: SimpleNamespace(**kwargs)
    python.vision = vision
    tasks = types.ModuleType("mediapipe.tasks")
    tasks.python = python
    mediapipe = types.ModuleType("mediapipe")
    mediapipe.tasks = tasks
    mediapipe.Image = lambda image_format, data: SimpleNamespace(data=data)
    mediapipe.ImageFormat = SimpleNamespace(SRGB="SRGB")
    for name, module in (("mediapipe", mediapipe), ("mediapipe.tasks", tasks), ("mediapipe.tasks.python", python),
                         ("mediapipe.tasks.python.vision", vision)):
        monkeypatch.setitem(sys.modules, name, module)


def test_mediapipe_rejects_a_file_that_is_not_a_model(tmp_path, monkeypatch):
    _fake_mediapipe(monkeypatch, RuntimeError("Unable to open zip archive."))
    model = tmp_path / "hand_landmarker.task"
    model.write_bytes(b"not a model")
    with pytest.raises(HandDetectorError, match="could not be loaded as a MediaPipe hand landmarker model"):
        MediaPipeHandDetector(model)


def test_mediapipe_hand_point_is_the_palm_landmarks_mean_in_pixel_centres(tmp_path, monkeypatch):
    from types import SimpleNamespace

    # 21 landmarks, normalised; the palm ones (0, 5, 9, 13, 17) at x = 0.25 .. 0.75, y = 0.5.
    points = [SimpleNamespace(x=0.0, y=0.0) for _ in range(21)]
    for k, index in enumerate((0, 5, 9, 13, 17)):
        points[index] = SimpleNamespace(x=0.25 + 0.125 * k, y=0.5)
    seen = []
    hands = SimpleNamespace(hand_landmarks=[points], handedness=[[SimpleNamespace(score=0.9)]])
    nobody = SimpleNamespace(hand_landmarks=[], handedness=[])
    results = iter([hands, nobody])

    def detect(image):
        seen.append(image.data.shape)
        return next(results)

    _fake_mediapipe(monkeypatch, SimpleNamespace(detect=detect, close=lambda: None))
    model = tmp_path / "hand_landmarker.task"
    model.write_bytes(b"zip")
    detector = MediaPipeHandDetector(model)
    found = detector.detect(np.zeros((40, 80, 3), dtype=np.uint8))
    # Mean x = 0.5 * 80 px, y = 0.5 * 40 px, each minus half a pixel (edges at 0, centres at integers).
    np.testing.assert_allclose(found.uv, [39.5, 19.5])
    assert found.score == pytest.approx(0.9) and found.area_px == 0.0  # all on one row: no spread
    assert detector.detect(np.zeros((40, 80, 3), dtype=np.uint8)) is None
    assert seen == [(40, 80, 3), (40, 80, 3)]
    detector.close()


# ---- trajectory post-processing -------------------------------------------------------------------------

def test_short_gaps_interpolated_long_gaps_stay_invalid():
    t = np.arange(40, dtype=float)
    points = np.stack([t, 2 * t, np.zeros_like(t)], axis=1) * 0.01
    valid = np.ones(40, bool)
    valid[5:8] = False  # 3 frames: filled
    valid[20:30] = False  # 10 frames: too long
    filled, interpolated = fill_short_gaps(np.where(valid[:, None], points, np.nan), valid, max_gap=5)
    assert interpolated[5:8].all() and not interpolated[20:30].any()
    np.testing.assert_allclose(filled[5:8], points[5:8], atol=1e-12)  # linear motion is recovered exactly
    held = hold_invalid(filled, valid | interpolated)
    np.testing.assert_allclose(held[20:25], np.repeat(points[19:20], 5, axis=0))
    np.testing.assert_allclose(held[25:30], np.repeat(points[30:31], 5, axis=0))


def test_smoothing_reduces_noise_without_lag():
    fps = 30.0
    t = np.arange(300) / fps
    truth = np.stack([0.2 * np.sin(2 * np.pi * 0.7 * t), 0.1 * np.cos(2 * np.pi * 0.5 * t), 0.05 * t], axis=1)
    noisy = truth + np.random.default_rng(0).normal(0, 0.003, truth.shape)
    settings = TrajectorySettings.for_fps(fps)
    smoothed = smooth_valid_runs(noisy, np.ones(300, bool), settings.smoothing_window, settings.smoothing_polyorder)
    assert np.abs(smoothed - truth).mean() < 0.6 * np.abs(noisy - truth).mean()
    # Zero lag: the best alignment of smoothed and true x is at shift 0 (a causal filter lags by frames).
    signal = smoothed[20:-20, 0]
    errors = {shift: np.abs(signal - truth[20 + shift:len(truth) - 20 + shift, 0]).mean() for shift in range(-5, 6)}
    assert min(errors, key=errors.get) == 0


def test_outliers_rejected_and_confidence_ordering():
    points = np.zeros((20, 3))
    points[:, 0] = np.linspace(0, 0.1, 20)
    points[10, 2] = 0.3  # a mismatch that passed the reprojection gate
    keep = reject_outliers(points, np.ones(20, bool), window=7, distance_m=0.05)
    assert not keep[10] and keep.sum() == 19
    # A fast hand seen again after a gap, at the end of the recording: the window's median is the
    # frames before the gap, but each frame agrees with its neighbour, so none is an outlier.
    fast = np.zeros((19, 3))
    fast[:, 0] = 0.028 * np.arange(19)
    seen = np.ones(19, bool)
    seen[15:17] = False
    assert (reject_outliers(fast, seen, window=7, distance_m=0.05) == seen).all()
    measured = np.ones(10, bool)
    measured[4:6] = False
    interpolated = ~measured
    errors = np.full(10, 1.0)
    confidence = frame_confidence(measured, np.full(10, 0.9), errors, gate_px=4.0, interpolated=interpolated)
    assert confidence[0] == pytest.approx(0.9 * 0.75)
    assert 0 < confidence[4] < confidence[3]
    none = frame_confidence(np.zeros(3, bool), np.zeros(3), np.full(3, np.inf), 4.0, np.zeros(3, bool))
    assert (none == 0).all()


# ---- the whole tracker on rendered frames ----------------------------------------------------------------

def test_tracker_recovers_known_3d_path():
    rig = stereo_rig(320, 240, dist=DISTORTION)
    path = helix_path(60)
    hidden = set(range(10, 13)) | set(range(30, 42))  # one short gap, one long gap
    backgrounds = [_background(240, 320, seed) for seed in (0, 1)]
    tracker = StereoHandTracker(rig, ColorMarkerDetector(), fps=20.0)
    for index, point in enumerate(path):
        shown = None if index in hidden else point
        tracker.observe(render_marker(rig.left, shown, 0.015, backgrounds[0]),
                        render_marker(rig.right, shown, 0.015, backgrounds[1]))
    track = tracker.finish()
    assert track.interpolated[10:13].all() and not track.valid[30:42].any() and track.valid[:30].all()
    errors_mm = 1000 * np.linalg.norm(track.positions - path, axis=1)
    assert np.median(errors_mm[track.measured]) < 1.5
    assert errors_mm[10:13].max() < 5.0
    assert (track.confidence[~track.valid] == 0).all() and track.confidence[track.measured].min() > 0.5


def test_track_file_round_trip(tmp_path):
    rig = stereo_rig(160, 120)
    tracker = StereoHandTracker(rig, ColorMarkerDetector(), fps=10.0)
    background = _background(120, 160, 0)
    for point in helix_path(8):
        tracker.observe(render_marker(rig.left, point, 0.02, background), render_marker(rig.right, point, 0.02, background))
    track = tracker.finish()
    loaded = HandTrack.load(track.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(loaded.positions, track.positions)
    assert loaded.gate_px == track.gate_px and loaded.fps == 10.0
    with pytest.raises(ValueError, match="calibration is for"):
        tracker.observe(np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320, 3), np.uint8))


# ---- board calibration --------------------------------------------------------------------------------------

def _board_views(rig: StereoCalibration, board: BoardSpec, count: int, seed: int = 0):
    pixels_per_square, margin = 60, 30
    image = board.image(pixels_per_square, margin)
    metres_per_pixel = board.square_size_m / pixels_per_square
    centre = np.array([board.squares_x, board.squares_y, 0]) * board.square_size_m / 2
    rng = np.random.default_rng(seed)
    lefts, rights, poses = [], [], []
    for _ in range(count):
        rotation = Rotation.from_euler("xyz", rng.uniform(-0.6, 0.6, 3) * [1, 1, 0.5]).as_matrix() @ np.diag([1, -1, -1])
        T = np.eye(4)
        T[:3, :3] = rotation
        T[:3, 3] = rng.uniform(-0.15, 0.15, 3) * [1, 1, 0.8] - rotation @ centre
        lefts.append(render_board(rig.left, image, metres_per_pixel, T, margin))
        rights.append(render_board(rig.right, image, metres_per_pixel, T, margin))
        poses.append(T)
    return lefts, rights, poses


def test_charuco_stereo_calibration_recovers_the_rig():
    rig = stereo_rig(640, 480, dist=DISTORTION)
    board = BoardSpec("charuco", 8, 5, 0.05, 0.037)
    lefts, rights, poses = _board_views(rig, board, 20)
    estimate, report = calibrate_stereo(lefts, rights, board, world="board")
    assert report.stereo_pairs >= 6 and report.rms_stereo_px < 0.5
    for mine, true in ((estimate.left, rig.left), (estimate.right, rig.right)):
        assert abs(mine.K[0, 0] / true.K[0, 0] - 1) < 0.02 and abs(mine.K[1, 1] / true.K[1, 1] - 1) < 0.02
    assert abs(estimate.baseline_m() - rig.baseline_m()) < 0.01
    # World = the first board both cameras saw, z out of its face: map truth into that frame and compare
    # triangulations of the same pixels.
    first = next(i for i, (l, r) in enumerate(zip(lefts, rights, strict=True))
                 if detect_board(l, board) is not None and detect_board(r, board) is not None)
    T_board_world = np.diag([1.0, -1.0, -1.0, 1.0]) @ np.linalg.inv(poses[first])
    points = helix_path(20)
    in_board = (T_board_world[:3, :3] @ points.T).T + T_board_world[:3, 3]
    recovered = triangulate(estimate, rig.left.project(points), rig.right.project(points)).points
    assert np.median(np.linalg.norm(recovered - in_board, axis=1)) < 0.005


def test_checkerboard_calibration_and_refusals():
    rig = stereo_rig(320, 240)
    board = BoardSpec("checkerboard", 8, 5, 0.08)
    lefts, rights, _ = _board_views(rig, board, 16, seed=1)
    estimate, report = calibrate_stereo(lefts, rights, board, world="left")
    np.testing.assert_allclose(estimate.left.T_world_camera, np.eye(4))
    # Coarser than ChArUco at this resolution, but a corner-order mix-up between views would be metres off.
    assert abs(estimate.left.K[0, 0] / rig.left.K[0, 0] - 1) < 0.05
    assert abs(estimate.baseline_m() - rig.baseline_m()) < 0.03
    with pytest.raises(ValueError, match="half round"):
        BoardSpec("checkerboard", 7, 5, 0.05)
    with pytest.raises(BoardCalibrationError, match="at least 4"):
        calibrate_stereo(lefts[:2], rights[:2], board)
    with pytest.raises(BoardCalibrationError, match="pairs"):
        calibrate_stereo(lefts, rights[:-1], board)


@pytest.mark.parametrize("kind", ["checkerboard", "charuco"])
def test_corner_ids_follow_the_board_not_the_image(kind):
    """Corner i is the board corner `corner_points()[i]`, also when the board is seen turned half round."""
    import cv2

    board = BoardSpec(kind, 8, 5, 0.05, 0.037 if kind == "charuco" else None)
    image = np.full((400, 600), 150, np.uint8)
    flat = board.image(50, 10)
    image[50:50 + flat.shape[0], 50:50 + flat.shape[1]] = flat
    ids, uv = detect_board(image, board)
    # Ids follow `corner_points`: board point (X, Y) is drawn at pixel 60 + 50 X / 0.05 - 0.5 (centres at integers).
    expected = 60 + board.corner_points()[ids][:, :2] * 50 / 0.05 - 0.5
    np.testing.assert_allclose(uv, expected, atol=0.25)
    turned_ids, turned_uv = detect_board(cv2.rotate(image, cv2.ROTATE_180), board)
    back = np.array([599.0, 399.0]) - turned_uv  # pixel (x, y) of the half-turned image came from (W-1-x, H-1-y)
    np.testing.assert_array_equal(np.sort(turned_ids), np.sort(ids))
    np.testing.assert_allclose(back[np.argsort(turned_ids)], uv[np.argsort(ids)], atol=0.25)


def test_partially_hidden_marker_is_dropped_not_trusted():
    """A marker half hidden in one view shifts its centroid; the size gate drops those frames."""
    import cv2

    rig = stereo_rig(320, 240)
    path = helix_path(40)
    backgrounds = [_background(240, 320, seed) for seed in (0, 1)]
    covered = range(20, 23)
    errors = {}
    for gate in (0.8, None):
        tracker = StereoHandTracker(rig, ColorMarkerDetector(), fps=20.0, min_size_ratio=gate)
        for index, point in enumerate(path):
            left = render_marker(rig.left, point, 0.02, backgrounds[0])
            right = render_marker(rig.right, point, 0.02, backgrounds[1])
            if index in covered:  # an object in front of the right half of the ball, right view only
                u, v = rig.right.project(point[None])[0]
                cv2.rectangle(right, (int(u), int(v) - 20), (int(u) + 20, int(v) + 20), (90, 90, 90), -1)
            tracker.observe(left, right)
        track = tracker.finish()
        errors[gate] = 1000 * np.linalg.norm(track.positions - path, axis=1)[list(covered)]
        if gate is not None:
            assert track.partially_hidden[list(covered)].all() and track.partially_hidden.sum() == len(covered)
            assert track.interpolated[list(covered)].all()
    assert errors[0.8].max() < 3.0 and errors[None].max() > 2 * errors[0.8].max()
